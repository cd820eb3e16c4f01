"""Safety basics over real DDS: watchdog, refusal of bad values, clean exits on signals."""

import contextlib
import itertools
import math
import os
import signal
import subprocess
import sys
import time

from conftest import REPO, console_script, wait_for
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from nav_msgs.msg import Odometry
import pytest
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from ros_helpers import (
    LoopProbe,
    SpinningExecutor,
    armed,
    next_domain_id,
    own_shm_segments,
    publishers_matched,
)
from sensor_msgs.msg import JointState
from test_ros_nodes_inprocess import build_loop
from trajectory_msgs.msg import JointTrajectory

from uwr_control.nodes.controller_node import ControllerNode
from uwr_msgs_json import contract
from uwr_msgs_json.ros.messages import encode_command, encode_reference, encode_state
from uwr_msgs_json.ros.qos import qos_profile
from uwr_sim.nodes.sim_node import SimNode

pytestmark = pytest.mark.ros


def test_watchdog_commands_zero_within_two_periods_after_the_timeout(ros):
    probe, sim, trajectory, control = build_loop(ros.context, duration=0.0)
    executor = SingleThreadedExecutor(context=ros.context)
    for node in (probe, sim, trajectory, control):
        executor.add_node(node)
    spinner = SpinningExecutor(executor)
    try:
        assert spinner.wait_for(lambda: len(probe.commands) > 100, 60.0)
        assert not control.tripped
        spinner.stop()  # no callback of the sim may run while it is destroyed (InvalidHandle)
        sim.destroy_node()  # the sim stops: no more states
        executor = SingleThreadedExecutor(context=ros.context)
        for node in (probe, trajectory, control):
            executor.add_node(node)
        spinner = SpinningExecutor(executor)
        before = len(probe.watchdog_commands)
        assert spinner.wait_for(lambda: len(probe.watchdog_commands) > before + 5, 10.0)
    finally:
        spinner.stop()
        for node in (probe, trajectory, control):
            node.destroy_node()
    timeout = control.get_parameter('state_timeout').value
    # on the controller's own clock: it tripped at its first check past the timeout
    check_before, tripped_at, last_answer = control.trip_checks[-1]
    assert check_before - last_answer <= timeout < tripped_at - last_answer
    assert all(sample.omega_ref == 0.0 for _, sample in probe.watchdog_commands[before:])
    assert control.tripped


@pytest.mark.realtime
def test_no_fresh_state_zeroes_within_state_timeout_where_the_plant_hears_it(ros):
    """Timed where the plant receives the commands (a controller process fed at 100 Hz, the
    feeding paused 10 times): the first watchdog zero arrives within state_timeout plus one
    watchdog period plus the worst round trip of a ping-pong paced at 100 Hz (both sides idle
    before each, as the controller is before its zero) measured between the trips, after the
    last answer arrived, and nothing but zero after it. Worst against worst: in the worst
    trip the check's phase takes up the whole period, and what is left is one wake-up and one
    message, as in a round trip. (The trip's own record, above, is kept on the controller's
    clock: a controller that sent its zeros late passed that.)"""
    sys.path.insert(0, os.path.join(REPO, 'benchmarks'))
    import bench_ros
    rtts = []  # the baseline in the same moments as the trips: a load that comes and goes
    with bench_ros.PingPong(ros.domain_id) as pinger:  # weighs on both
        trip = bench_ros.watchdog_latency(ros.domain_id, 10, between=lambda: rtts.extend(
            pinger.round_trips(30, period_s=0.01)))
    allowance = trip['state_timeout_s'] + trip['watchdog_period_s'] + max(rtts)
    assert trip['latency_max_s'] <= allowance and trip['non_zero_after_trip'] == 0, \
        (trip, max(rtts))


class Injector(Node):
    """Publishes hand-made states, references and commands; hears the diagnostics."""

    def __init__(self, context) -> None:
        """Publishers with the contract's QoS."""
        super().__init__('uwr_test_injector', context=context)
        self.state = self.create_publisher(Odometry, contract.STATE.name,
                                           qos_profile(contract.STATE))
        self.reference = self.create_publisher(JointTrajectory, contract.REFERENCE.name,
                                               qos_profile(contract.REFERENCE))
        self.command = self.create_publisher(JointState, contract.COMMAND.name,
                                             qos_profile(contract.COMMAND))
        self.diagnostics = []
        self.create_subscription(DiagnosticArray, contract.DIAGNOSTICS.name,
                                 lambda message: self.diagnostics.extend(message.status),
                                 qos_profile(contract.DIAGNOSTICS))


@contextlib.contextmanager
def refusal_rig(ros):
    """A controller and a sim that never starts, both fed by an Injector; a LoopProbe hears
    the commands. Yields (control, sim, injector, probe, spinner) once all are matched."""
    control = armed(ControllerNode(context=ros.context, parameter_overrides=[
        Parameter('state_timeout', value=5.0)]))
    sim = SimNode(context=ros.context, parameter_overrides=[  # waits for ever: no states
        Parameter('min_state_subscribers', value=100)])
    injector = Injector(ros.context)
    probe = LoopProbe(ros.context)
    executor = SingleThreadedExecutor(context=ros.context)
    for node in (control, sim, injector, probe):
        executor.add_node(node)
    spinner = SpinningExecutor(executor)
    try:
        assert spinner.wait_for(lambda: injector.state.get_subscription_count() >= 2
                                and injector.reference.get_subscription_count() >= 1
                                and injector.command.get_subscription_count() >= 2
                                and publishers_matched(control, contract.STATE.name) >= 1
                                and publishers_matched(control, contract.REFERENCE.name) >= 1
                                and publishers_matched(sim, contract.COMMAND.name) >= 2
                                and publishers_matched(probe, contract.COMMAND.name) >= 2,
                                10.0)
        yield control, sim, injector, probe, spinner
    finally:
        spinner.stop()
        for node in (control, sim, injector, probe):
            node.destroy_node()


def test_non_finite_and_out_of_range_inputs_are_refused_and_counted(ros):
    with refusal_rig(ros) as (control, sim, injector, probe, spinner):
        now = control.get_clock().now().nanoseconds
        offsets = [j * 10_000_000 for j in range(100)]
        bad_reference = encode_reference(now, offsets, [(0.0, 0.0, 0.0)] * 100)
        bad_reference.points[3].positions = [math.inf]
        injector.reference.publish(bad_reference)
        injector.reference.publish(encode_reference(now, offsets, [(0.1, 0.0, 0.0)] * 100))
        bad_states = [encode_state(now + 10_000_000, math.nan, 0.0),
                      encode_state(now + 20_000_000, 0.0, math.inf),
                      encode_state(now + 30_000_000, 1e6, 0.0),
                      encode_state(now + 40_000_000, 0.0, -50.0)]
        for message in bad_states:
            injector.state.publish(message)
        injector.state.publish(encode_state(now + 50_000_000, 0.05, 0.0))
        assert spinner.wait_for(lambda: now + 50_000_000 in probe.commands, 10.0)
        omega_before = sim.plant.state.omega
        nan_command = encode_command(now, 0.0)
        nan_command.velocity = [math.nan]
        injector.command.publish(nan_command)
        assert spinner.wait_for(lambda: sim.counts['rejected_commands'] == 1, 10.0)
        assert spinner.wait_for(lambda: any(
            status.name == 'uwr_controller_node: control'
            and status.level == DiagnosticStatus.WARN for status in injector.diagnostics),
            5.0)
    assert control.counts['rejected_states'] == 4
    assert control.counts['rejected_references'] == 1
    answered = [stamp for stamp in probe.commands if stamp > now]
    assert answered == [now + 50_000_000]  # nothing refused turned into a command
    assert math.isfinite(probe.commands[now + 50_000_000].omega_ref)
    assert sim.plant.state.omega == omega_before


def _bad_states(now: int):
    """One Odometry per floating-point field holding NaN, +inf or -inf; x and xdot huge; a
    stamp before time 0."""
    bad_values = itertools.cycle([math.nan, math.inf, -math.inf])
    messages = []
    for part in ('pose', 'twist'):
        for vector, axes in (('position', 'xyz'), ('orientation', 'xyzw')) if part == 'pose' \
                else (('linear', 'xyz'), ('angular', 'xyz')):
            for axis in axes:
                message = encode_state(now, 0.0, 0.0)
                inner = getattr(getattr(message, part), part)  # pose.pose, twist.twist
                setattr(getattr(inner, vector), axis, next(bad_values))
                messages.append(message)
        for index in range(36):
            message = encode_state(now, 0.0, 0.0)
            getattr(message, part).covariance[index] = next(bad_values)
            messages.append(message)
    messages += [encode_state(now, 1e9, 0.0), encode_state(now, 0.0, -1e9)]
    before_zero = encode_state(now, 0.0, 0.0)
    before_zero.header.stamp.sec = -1
    return messages + [before_zero]


def _bad_references(now: int):
    offsets = [j * 10_000_000 for j in range(10)]
    messages = []
    for index in (0, 9):
        for field, value in (('positions', math.nan), ('velocities', math.inf),
                             ('accelerations', -math.inf), ('effort', math.nan),
                             ('positions', 1e9)):
            message = encode_reference(now, offsets, [(0.0, 0.0, 0.0)] * 10)
            setattr(message.points[index], field, [value])
            messages.append(message)
    message = encode_reference(now, offsets, [(0.0, 0.0, 0.0)] * 10)
    message.points[4].time_from_start = message.points[3].time_from_start  # not increasing
    messages.append(message)
    message = encode_reference(now, offsets, [(0.0, 0.0, 0.0)] * 10)
    message.header.stamp.sec = -1
    return messages + [message]


def _bad_commands(now: int):
    messages = []
    for field in ('position', 'velocity', 'effort'):
        for joint in (0, 1):
            for value in (math.nan, math.inf, -math.inf):
                message = JointState(name=[contract.THRUSTER_JOINT, 'other'],
                                     position=[0.0, 0.0], velocity=[1.0, 1.0],
                                     effort=[0.0, 0.0])
                message.header.stamp.sec = now // 10 ** 9
                getattr(message, field)[joint] = value
                messages.append(message)
    huge = encode_command(now, 1e9)
    unnamed = encode_command(now, 1.0)
    unnamed.name = ['x']
    before_zero = encode_command(now, 1.0)
    before_zero.header.stamp.sec = -1
    return messages + [huge, unnamed, before_zero]


def test_every_bad_value_in_every_field_is_refused_and_counted(ros):
    """Each message carries one bad value (unused fields too): each is refused, counted, and
    none reaches a command or the plant."""
    with refusal_rig(ros) as (control, sim, injector, probe, spinner):
        now = control.get_clock().now().nanoseconds
        sent = {}
        for publisher, messages, counts, key in (
                (injector.state, _bad_states(now), control.counts, 'rejected_states'),
                (injector.reference, _bad_references(now), control.counts,
                 'rejected_references'),
                (injector.command, _bad_commands(now), sim.counts, 'rejected_commands')):
            sent[key] = len(messages)
            for count, message in enumerate(messages, 1):  # one at a time: none is dropped
                publisher.publish(message)
                assert spinner.wait_for(lambda c=counts, k=key, n=count: c[k] == n, 5.0), \
                    (key, count)
        omega = sim.plant.state.omega
    print(f'bad messages refused: {sent}')
    assert sent['rejected_states'] == 85 + 3 and sent['rejected_commands'] == 21
    assert [stamp for stamp in probe.commands if stamp >= 0] == []  # not one command
    assert control.counts['commands'] == 0 and sim.counts['commands'] == 0
    assert sim.plant.state.omega == omega == 0.0


@pytest.mark.parametrize('executable', ['uwr_sim_node', 'uwr_trajectory_node',
                                        'uwr_controller_node'])
@pytest.mark.parametrize('signum', [signal.SIGINT, signal.SIGTERM])
def test_signals_end_each_node_with_exit_code_0(executable, signum):
    env = {**os.environ, 'ROS_DOMAIN_ID': str(next_domain_id()),
           'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST'}
    process = subprocess.Popen([console_script(executable)], stdout=subprocess.PIPE,
                               stderr=subprocess.PIPE, text=True, env=env)
    assert wait_for(lambda: process.poll() is not None or own_shm_segments(process.pid), 30)
    assert process.poll() is None
    segments = own_shm_segments(process.pid)
    assert len(segments) == 1, segments  # its participant's, with its lock file
    process.send_signal(signum)
    out, err = process.communicate(timeout=15)
    assert process.returncode == 0, err
    assert 'Traceback' not in err + out
    # the node ends without deleting its DDS participant (a Fast DDS deadlock) yet leaves
    # no shared memory behind
    assert not any(os.path.exists(path) for path in (segments[0], segments[0] + '_el'))


def test_a_flood_of_refusals_is_logged_once_a_second_with_how_many_were_held(ros, capfd):
    node = SimNode(context=ros.context)
    try:
        capfd.readouterr()
        for index in range(50):
            node.warn_throttled('command', f'command refused: bad {index}')
        node.warn_throttled('clock', 'clock refused')  # another site has its own period
        time.sleep(1.05)
        node.warn_throttled('command', 'command refused: bad again')
        lines = [line for line in capfd.readouterr().err.splitlines() if 'refused' in line]
    finally:
        node.destroy_node()
    assert [line.split(']: ', 1)[1] for line in lines] == [
        'command refused: bad 0', 'clock refused',
        'command refused: bad again (49 more like it in the last 1 s)']


def test_a_controller_waiting_for_its_first_state_logs_no_error(ros, tmp_path):
    """Before the first state the watchdog's zero is the expected start (INFO); once states
    have come and stop, it is an error of the loop."""
    from ros_helpers import bring_up, lifecycle_manager, stop_processes
    log = tmp_path / 'controller.log'
    with open(log, 'w') as stream:
        controller = subprocess.Popen(
            [console_script('uwr_controller_node')], stdout=stream, stderr=subprocess.STDOUT,
            env={**os.environ, 'ROS_DOMAIN_ID': str(ros.domain_id),
                 'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST'})
    try:
        with lifecycle_manager(ros.context, 'uwr_controller_node') as lifecycle:
            bring_up(lifecycle, 'uwr_controller_node')
        assert wait_for(lambda: 'no state yet' in log.read_text(), 10.0), log.read_text()
    finally:
        assert stop_processes({'controller': controller}) == {'controller': 0}
    lines = log.read_text().splitlines()
    assert any('[INFO]' in line and 'no state yet: commanding 0' in line for line in lines)
    assert not any('[ERROR]' in line for line in lines), lines
