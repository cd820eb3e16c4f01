"""The run's processes: command lines, start, the station emulator's control channel, why one
ended, stop."""

import ctypes
import os
import select
import signal
import subprocess
import time
from typing import Dict, List, Optional, Sequence

from uwr_msgs_json import contract, early_signals
from uwr_msgs_json.processes import stop_processes
from uwr_msgs_json.ros.executables import find_executable
from uwr_msgs_json.ros.lifecycle import LifecycleError
from uwr_sim.launch.plan import EMULATOR, PROGRAM, RunPlan
from uwr_sim.node_set import BRIDGE, RECORDER, namespace_remaps

__all__ = ['ros_arguments', 'node_arguments', 'start_node', 'start_process', 'emulator_port',
           'start_nodes', 'exited_early', 'exit_reason', 'check_waiting', 'stop_all']


def ros_arguments(namespace: str) -> List[str]:
    """--ros-args putting a node in the loop's namespace (nothing for the root one)."""
    if not namespace:
        return []
    return ['--ros-args', '-r', f'__ns:=/{namespace}',
            *(item for source, target in namespace_remaps(namespace)
              for item in ('-r', f'{source}:={target}'))]


def node_arguments(params_files: Sequence[str], overrides: Dict[str, object],
                   namespace: str = '', enclave: str = '') -> List[str]:
    """A node's command line after its executable: the namespace, every params file in
    order (later ones win), then the overrides and its SROS2 enclave."""
    arguments = [*ros_arguments(namespace), '--ros-args',
                 *(item for path in params_files for item in ('--params-file', path))]
    for key, value in overrides.items():
        text = ('true' if value else 'false') if isinstance(value, bool) else str(value)
        arguments += ['-p', f'{key}:={text}']
    if enclave:
        arguments += ['--enclave', enclave]
    return arguments


def start_node(node: str, params_files: Sequence[str], overrides: Dict[str, object],
               logs: str, env: dict, namespace: str = '') -> subprocess.Popen:
    """Start a node of the loop with its params files, overrides, namespace and enclave."""
    return start_process(node, node_arguments(params_files, overrides, namespace,
                                               contract.ENCLAVES[node]), logs, env)


def start_process(name: str, arguments: List[str], logs: str, env: dict,
                  control: bool = False) -> subprocess.Popen:
    """Start an executable, its output in logs/NAME.log (control: its stdin and stdout are
    pipes, its control channel, and only its stderr goes to the log)."""
    log = open(os.path.join(logs, name + '.log'), 'w')
    return subprocess.Popen([find_executable(name, PROGRAM), *arguments],
                            stdin=subprocess.PIPE if control else None,
                            stdout=subprocess.PIPE if control else log,
                            stderr=log if control else subprocess.STDOUT, env=env,
                            start_new_session=True, preexec_fn=_die_with_parent)


def move_emulator_origin(emulator: subprocess.Popen, origin_s: float,
                         timeout: float = 10.0) -> None:
    """Give the station emulator the path's origin on its control channel (a line on its
    stdin, its one-line answer on its stdout); LifecycleError with its answer when it
    refused or gave none."""
    emulator.stdin.write(f'time_origin {origin_s!r}\n'.encode())
    emulator.stdin.flush()
    answer = _control_answer(emulator.stdout.fileno(), time.monotonic() + timeout)
    if answer is None:
        raise LifecycleError(f'{EMULATOR} did not answer its time origin within {timeout:g} s')
    answer = answer.removeprefix(f'{EMULATOR}: ')
    if not answer.startswith(EMULATOR_MOVED):
        raise LifecycleError(f'{EMULATOR} refused it: {answer.removeprefix(EMULATOR_REFUSED)}')


#: How the station emulator's answers to a time origin start (station_emulator.control).
EMULATOR_MOVED, EMULATOR_REFUSED = 'time origin moved to ', 'time origin refused: '


def _control_answer(channel: int, deadline: float) -> Optional[str]:
    """One answer line from a control channel by deadline [monotonic s]; None without one
    (or once the emulator ended). The emulator answers each request once, so nothing
    after the line is lost."""
    pending = b''
    poller = select.poll()
    poller.register(channel, select.POLLIN)
    while b'\n' not in pending:
        left = deadline - time.monotonic()
        if left <= 0 or early_signals.STOP.is_set():
            return None
        if poller.poll(min(left, 0.1) * 1e3):
            data = os.read(channel, 4096)
            if not data:
                return None
            pending += data
    return pending.split(b'\n', 1)[0].decode(errors='replace')


def emulator_port(process: subprocess.Popen, port_file: str, timeout: float = 30.0) -> int:
    """The port the emulator bound (it picks a free one and writes it to port_file)."""
    deadline = time.monotonic() + timeout
    while not os.path.exists(port_file):
        if (process.poll() is not None or time.monotonic() > deadline
                or early_signals.STOP.is_set()):
            raise ValueError(f'{EMULATOR} did not start (exit code {process.poll()}); see '
                             'its log')
        time.sleep(0.01)
    with open(port_file) as stream:
        return int(stream.read())


def _die_with_parent() -> None:
    """In the child: get SIGTERM when the launcher dies, however it dies (Linux).

    SIGINT starts ignored, so one that lands while the child is still importing (before
    its handlers exist) is not a KeyboardInterrupt traceback; stop_processes sends it again.
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        libc = ctypes.CDLL('libc.so.6', use_errno=True)
        libc.prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except OSError:
        pass


def start_nodes(plan: RunPlan, processes: Dict[str, subprocess.Popen], nodes: tuple) -> None:
    """Start nodes (the bridge after the station emulator, whose port it gets)."""
    for node in nodes:
        if node == BRIDGE:
            processes[EMULATOR] = start_process(EMULATOR, plan.emulator_arguments, plan.logs,
                                                plan.env, control=not plan.lockstep)
            plan.overrides[BRIDGE]['station_port'] = emulator_port(processes[EMULATOR],
                                                                   plan.port_file)
        processes[node] = start_node(node, plan.params_files, plan.overrides[node], plan.logs,
                                     plan.env, plan.namespace)


def exited_early(plan: RunPlan, processes: Dict[str, subprocess.Popen],
                 dead: List[str]) -> str:
    """Which processes ended before the run did, each with the reason its log gives."""
    return '; '.join(f'{name} exited early (exit code {processes[name].returncode}): '
                     f'{exit_reason(plan, name)}' for name in dead)


def exit_reason(plan: RunPlan, node: str) -> str:
    """The line of node's log that says why it ended: its one-line error (`error: ...`),
    else its last error or warning, else the last line of a traceback; else where the log
    is."""
    path = os.path.join(plan.logs, node + '.log')
    try:
        with open(path, errors='replace') as stream:
            lines = [line.strip() for line in stream if line.strip()]
    except OSError:
        lines = []
    for pick in (lambda line: line.startswith('error: '),
                 lambda line: '[ERROR]' in line or '[WARN]' in line or '[FATAL]' in line):
        found = [line for line in lines if pick(line)]
        if found:
            return found[-1]
    if any(line.startswith('Traceback') for line in lines):
        return f'{lines[-1]} (traceback in {path})'
    return f'see {path}'


def check_waiting(plan: RunPlan, processes: Dict[str, subprocess.Popen], deadline: float,
                  timed_out: str) -> None:
    """While the launcher waits on the loop: KeyboardInterrupt on a signal, RuntimeError when
    a process exited or deadline [monotonic s] passed (timed_out says what)."""
    if early_signals.STOP.is_set():
        raise KeyboardInterrupt
    dead = [name for name, process in processes.items() if process.poll() is not None]
    if dead:
        raise RuntimeError(exited_early(plan, processes, dead))
    if time.monotonic() > deadline:
        raise RuntimeError(timed_out)


def stop_all(processes: Dict[str, subprocess.Popen]) -> Dict[str, int]:
    """Stop the loop's nodes, then the station, and the recorder last (it records the
    nodes' final reports); their exit codes."""
    later = [{name: processes.pop(name)} for name in (EMULATOR, RECORDER) if name in processes]
    codes = stop_processes(processes).codes
    for group in later:
        codes.update(stop_processes(group).codes)
    return codes
