"""The lifecycle manager of a run and its supervision: managed nodes taken through their
transitions, the realtime path started once the loop is closed, the run watched to its end."""

import json
import os
import shlex
import subprocess
import sys
import time
from typing import Callable, Dict, Sequence

from uwr_msgs_json import contract, early_signals
from uwr_msgs_json.ros.environment import config_file
from uwr_msgs_json.ros.lifecycle import LifecycleError, LifecycleInterrupted
from uwr_sim.launch.monitor import Monitor
from uwr_sim.launch.plan import EMULATOR, PROGRAM, RunPlan
from uwr_sim.launch.processes import check_waiting, exit_reason, exited_early, move_emulator_origin
from uwr_sim.node_set import FOXGLOVE, SIM, TRAJECTORY, arm_commands, lifecycle_plan

__all__ = ['FOXGLOVE_DIAGNOSTIC', 'PATH_START_LEAD_S', 'PATH_START_LEAD_ANSWERS',
           'PATH_START_ATTEMPTS', 'bring_up', 'start_path', 'set_path_origin', 'report_arming',
           'supervise', 'write_foxglove_layout']


FOXGLOVE_DIAGNOSTIC = contract.DIAGNOSTIC_NAMES[FOXGLOVE]
#: Realtime: the path's origin, set once the loop is closed, is at least this far ahead [s]:
#: time for the plant and the trajectory to take it (each refuses an origin that has passed).
PATH_START_LEAD_S = 1.0
#: ... and at least this many times the slowest answer of theirs to asking it before [s].
PATH_START_LEAD_ANSWERS = 4.0
#: Times the path's origin is asked for again, each twice as far ahead, when the first node
#: refused it as passed (nothing has started then).
PATH_START_ATTEMPTS = 4


def _wait_for(predicate, timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline or early_signals.STOP.is_set():
            return False
        time.sleep(0.01)
    return True


def bring_up(plan: RunPlan, monitor: 'Monitor', processes: Dict[str, subprocess.Popen],
             nodes: tuple) -> None:
    """Take the managed nodes among nodes through lifecycle_plan, as a lifecycle manager
    does, over their services; RuntimeError with the node's own reason when one refuses."""
    deadline = time.monotonic() + plan.args.timeout
    for node, transitions in lifecycle_plan(plan.args.plant, plan.args.arm):
        if node not in nodes:
            continue
        while not monitor.lifecycle.wait_for_services(node, 0.2):
            if early_signals.STOP.is_set():
                raise KeyboardInterrupt
            if processes[node].poll() is not None:
                raise RuntimeError(exited_early(plan, processes, [node]))
            if time.monotonic() > deadline:
                raise RuntimeError(f'{node}: no lifecycle services within {plan.args.timeout} s')
        for transition in transitions:
            try:
                monitor.lifecycle.change(node, transition)
            except LifecycleInterrupted:
                raise KeyboardInterrupt from None  # a signal: the launcher stops, exit 0
            except LifecycleError as error:
                if processes[node].poll() is not None:  # it ended under the call
                    raise RuntimeError(exited_early(plan, processes, [node])) from None
                raise RuntimeError(f'{error}: {exit_reason(plan, node)}') from None


def start_path(plan: RunPlan, monitor: 'Monitor',
               processes: Dict[str, subprocess.Popen]) -> None:
    """Realtime: once the loop is closed (the controller answered a state; with a recorder,
    it is matched with every publisher), start the path PATH_START_LEAD_S ahead: its origin
    goes to the plant (the sim, or the station emulator) and the trajectory, which take it
    only while it is to come; RuntimeError saying why the path could not start."""
    deadline = time.monotonic() + plan.args.timeout
    while True:
        monitor.drain()
        if monitor.log.latest_answered_ns is not None and (
                not plan.record or monitor.recorder_ready(clock=False)):
            break
        check_waiting(plan, processes, deadline, f'the loop did not close within '
                      f'{plan.args.timeout} s (no state answered); see {plan.logs}')
        time.sleep(0.01)
    plan.loop_closed_ns = min(monitor.log.answered())

    def set_trajectory(origin_s: float) -> None:
        monitor.lifecycle.set_parameters(TRAJECTORY, {'time_origin': origin_s})

    if plan.args.plant == 'bridge':
        setters = (lambda origin_s: move_emulator_origin(processes[EMULATOR], origin_s),
                   set_trajectory)
    else:
        setters = (lambda origin_s: monitor.lifecycle.set_parameters(
            SIM, {'time_origin': origin_s}), set_trajectory)
    try:
        origin_s = set_path_origin(setters, plan.origin_ns * 1e-9)
    except LifecycleInterrupted:
        raise KeyboardInterrupt from None
    except LifecycleError as error:
        raise RuntimeError(f'the path could not start: {error}') from None
    plan.start_clock(round(origin_s * 1e9))


def set_path_origin(setters: Sequence[Callable[[float], None]], waiting_origin_s: float,
                    clock: Callable[[], float] = time.time) -> float:
    """Give every node, through its setter (in order; LifecycleError when it refuses), one
    path origin still to come, and return it [s]. Each is first asked the origin it waits
    at (which moves nothing, and matches the launcher with its parameter service: the slow
    part of a first answer); the origin is then at least PATH_START_LEAD_S and
    PATH_START_LEAD_ANSWERS times their slowest answer ahead, and asked again further ahead
    when the first node refused it as passed, up to PATH_START_ATTEMPTS times."""
    slowest = 0.0
    for set_origin in setters:
        asked = clock()
        set_origin(waiting_origin_s)
        slowest = max(slowest, clock() - asked)
    lead = max(PATH_START_LEAD_S, PATH_START_LEAD_ANSWERS * slowest)
    for attempt in range(PATH_START_ATTEMPTS):
        origin_s = clock() + lead  # a double, as the nodes take it
        try:
            setters[0](origin_s)
        except LifecycleError:
            if clock() < origin_s or attempt == PATH_START_ATTEMPTS - 1:
                raise
            lead *= 2
            continue
        for set_origin in setters[1:]:
            set_origin(origin_s)
        return origin_s
    raise AssertionError('unreachable')


def report_arming(plan: RunPlan) -> None:
    """Say how to arm a loop the launcher left configured only (a bridge run without --arm)."""
    if all('activate' in transitions
           for _, transitions in lifecycle_plan(plan.args.plant, plan.args.arm)):
        return
    if not plan.args.quiet:
        # the run's domain and discovery range with each, so the lines work when copied
        prefix = ' '.join(f'{name}={shlex.quote(plan.env[name])}' for name in (
            'ROS_DOMAIN_ID', 'ROS_AUTOMATIC_DISCOVERY_RANGE') if plan.env.get(name))
        print(f'{PROGRAM}: configured, not armed: nothing moves until you run\n  '
              + '\n  '.join(f'{prefix} {line}' for line in arm_commands(plan.namespace))
              + '\n(without ros2cli: uwr_lifecycle set NODE activate, with the same '
              'variables)', file=sys.stderr)


def supervise(plan: RunPlan, monitor: 'Monitor',
              processes: Dict[str, subprocess.Popen]) -> None:
    """Wait until the run's steps are answered (lockstep) or its time is over (realtime);
    RuntimeError when a process exits early or the run times out."""
    args, steps = plan.args, plan.steps
    deadline = time.monotonic() + args.timeout
    shown = -1
    viewer = args.foxglove_port is not None  # its URL still to print (0: a port it chose)
    while True:
        done = monitor.count_answered()
        if viewer:
            served = monitor.diagnostics.get(FOXGLOVE_DIAGNOSTIC, {}).get('message', '')
            if 'ws://' in served:
                viewer = False
                print(f'{PROGRAM}: Foxglove: {served.split("serving ", 1)[-1]} (Open '
                      'connection -> Foxglove WebSocket; layout: '
                      f'{write_foxglove_layout(args.out, plan.namespace)})', file=sys.stderr)
        if not args.quiet and done * 10 // steps > shown:
            shown = done * 10 // steps
            print(f'{PROGRAM}: {args.mode} {plan.controller}: {done}/{steps} steps',
                  file=sys.stderr)
        if done >= steps:
            if plan.lockstep:  # the sim reports its pace once done
                _wait_for(lambda: monitor.sim_done(), 2.0)
            return
        if not plan.lockstep and time.time_ns() > plan.end_ns and monitor.answered_past_end():
            return
        check_waiting(plan, processes, deadline, f'timed out after {args.timeout} s at '
                      f'{done}/{steps} steps (received {dict(monitor.received)})')
        time.sleep(0.02)


def write_foxglove_layout(out: str, namespace: str) -> str:
    """DIR/foxglove_layout.json: config/foxglove/uwr_loop.json with the loop's topic names
    (its namespace applied); its path."""
    from uwr_bag.foxglove import layout_in_namespace
    with open(config_file(os.path.join('foxglove', 'uwr_loop.json'))) as stream:
        layout = json.load(stream)
    path = os.path.abspath(os.path.join(out, 'foxglove_layout.json'))
    with open(path, 'w') as stream:
        json.dump(layout_in_namespace(layout, namespace), stream, indent=2)
        stream.write('\n')
    return path
