"""Every console script's first line: signals as a flag (nodes), missing modules as one line.

The console scripts of the nodes and uwr_estop enter through run_entry: the handlers go in
before the slow imports (rclpy, numpy, the node module), so a signal while a node is still
starting ends it with exit code 0 rather than a KeyboardInterrupt traceback or a death by
SIGTERM. run_node spins until STOP is set: a StopFlag, since a handler that sets a
threading.Event can deadlock the very wait it interrupted. (Only the interpreter's own
start-up, before this module runs, is left.) Their numpy's OpenBLAS starts no threads
(one_blas_thread). The offline tools enter through run_tool (Ctrl-C stays a KeyboardInterrupt
there; their BLAS is as numpy sets it).
Either way a module that is not installed ends the program with one line naming what to
install, and exit code 2.
"""

import functools
import importlib
import os
import select
import signal
import sys
import threading
import time
from typing import Optional

from uwr_msgs_json.dependencies import missing_module_message

__all__ = ['StopFlag', 'STOP', 'install', 'one_blas_thread', 'run_entry', 'sim_node',
           'trajectory_node', 'controller_node', 'recorder', 'station_bridge', 'fault_relay',
           'station_emulator', 'player', 'closed_loop', 'run_tool', 'experiment',
           'reproduce_paper', 'analyze', 'regress', 'identify', 'bag', 'lifecycle', 'estop',
           'foxglove']


class StopFlag:
    """A flag a signal handler may set: threading.Event's set, wait and clear without a lock.

    A handler runs in the main thread between two bytecodes, so one that calls
    threading.Event.set while that thread is inside the same Event's wait (or clear) waits
    for a lock the thread itself holds, for ever (uwr_estop --hold waits on the flag; a hang
    of it after SIGINT in CI is how this came to light). Here set is a plain store and one
    byte written to a pipe, which wakes every wait at once (they poll the pipe; clear drains
    it).
    """

    def __init__(self) -> None:
        """Not set, with its wake-up pipe."""
        self._set = False
        self._wake_read, self._wake_write = os.pipe()
        os.set_blocking(self._wake_read, False)
        os.set_blocking(self._wake_write, False)

    def set(self) -> None:
        """Set the flag and wake every wait (safe in a signal handler)."""
        self._set = True
        try:
            os.write(self._wake_write, b'!')
        except BlockingIOError:
            pass  # the pipe is full of wake-ups already

    def is_set(self) -> bool:
        """Whether the flag is set."""
        return self._set

    def clear(self) -> None:
        """Clear the flag and the wake-ups waiting in the pipe."""
        self._set = False
        self._drain()

    def _drain(self) -> None:
        """Read the pipe empty."""
        try:
            while os.read(self._wake_read, 4096):
                pass
        except BlockingIOError:
            pass

    def wait(self, timeout: Optional[float] = None) -> bool:
        """Wait until the flag is set or timeout [s] has passed; whether it is set."""
        deadline = None if timeout is None else time.monotonic() + timeout
        while not self._set:
            left = None if deadline is None else deadline - time.monotonic()
            if left is not None and left <= 0:
                break
            poller = select.poll()  # not select(): a descriptor past FD_SETSIZE is fine
            poller.register(self._wake_read, select.POLLIN)
            if poller.poll(None if left is None else left * 1e3) and not self._set:
                self._drain()  # a wake-up left over from a set before a clear
        return self._set


#: Set by SIGINT or SIGTERM.
STOP = StopFlag()
#: Set by run_entry: this process is a node's executable, not a host such as pytest.
PROCESS_ENTRY = threading.Event()


def install() -> dict:
    """Make SIGINT and SIGTERM set STOP; return the handlers they had."""
    return {signum: signal.signal(signum, lambda *_: STOP.set())
            for signum in (signal.SIGINT, signal.SIGTERM)}


def run_entry(module: str) -> int:
    """Install the handlers, import module, run its main() unless a signal came meanwhile
    (then its interrupted_at_start(), where it has one, says so: exit code 0 either way).

    Once main has returned the process is on its way out: further signals (a launcher
    repeating its SIGINT) are ignored, not left to kill the interpreter's tear-down.
    """
    install()
    PROCESS_ENTRY.set()
    one_blas_thread()
    try:
        loaded = _load(module)
        if loaded is None:
            return 2
        if STOP.is_set():
            return getattr(loaded, 'interrupted_at_start', lambda: 0)()
        return loaded.main()
    finally:
        for signum in (signal.SIGINT, signal.SIGTERM):
            signal.signal(signum, signal.SIG_IGN)


def one_blas_thread() -> None:
    """Have numpy's OpenBLAS start no threads of its own, unless OPENBLAS_NUM_THREADS says.

    At import it starts one per core, which spin a while: on 2 cores 80-90 ms of CPU a node
    start (165 against 85 ms for numpy's import), paid by every node, for numpy work that is
    element-wise (no BLAS call) in all of them. Must run before numpy is first imported.
    """
    os.environ.setdefault('OPENBLAS_NUM_THREADS', '1')


def _load(module: str):
    """The module, or None once its missing dependency was named on stderr."""
    try:
        return importlib.import_module(module)
    except ModuleNotFoundError as error:
        program = os.path.basename(sys.argv[0]) if sys.argv and sys.argv[0] else module
        print(f'{program}: error: {missing_module_message(error.name)}', file=sys.stderr)
        return None


def run_tool(module: str) -> int:
    """Import module and run its main(); a missing dependency is one line and exit 2."""
    loaded = _load(module)
    return 2 if loaded is None else loaded.main()


#: The console scripts that enter here (setup.py): each runs its module's main().
sim_node = functools.partial(run_entry, 'uwr_sim.nodes.sim_node')
trajectory_node = functools.partial(run_entry, 'uwr_control.nodes.trajectory_node')
controller_node = functools.partial(run_entry, 'uwr_control.nodes.controller_node')
recorder = functools.partial(run_entry, 'uwr_bag.nodes.recorder_node')
foxglove = functools.partial(run_entry, 'uwr_bag.nodes.foxglove_node')
station_bridge = functools.partial(run_entry, 'uwr_sim.nodes.station_bridge_node')
fault_relay = functools.partial(run_entry, 'uwr_sim.nodes.fault_relay_node')
station_emulator = functools.partial(run_entry, 'uwr_sim.station_emulator')
player = functools.partial(run_entry, 'uwr_bag.nodes.player_node')
closed_loop = functools.partial(run_entry, 'uwr_sim.launch.launcher')
estop = functools.partial(run_entry, 'uwr_msgs_json.ros.estop')
experiment = functools.partial(run_tool, 'uwr_sim.experiment')
reproduce_paper = functools.partial(run_tool, 'uwr_sim.study')
analyze = functools.partial(run_tool, 'uwr_bag.analyze')
regress = functools.partial(run_tool, 'uwr_bag.regress')
identify = functools.partial(run_tool, 'uwr_bag.identify')
bag = functools.partial(run_tool, 'uwr_bag.cli')
lifecycle = functools.partial(run_tool, 'uwr_msgs_json.ros.lifecycle')
