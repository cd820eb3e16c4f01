"""Stopping the processes a launcher, a test or a benchmark started: SIGINT, as a user does.

One routine for all of them (uwr_closed_loop's nodes, the suite's, the benchmarks'), so a
node is always stopped the same way: SIGINT, again every resend_s (a node still importing
may not have its handler yet, and one started under a launcher starts with SIGINT ignored),
until it exits or timeout passes; one still running then gets SIGABRT (with
PYTHONFAULTHANDLER set it prints its stacks: where it hung) and, 2 s later, SIGKILL.
"""

import dataclasses
import signal
import subprocess
import time
from typing import Dict, Mapping, Tuple

__all__ = ['ABORT_GRACE_S', 'Stopped', 'stop_processes']

#: How long a process that ignored SIGINT has to print its stacks after SIGABRT [s].
ABORT_GRACE_S = 2.0


@dataclasses.dataclass(frozen=True)
class Stopped:
    """How stop_processes ended the processes: exit codes by name, and which it killed."""

    codes: Dict[str, int]
    killed: Tuple[str, ...]


def stop_processes(processes: Mapping[str, subprocess.Popen], timeout: float = 10.0,
                   resend_s: float = 0.5) -> Stopped:
    """SIGINT every process of {name: Popen} still running, again every resend_s [s], until
    all have exited or timeout [s] has passed; the ones still running are killed."""
    if timeout < 0 or resend_s <= 0:
        raise ValueError(f'timeout must be >= 0 and resend_s > 0 (got {timeout}, {resend_s})')
    codes: Dict[str, int] = {}
    deadline = time.monotonic() + timeout
    while True:
        for name, process in processes.items():
            if name not in codes and process.poll() is None:
                process.send_signal(signal.SIGINT)
        resend = min(deadline, time.monotonic() + resend_s)
        for name, process in processes.items():
            if name not in codes:
                try:
                    codes[name] = process.wait(timeout=max(0.0, resend - time.monotonic()))
                except subprocess.TimeoutExpired:
                    pass
        if len(codes) == len(processes) or time.monotonic() >= deadline:
            break
    killed = tuple(name for name in processes if name not in codes)
    for name in killed:
        _kill(processes[name])
        codes[name] = processes[name].returncode
    return Stopped({name: codes[name] for name in processes}, killed)


def _kill(process: subprocess.Popen) -> None:
    """SIGABRT (its stacks, with PYTHONFAULTHANDLER), then SIGKILL if it still runs."""
    process.send_signal(signal.SIGABRT)
    try:
        process.wait(timeout=ABORT_GRACE_S)
    except subprocess.TimeoutExpired:
        process.kill()
        process.wait()
