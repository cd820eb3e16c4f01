"""Only the controller moves the robot, and every stop stops it: the e-stop from a publisher
of any QoS (before a node starts too), confirmed by name, never held up by a control step;
commands from anyone but the controller, or labelled zero but not zero, refused."""

import os
import subprocess
import sys
import time

from conftest import REPO, console_script
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
import pytest
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSPresetProfiles, ReliabilityPolicy
from ros_helpers import armed, serve_emulator, spinning
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool

from uwr_control.nodes.controller_node import ControllerNode
from uwr_msgs_json import contract
from uwr_msgs_json.ros.estop_guard import EstopGuard
from uwr_msgs_json.ros.messages import encode_command
from uwr_msgs_json.ros.qos import qos_profile
from uwr_sim.nodes.sim_node import SimNode
from uwr_sim.nodes.station_bridge_node import StationBridge

pytestmark = pytest.mark.ros
sys.path.insert(0, os.path.join(REPO, 'benchmarks'))
import bench_ros  # noqa: E402


def _profile(kind: str):
    """The QoS of an e-stop publisher: uwr_estop's, ros2 topic pub's default, best effort."""
    return bench_ros._estop_qos(kind)


@pytest.mark.parametrize('kind', bench_ros.ESTOP_PUBLISHERS)
def test_an_estop_from_a_publisher_of_any_qos_disarms_the_controller_and_the_sim(ros, kind):
    """`ros2 topic pub /uwr/estop ...` (reliable, volatile) and a best-effort button were
    incompatible with the one transient-local subscription, and ignored."""
    control = armed(ControllerNode(context=ros.context))
    sim = SimNode(context=ros.context, parameter_overrides=[Parameter('mode', value='realtime')])
    button = Node('uwr_test_button', context=ros.context)
    estop = button.create_publisher(Bool, contract.ESTOP.name, _profile(kind))
    with spinning(ros.context, control, sim, button) as spinner:
        assert spinner.wait_for(lambda: estop.get_subscription_count() >= 2, 10)
        assert control.armed and not sim.estop
        estop.publish(Bool(data=True))
        assert spinner.wait_for(lambda: control.estop and sim.estop, 5)
        assert not control.armed and sim.side.hold.value == 0.0
        assert spinner.wait_for(lambda: control.lifecycle_state == 'inactive', 5)
        assert control.estops == 1 and sim.estop_guard.stops == 1
        time.sleep(0.1)
        estop.publish(Bool(data=False))
        assert spinner.wait_for(lambda: not control.estop and not sim.estop, 5)
        assert control.estops == 1  # one stop, however many subscriptions heard it


def test_a_stop_published_before_the_nodes_started_holds(ros):
    """uwr_estop --hold (transient-local) before the controller and the sim start: both find
    it latched, and activation is refused."""
    button = Node('uwr_test_button', context=ros.context)
    estop = button.create_publisher(Bool, contract.ESTOP.name, _profile('uwr_estop'))
    estop.publish(Bool(data=True))
    control = ControllerNode(context=ros.context)
    sim = SimNode(context=ros.context)
    with spinning(ros.context, control, sim, button) as spinner:
        assert spinner.wait_for(lambda: control.estop and sim.estop, 10)
        from rclpy.lifecycle import TransitionCallbackReturn
        assert control.trigger_configure() == TransitionCallbackReturn.SUCCESS
        control.trigger_activate()
        assert not control.armed and control.lifecycle_state == 'inactive'


def test_a_release_older_than_a_stop_taken_never_clears_it(ros):
    """Copies (three subscriptions) are dropped; a stop is always taken; a release only when
    newer than every stop, so a reordered old release cannot undo a newer stop."""
    owner = Node('uwr_test_owner', context=ros.context)
    calls = []
    guard = EstopGuard(owner, lambda first: calls.append(('stop', first)),
                       lambda: calls.append(('release',)))
    try:
        on = guard._on_message  # what the guard's subscriptions call
        on(Bool(data=True), {'source_timestamp': 100})
        on(Bool(data=True), {'source_timestamp': 100})  # the same stop, another subscription
        assert calls == [('stop', True)] and guard.latched and guard.taken == 1
        on(Bool(data=False), {'source_timestamp': 50})  # a release published before it
        assert guard.latched and guard.refused_releases == 1
        on(Bool(data=True), {'source_timestamp': 40})  # an old stop: still a stop
        assert calls[-1] == ('stop', False) and guard.latched
        on(Bool(data=False), {'source_timestamp': 150})
        assert calls[-1] == ('release',) and not guard.latched
        on(Bool(data=False), {'source_timestamp': 150})  # its copy: nothing
        assert len(calls) == 3 and guard.stops == 1
    finally:
        guard.stop()
        owner.destroy_node()


def _uwr_estop(ros, *arguments) -> subprocess.CompletedProcess:
    env = dict(os.environ, ROS_DOMAIN_ID=str(ros.domain_id))
    return subprocess.run([console_script('uwr_estop'), '--timeout', '5', *arguments],
                          env=env, capture_output=True, text=True, timeout=60)


def test_uwr_estop_names_who_confirmed_and_fails_when_the_controller_did_not(ros):
    """It exited 0 once any subscriber (a recorder, ros2 topic echo) acknowledged."""
    listener = Node('uwr_test_echo', context=ros.context)  # an echo: no acting node
    listener.create_subscription(Bool, contract.ESTOP.name, lambda message: None,
                                 qos_profile(contract.ESTOP, 'consumer'))
    with spinning(ros.context, listener):
        done = _uwr_estop(ros)
    assert done.returncode == 1, done.stderr
    assert 'confirmed by no node; not confirmed by uwr_controller_node' in done.stderr
    control = armed(ControllerNode(context=ros.context))
    sim = SimNode(context=ros.context)
    with spinning(ros.context, control, sim) as spinner:
        done = _uwr_estop(ros)
        assert done.returncode == 0, done.stderr
        assert 'e-stop published; confirmed by uwr_controller_node, uwr_sim_node' \
            in done.stderr
        assert control.estop and not control.armed and sim.estop
        done = _uwr_estop(ros, '--release')
        assert done.returncode == 0, done.stderr
        assert 'released published; confirmed by uwr_controller_node, uwr_sim_node' \
            in done.stderr
        assert spinner.wait_for(lambda: not control.estop and not sim.estop, 5)
        done = _uwr_estop(ros, '--expect', 'uwr_station_bridge')  # not running
        assert done.returncode == 1 and 'not confirmed by uwr_station_bridge' in done.stderr


class Commander(Node):
    """A node publishing thruster commands with the contract's QoS, under a name of its own."""

    def __init__(self, context, name: str) -> None:
        """The publisher."""
        super().__init__(name, context=context)
        self.command = self.create_publisher(JointState, contract.COMMAND.name,
                                             qos_profile(contract.COMMAND))

    def send(self, omega_ref: float, frame_id: str = '', stamp_ns: int = 0) -> None:
        """One command stamped now (or stamp_ns), labelled frame_id."""
        command = encode_command(stamp_ns or time.time_ns(), omega_ref)
        command.header.frame_id = frame_id
        self.command.publish(command)


def test_the_sim_takes_commands_from_the_controller_only(ros):
    """A DDS peer publishing on the command topic drove the plant; now every command is
    refused while it is there (the thrust held at 0), counted and named in diagnostics."""
    sim = SimNode(context=ros.context, parameter_overrides=[Parameter('mode', value='realtime')])
    controller = Commander(ros.context, 'uwr_controller_node')
    reports = []
    watcher = Node('uwr_test_watcher', context=ros.context)
    watcher.create_subscription(DiagnosticArray, contract.DIAGNOSTICS.name,
                                lambda m: reports.extend(m.status),
                                qos_profile(contract.DIAGNOSTICS, 'observer'))
    with spinning(ros.context, sim, controller, watcher) as spinner:
        assert spinner.wait_for(lambda: sim.topics.command.get_publisher_count() >= 1, 10)
        controller.send(100.0)
        assert spinner.wait_for(lambda: sim.side.hold.value == 100.0, 5)
        # (spun apart: its executor stops before it is destroyed)
        with spinning(ros.context, Commander(ros.context, 'uwr_attacker')) as attacking:
            attacker = attacking.executor.get_nodes()[0]
            assert spinner.wait_for(lambda: sim.topics.command.get_publisher_count() >= 2, 10)
            def attacked() -> bool:  # (before the graph shows who sends: unidentified)
                attacker.send(150.0)
                controller.send(100.0)
                return sim.counts['untrusted_commands'] >= 10
            assert spinner.wait_for(attacked, 5)
            assert sim.side.hold.value == 0.0
            assert any('uwr_attacker' in name for name in sim.topics.source.foreign)
            assert spinner.wait_for(lambda: any(
                status.name == 'uwr_sim_node: plant' and status.level == DiagnosticStatus.ERROR
                and any(value.key == 'foreign_command_publishers'
                        and 'uwr_attacker' in value.value for value in status.values)
                for status in list(reports)), 5)
        # gone: taken again once the graph no longer shows it (a controller sends each period)
        def taken_again() -> bool:
            controller.send(60.0)
            return sim.side.hold.value == 60.0
        assert spinner.wait_for(taken_again, 5)
        assert not sim.topics.source.foreign


def test_a_plant_that_joins_late_never_acts_on_an_old_command(ros):
    """The command topic keeps its last samples for observers (transient-local, a recorder
    that matches late), but a plant takes only what comes after it matched: one started
    after 150 rad/s was sent holds 0 until a new command comes."""
    controller = Commander(ros.context, 'uwr_controller_node')
    for k in range(5):
        controller.send(150.0, stamp_ns=time.time_ns() + k)
    sim = SimNode(context=ros.context, parameter_overrides=[Parameter('mode', value='realtime')])
    with spinning(ros.context, sim, controller) as spinner:
        assert spinner.wait_for(lambda: sim.topics.source.trusted(), 10)
        time.sleep(0.3)  # history, were it handed over, has come by now
        assert sim.side.hold.value == 0.0 and sim.counts['commands'] == 0

        def taken() -> bool:
            controller.send(20.0)
            return sim.side.hold.value == 20.0
        assert spinner.wait_for(taken, 5)


def test_a_labelled_zero_that_is_not_zero_is_refused(ros):
    """A command stamped 1 ns, labelled 'watchdog', at 150 rad/s passed every order check."""
    sim = SimNode(context=ros.context, parameter_overrides=[Parameter('mode', value='realtime')])
    controller = Commander(ros.context, 'uwr_controller_node')
    with spinning(ros.context, sim, controller) as spinner:
        assert spinner.wait_for(lambda: sim.topics.command.get_publisher_count() >= 1, 10)
        for frame in contract.ZERO_FRAME_IDS:
            controller.send(150.0, frame, stamp_ns=1)
        assert spinner.wait_for(lambda: sim.counts['rejected_commands'] == 2, 5)
        assert sim.side.hold.value == 0.0
        controller.send(0.0, contract.WATCHDOG_FRAME_ID)  # a true zero: taken
        assert spinner.wait_for(lambda: sim.counts['watchdog_commands'] == 1, 5)


def test_the_bridge_sends_the_station_zero_while_a_foreign_publisher_commands(ros, tmp_path):
    """Armed bridge, the robot at 50 rad/s from the controller: a peer publishing 150 rad/s
    gets it nowhere, and the station is sent zero."""
    key = tmp_path / 'station.key'
    emulator, stop_emulator = serve_emulator(key, mode='realtime', failsafe_timeout=30.0)
    bridge = StationBridge(context=ros.context, parameter_overrides=[
        Parameter('mode', value='realtime'), Parameter('station_port', value=emulator.port),
        Parameter('key_file', value=str(key))])
    controller = Commander(ros.context, 'uwr_controller_node')
    attacker = Commander(ros.context, 'uwr_attacker')
    try:
        with spinning(ros.context, bridge, controller, attacker) as spinner:
            armed(bridge)
            assert spinner.wait_for(lambda: bridge.link.up, 10)
            assert spinner.wait_for(lambda: bridge.topics.command.get_publisher_count() >= 2
                                    and bridge.topics.source.foreign, 10)  # (0.5 s refresh)
            peak = 0.0
            deadline = time.monotonic() + 1.0
            while time.monotonic() < deadline:
                controller.send(50.0)
                attacker.send(150.0)
                peak = max(peak, emulator.command)
                time.sleep(0.01)
            assert peak == 0.0 and emulator.command == 0.0
            assert bridge.counts['untrusted_commands'] > 50
    finally:
        stop_emulator()


def test_no_control_step_holds_up_the_estop(ros):
    """The NMPC at its heaviest allowed setting: each step takes up to its solve budget, and
    the e-stop is taken in the guard's thread meanwhile: the zero goes out at once and
    nothing but zero after it."""
    heaviest = [Parameter('controller', value='nmpc'), Parameter('nmpc_steps', value=200),
                Parameter('nmpc_max_iterations', value=500)]
    control = armed(ControllerNode(context=ros.context, parameter_overrides=heaviest))
    probe = Node('uwr_test_probe', context=ros.context)
    from nav_msgs.msg import Odometry
    from trajectory_msgs.msg import JointTrajectory

    from uwr_msgs_json.ros.messages import encode_reference, encode_state
    state = probe.create_publisher(Odometry, contract.STATE.name, qos_profile(contract.STATE))
    reference = probe.create_publisher(JointTrajectory, contract.REFERENCE.name,
                                       qos_profile(contract.REFERENCE))
    estop = probe.create_publisher(Bool, contract.ESTOP.name, _profile('ros2_topic_pub'))
    arrivals = []
    probe.create_subscription(JointState, contract.COMMAND.name, lambda m: arrivals.append(
        (time.perf_counter(), m.header.frame_id, m.velocity[0])),
        qos_profile(contract.COMMAND, 'observer'))
    # the controller spins alone: its steps hold its executor, not the probe's
    with spinning(ros.context, control) as _, spinning(ros.context, probe) as spinner:
        assert spinner.wait_for(lambda: estop.get_subscription_count() >= 1
                                and state.get_subscription_count() >= 1, 10)
        stamp_ns = time.time_ns()
        reference.publish(encode_reference(stamp_ns, [0, 10 ** 9], [(2.0, 0.0, 0.0)] * 2))
        state.publish(encode_state(stamp_ns, 0.0, 0.0))
        assert spinner.wait_for(lambda: any(frame == '' for _, frame, _ in arrivals), 30)
        now_ns = time.time_ns()
        for k in range(10):  # states that keep the solver busy (the consumer keeps 10)
            state.publish(encode_state(now_ns + k * 1_000_000, 0.0, 0.0))
        time.sleep(0.02)
        stopped = time.perf_counter()
        estop.publish(Bool(data=True))
        assert spinner.wait_for(lambda: any(t > stopped and frame == 'disarmed'
                                            for t, frame, _ in arrivals), 10)
        first = next(t for t, frame, _ in arrivals if t > stopped and frame == 'disarmed')
        time.sleep(0.5)  # the steps in flight end meanwhile: their answers are held back
        after = [(frame, omega) for t, frame, omega in arrivals if t > first]
        assert all(frame == 'disarmed' and omega == 0.0 for frame, omega in after), after
        # not after the steps queued before it (up to 10, each up to its 0.1 s budget): the
        # realtime test below holds the tight bound
        assert first - stopped < 0.1


def test_a_step_that_never_ends_does_not_hold_up_the_estop(ros):
    """The node's callbacks held (the test takes the callback lock every step runs under, as
    a solve that never returns would): the stop's zero still goes out."""
    control = armed(ControllerNode(context=ros.context))
    probe = Node('uwr_test_probe', context=ros.context)
    estop = probe.create_publisher(Bool, contract.ESTOP.name, _profile('ros2_topic_pub'))
    zeros = []
    probe.create_subscription(JointState, contract.COMMAND.name, lambda m: zeros.append(
        time.perf_counter()) if m.header.frame_id == 'disarmed' else None,
        qos_profile(contract.COMMAND, 'observer'))
    with spinning(ros.context, control) as _, spinning(ros.context, probe) as spinner:
        assert spinner.wait_for(lambda: estop.get_subscription_count() >= 2
                                and probe.count_publishers(contract.COMMAND.name) >= 1, 10)
        with control.callback_lock:
            stopped = time.perf_counter()
            estop.publish(Bool(data=True))
            assert spinner.wait_for(lambda: any(t > stopped for t in zeros), 5)
            assert control.estop and not control.armed
        assert spinner.wait_for(lambda: control.lifecycle_state == 'inactive', 5)


def test_a_release_before_the_node_left_active_still_leaves_it_inactive(ros):
    """A stop and its release both taken while a step holds the node (the NMPC under load):
    it must still leave active, or it stays active and disarmed, and an activate call (which
    finds it active) re-arms nothing: the benchmark waited for ever for an answer."""
    control = armed(ControllerNode(context=ros.context))
    probe = Node('uwr_test_probe', context=ros.context)
    estop = probe.create_publisher(Bool, contract.ESTOP.name, _profile('ros2_topic_pub'))
    with spinning(ros.context, control) as spinner, spinning(ros.context, probe):
        assert spinner.wait_for(lambda: estop.get_subscription_count() >= 2, 10)
        with control.callback_lock:
            estop.publish(Bool(data=True))
            assert spinner.wait_for(lambda: control.estop, 5)
            estop.publish(Bool(data=False))
            assert spinner.wait_for(lambda: not control.estop, 5)
        assert spinner.wait_for(lambda: control.lifecycle_state == 'inactive', 5)
        assert not control.armed


@pytest.mark.realtime
def test_every_stop_zeroes_within_a_period_plus_the_ping_pong_p99(ros):
    """For every stop, by each publisher kind and with the heaviest NMPC: the first zero
    arrives within one control period plus the ping-pong p99 measured in the same test, and
    no non-zero command arrives after it."""
    ping = bench_ros.ping_pong(ros.domain_id, 300)
    allowance = 0.01 + ping['rtt_p99_s']
    cases = [bench_ros.estop_latency(ros.domain_id, 10, publisher=kind)
             for kind in bench_ros.ESTOP_PUBLISHERS]
    cases.append(bench_ros.estop_latency(ros.domain_id, 3, publisher='ros2_topic_pub',
                                         controller_parameters=bench_ros.HEAVIEST_NMPC))
    for case in cases:
        assert case['latency_max_s'] <= allowance and case['non_zero_after_stop'] == 0, \
            (case, ping['rtt_p99_s'])


def test_the_default_qos_of_ros2_topic_pub_is_reliable_and_volatile():
    """What the tests above publish as `ros2 topic pub` does (ros2topic's 'default' profile)."""
    profile = QoSPresetProfiles.get_from_short_key('default')
    assert profile.reliability == ReliabilityPolicy.RELIABLE
    assert profile.durability.name == 'VOLATILE'


def test_the_guard_hears_the_estop_only_whatever_its_owner_is_given(ros):
    """A process started for sim time (`-p use_sim_time:=true`, as every lockstep node is):
    the guard stays on wall time. Its /clock subscription woke its thread at every step and
    cost the lockstep loop a third of its steps/s against the GIL."""
    import rclpy
    from rclpy.context import Context
    context = Context()
    rclpy.init(context=context, domain_id=ros.domain_id,
               args=['--ros-args', '-p', 'use_sim_time:=true'])
    control = None
    try:
        control = ControllerNode(context=context)
        assert control.get_parameter('use_sim_time').value is True
        guard = control.estop_guard.node
        assert {subscription.topic_name for subscription in guard.subscriptions} \
            == {contract.ESTOP.name}
        assert not list(guard.timers)
    finally:
        if control is not None:
            control.destroy_node()
        rclpy.try_shutdown(context=context)
