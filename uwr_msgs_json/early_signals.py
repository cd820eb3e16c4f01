"""SIGINT and SIGTERM from a node process's first line on: a flag, never a traceback.

The console scripts of the nodes enter here: the handlers go in before the slow imports
(rclpy, numpy, the node module), so a signal while a node is still starting ends it with
exit code 0 rather than a KeyboardInterrupt traceback or a death by SIGTERM. run_node spins
until STOP is set. (Only the interpreter's own start-up, before this module runs, is left.)
"""

import functools
import importlib
import signal
import threading

__all__ = ['STOP', 'install', 'run_entry', 'sim_node', 'trajectory_node', 'controller_node',
           'recorder', 'station_bridge', 'fault_relay', 'station_emulator', 'player',
           'closed_loop']

#: Set by SIGINT or SIGTERM.
STOP = threading.Event()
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
    try:
        loaded = importlib.import_module(module)
        if STOP.is_set():
            return getattr(loaded, 'interrupted_at_start', lambda: 0)()
        return loaded.main()
    finally:
        for signum in (signal.SIGINT, signal.SIGTERM):
            signal.signal(signum, signal.SIG_IGN)


#: The console scripts that enter here (setup.py): each runs its module's main().
sim_node = functools.partial(run_entry, 'uwr_sim.sim_node')
trajectory_node = functools.partial(run_entry, 'uwr_control.trajectory_node')
controller_node = functools.partial(run_entry, 'uwr_control.controller_node')
recorder = functools.partial(run_entry, 'uwr_bag.recorder_node')
station_bridge = functools.partial(run_entry, 'uwr_sim.station_bridge_node')
fault_relay = functools.partial(run_entry, 'uwr_sim.fault_relay_node')
station_emulator = functools.partial(run_entry, 'uwr_sim.station_emulator')
player = functools.partial(run_entry, 'uwr_bag.player_node')
closed_loop = functools.partial(run_entry, 'uwr_sim.ros_closed_loop')
