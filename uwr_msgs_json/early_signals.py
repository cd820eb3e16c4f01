"""SIGINT and SIGTERM from a node process's first line on: a flag, never a traceback.

The console scripts of the nodes enter here: the handlers go in before the slow imports
(rclpy, numpy, the node module), so a signal while a node is still starting ends it with
exit code 0 rather than a KeyboardInterrupt traceback or a death by SIGTERM. run_node spins
until STOP is set. (Only the interpreter's own start-up, before this module runs, is left.)
"""

import importlib
import signal
import threading

__all__ = ['STOP', 'install', 'run_entry', 'sim_node', 'trajectory_node', 'controller_node',
           'recorder', 'station_bridge', 'fault_relay', 'station_emulator', 'player',
           'closed_loop']

#: Set by SIGINT or SIGTERM.
STOP = threading.Event()


def install() -> dict:
    """Make SIGINT and SIGTERM set STOP; return the handlers they had."""
    return {signum: signal.signal(signum, lambda *_: STOP.set())
            for signum in (signal.SIGINT, signal.SIGTERM)}


def run_entry(module: str) -> int:
    """Install the handlers, import module, run its main() unless a signal came meanwhile.

    Once main has returned the process is on its way out: further signals (a launcher
    repeating its SIGINT) are ignored, not left to kill the interpreter's tear-down.
    """
    install()
    try:
        main = importlib.import_module(module).main
        return 0 if STOP.is_set() else main()
    finally:
        for signum in (signal.SIGINT, signal.SIGTERM):
            signal.signal(signum, signal.SIG_IGN)


def sim_node() -> int:
    """uwr_sim_node."""
    return run_entry('uwr_sim.sim_node')


def trajectory_node() -> int:
    """uwr_trajectory_node."""
    return run_entry('uwr_control.trajectory_node')


def controller_node() -> int:
    """uwr_controller_node."""
    return run_entry('uwr_control.controller_node')


def recorder() -> int:
    """uwr_recorder."""
    return run_entry('uwr_bag.recorder_node')


def station_bridge() -> int:
    """uwr_station_bridge."""
    return run_entry('uwr_sim.station_bridge_node')


def fault_relay() -> int:
    """uwr_fault_relay."""
    return run_entry('uwr_sim.fault_relay_node')


def station_emulator() -> int:
    """uwr_station_emulator."""
    return run_entry('uwr_sim.station_emulator')


def player() -> int:
    """uwr_player."""
    return run_entry('uwr_bag.player_node')


def closed_loop() -> int:
    """uwr_closed_loop (launch_scripts/closed_loop)."""
    return run_entry('uwr_sim.ros_closed_loop')
