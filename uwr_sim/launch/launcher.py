"""uwr_closed_loop: sim, trajectory, controller and recorder nodes as processes, and metrics.

The backend of `launch_scripts/closed_loop`: writes DIR/metrics.json, DIR/run.json, the
nodes' logs in DIR/logs/ and (unless --no-record) the bag DIR/bag-<UTC time>/ with (unless
--no-plot) its plot DIR/closed_loop.png; prints the metrics as JSON (the keys of
uwr_experiment --json).
"""

import argparse
import os
import subprocess
import sys
import threading
from typing import Dict, List, Optional, Sequence

import rclpy
from rclpy.context import Context
from rclpy.signals import SignalHandlerOptions

from uwr_control.loop_log import LoopLog
from uwr_msgs_json import contract, early_signals
from uwr_msgs_json.ros.executors import BackgroundSpinner, make_executor
from uwr_msgs_json.ros.middleware import (
    end_process_keeping_participant,
    remove_unfinished_segments,
)
from uwr_sim.launch.bring_up import bring_up, report_arming, start_path, supervise
from uwr_sim.launch.monitor import Monitor
from uwr_sim.launch.plan import DONE_DIAGNOSTIC, PROGRAM, build_parser, plan_run
from uwr_sim.launch.processes import start_nodes, stop_all
from uwr_sim.launch.report import RunEnded, print_result, write_report
from uwr_sim.node_set import BRIDGE, MANAGED, RECORDER, SIM

__all__ = ['run', 'main']


def run(args: argparse.Namespace) -> dict:
    """Run the loop; return {'metrics', 'exit_codes', 'diagnostics', ...}."""
    plan = plan_run(args)
    # The monitor's own participant reads the discovery range and profile from this
    # process's environment (rclpy has no option for them), so it gets what the nodes get.
    for name in ('ROS_AUTOMATIC_DISCOVERY_RANGE', 'FASTRTPS_DEFAULT_PROFILES_FILE'):
        if name in plan.env:
            os.environ[name] = plan.env[name]
    remove_unfinished_segments()  # a node killed mid-start must not hang this run
    context = Context()
    rclpy.init(context=context, domain_id=args.domain_id, args=list(contract.OPERATOR_ARGUMENTS),
               signal_handler_options=SignalHandlerOptions.NO)
    log = LoopLog(plan.path, plan.origin_ns, plan.end_ns)
    monitor = Monitor(log, context, wait_for_recorder=plan.record and plan.lockstep,
                      plant_diagnostic=DONE_DIAGNOSTIC[args.plant], namespace=plan.namespace)
    executor = make_executor(context)
    executor.add_node(monitor)
    spinner = BackgroundSpinner(executor)
    processes: Dict[str, subprocess.Popen] = {}
    ended: Optional[BaseException] = None  # what ended the run before its end
    # Lockstep: the plant starts once the controller is up, as it starts the run (on its
    # first step the trajectory publishes a reference once: a controller not configured yet
    # would drop it). Realtime: all at once, the path waits for the loop to close.
    plant = (SIM, BRIDGE) if plan.lockstep else ()
    first = tuple(node for node in plan.nodes if node not in plant)
    try:
        start_nodes(plan, processes, ((RECORDER,) if plan.record else ()) + first)
        bring_up(plan, monitor, processes, tuple(node for node in first if node in MANAGED))
        later = tuple(node for node in plan.nodes if node in plant)
        start_nodes(plan, processes, later)
        bring_up(plan, monitor, processes, tuple(node for node in later if node in MANAGED))
        report_arming(plan)
        monitor.brought_up.set()
        if not plan.lockstep:
            start_path(plan, monitor, processes)
            log.origin_ns, log.end_ns = plan.origin_ns, plan.end_ns
        supervise(plan, monitor, processes)
    except (KeyboardInterrupt, RuntimeError) as error:
        ended = error
    finally:
        executables = {name: process.args[0] for name, process in processes.items()}
        codes = stop_all(processes)
        spinner.stop()
        # As the nodes do (run_node; middleware.FASTDDS_DELETE_DEADLOCK): a launcher process
        # keeps its participant, and main() ends the process.
        monitor.keep_participant = early_signals.PROCESS_ENTRY.is_set()
        monitor.destroy_node()
        if monitor.keep_participant:
            PARTICIPANT_KEPT.set()
        else:
            rclpy.try_shutdown(context=context)
    if ended is None:
        return write_report(plan, monitor, log, codes, executables)
    try:  # what ran until then, if anything did
        result = write_report(plan, monitor, log, codes, executables,
                              ended='interrupted' if isinstance(ended, KeyboardInterrupt)
                              else str(ended))
    except RuntimeError:
        result = None
    raise RunEnded(ended, result)


#: Set by SIGINT and SIGTERM (from the process's start: see early_signals); the run loop
#: checks it (a KeyboardInterrupt raised inside an rclpy call would surface as an unrelated
#: pybind11 error).
STOP = early_signals.STOP
#: Set when run() ended with its DDS participant left for the process's end to take.
PARTICIPANT_KEPT = threading.Event()


def interrupted_at_start() -> int:
    """A signal came while the launcher was still importing: nothing started, say so."""
    print(f'{PROGRAM}: interrupted before any node started', file=sys.stderr)
    return 0


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Entry point of uwr_closed_loop (launch_scripts/closed_loop)."""
    code = _run_and_report(argv)
    if PARTICIPANT_KEPT.is_set():
        end_process_keeping_participant(code)
    return code


def _run_and_report(argv: Optional[Sequence[str]]) -> int:
    args = build_parser().parse_args(argv)
    early_signals.install()
    try:
        if early_signals.STOP.is_set():
            raise KeyboardInterrupt  # a signal while the launcher was starting
        result = run(args)
    except KeyboardInterrupt:  # SIGINT or SIGTERM before any node started
        print(f'{PROGRAM}: interrupted; nodes stopped', file=sys.stderr)
        return 0
    except RunEnded as ended:  # the nodes were stopped, the bag closed: what ran, and why
        if ended.result is not None:
            print_result(ended.result)
        if isinstance(ended.cause, KeyboardInterrupt):
            print(f'{PROGRAM}: interrupted; nodes stopped', file=sys.stderr)
            return 0
        print(f'{PROGRAM}: error: {ended.cause}', file=sys.stderr)
        return 2
    except (ValueError, OSError, RuntimeError) as error:
        print(f'{PROGRAM}: error: {error}', file=sys.stderr)
        return 2
    finally:
        early_signals.STOP.clear()  # for a next in-process run
    if not print_result(result):
        return 1
    failed: List[str] = [f'{name} exited {code}' for name, code in result['exit_codes'].items()
                         if code != 0]
    if failed:
        print(f'{PROGRAM}: error: {"; ".join(failed)}', file=sys.stderr)
        return 1
    return 0
