"""Managed nodes over real DDS: nothing moves before activation, only zeros after deactivate,
the e-stop or a failed configure; all through the standard lifecycle services."""

import threading
import time

from diagnostic_msgs.msg import DiagnosticArray
from lifecycle_msgs.msg import TransitionEvent
from lifecycle_msgs.srv import GetAvailableTransitions
import pytest
from rclpy.executors import SingleThreadedExecutor
from rclpy.lifecycle import TransitionCallbackReturn
from rclpy.parameter import Parameter
from ros_helpers import SpinningExecutor, serve_emulator, spinning
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool
from test_ros_safety import Injector

from uwr_control.nodes.controller_node import ControllerNode
from uwr_msgs_json import contract
from uwr_msgs_json.parameters import MOTOR_SPEED_LIMIT
from uwr_msgs_json.ros.lifecycle import LifecycleClient, LifecycleError
from uwr_msgs_json.ros.messages import encode_command, encode_reference, encode_state
from uwr_msgs_json.ros.qos import qos_profile
from uwr_sim.nodes.station_bridge_node import StationBridge

pytestmark = pytest.mark.ros
CONTROLLER = 'uwr_controller_node'
PERIOD_S = 0.01  # the control period of the fed loop, and the controller's watchdog_period


class Operator(Injector):
    """Feeds a 100 Hz loop (states at rest, references 0.1 m away: every answer is a non-zero
    command), hears the commands, the transition events and the diagnostics, publishes the
    e-stop and calls the lifecycle services."""

    def __init__(self, context, managed=(CONTROLLER,), feed: bool = True) -> None:
        """Publishers, subscriptions, lifecycle clients; feeding starts at once."""
        super().__init__(context)
        self.commands = []  # (arrival [monotonic s], frame_id, omega_ref)
        self.events = []  # (start label, goal label) of the controller's transitions
        self.reports = {}
        self.reference_x = 0.1  # [m] where the fed path is; the robot stays at 0
        self.estop = self.create_publisher(Bool, contract.ESTOP.name,
                                           qos_profile(contract.ESTOP))
        self.create_subscription(JointState, contract.COMMAND.name, lambda m: self.commands.append(
            (time.monotonic(), m.header.frame_id, m.velocity[0])),
            qos_profile(contract.COMMAND, 'observer'))
        self.create_subscription(TransitionEvent, f'/{CONTROLLER}/transition_event',
                                 lambda m: self.events.append((m.start_state.label,
                                                               m.goal_state.label)), 10)
        self.create_subscription(DiagnosticArray, contract.DIAGNOSTICS.name, lambda m: [
            self.reports.__setitem__(s.name, {p.key: p.value for p in s.values})
            for s in m.status], qos_profile(contract.DIAGNOSTICS, 'observer'))
        self.lifecycle = LifecycleClient(self, managed)
        self.transitions = self.create_client(GetAvailableTransitions,
                                              f'/{CONTROLLER}/get_available_transitions')
        if feed:
            self.create_timer(PERIOD_S, self._feed)

    def _feed(self) -> None:
        stamp_ns = self.get_clock().now().nanoseconds
        self.reference.publish(encode_reference(stamp_ns, [0], [(self.reference_x, 0.0, 0.0)]))
        self.state.publish(encode_state(stamp_ns, 0.0, 0.0))

    def commands_matched(self) -> bool:
        """True once the controller's command publisher reaches us."""
        return self.count_publishers(contract.COMMAND.name) >= 1

    def since(self, t: float) -> list:
        """The commands that arrived after t: (frame_id, omega_ref)."""
        return [(frame, omega) for arrival, frame, omega in list(self.commands) if arrival > t]

    def stop(self, value: bool) -> float:
        """Publish the e-stop (true) or clear it (false); when it was published."""
        published = time.monotonic()
        self.estop.publish(Bool(data=value))
        return published


def _answering(commands) -> list:
    return [omega for frame, omega in commands if frame not in contract.ZERO_FRAME_IDS]


def _zeros_from_the_first(commands) -> bool:
    """From the first disarmed zero on (the one the transition or the stop sent), nothing but
    disarmed zeros: the command topic is ordered, so a later arrival was published later
    (what was in flight before it may still come first: it is not counted against)."""
    first = next((i for i, (frame, _) in enumerate(commands)
                  if frame == contract.DISARMED_FRAME_ID), None)
    return first is not None and _only_disarmed_zeros(commands[first:])


def _only_disarmed_zeros(commands) -> bool:
    return bool(commands) and all(frame == contract.DISARMED_FRAME_ID and omega == 0.0
                                  for frame, omega in commands)


@pytest.fixture
def rig(ros):
    """An unconfigured controller (its own process's node, in-process) and an Operator."""
    control = ControllerNode(context=ros.context, parameter_overrides=[
        Parameter('watchdog_period', value=PERIOD_S)])
    operator = Operator(ros.context)
    with spinning(ros.context, control, operator) as spinner:
        assert operator.lifecycle.wait_for_services(CONTROLLER, 10)
        assert spinner.wait_for(lambda: operator.state.get_subscription_count() >= 1
                                and operator.commands_matched(), 10)
        yield control, operator, spinner


def _commands_after(spinner, operator, since: float, count: int) -> list:
    """The first count commands the operator got after since (waited for: a loaded machine
    sends them later, never fewer); AssertionError if they do not come within 10 s."""
    assert spinner.wait_for(lambda: len(operator.since(since)) >= count, 10), \
        operator.since(since)
    return operator.since(since)[:count]


def test_the_controller_is_armed_only_while_active_through_the_lifecycle_services(rig):
    control, operator, spinner = rig
    lifecycle = operator.lifecycle
    assert lifecycle.state(CONTROLLER) == 'unconfigured'
    # fed valid states and references: zeros only, at the watchdog period (the plant holds
    # zero)
    assert _only_disarmed_zeros(_commands_after(spinner, operator, time.monotonic(), 10))

    lifecycle.change(CONTROLLER, 'configure')
    assert lifecycle.state(CONTROLLER) == 'inactive'
    assert _only_disarmed_zeros(_commands_after(spinner, operator, time.monotonic(), 6))

    lifecycle.change(CONTROLLER, 'activate')
    activated = time.monotonic()
    assert spinner.wait_for(lambda: len(_answering(operator.since(activated))) > 20, 5)
    assert all(omega != 0.0 for omega in _answering(operator.since(activated)))

    deactivated = time.monotonic()
    lifecycle.change(CONTROLLER, 'deactivate')
    changed = time.monotonic()  # the answers before it may still arrive: then only zeros
    assert spinner.wait_for(lambda: len(operator.since(changed)) >= 10, 10)
    assert _zeros_from_the_first(operator.since(deactivated))
    assert lifecycle.state(CONTROLLER) == 'inactive'

    lifecycle.change(CONTROLLER, 'activate')  # armed again: it answers again
    again = time.monotonic()
    assert spinner.wait_for(lambda: len(_answering(operator.since(again))) > 20, 5)

    future = operator.transitions.call_async(GetAvailableTransitions.Request())
    assert spinner.wait_for(future.done, 5)
    labels = {t.transition.label for t in future.result().available_transitions}
    assert labels == {'deactivate', 'shutdown'}
    with pytest.raises(LifecycleError, match='refused cleanup'):  # not from active
        lifecycle.change(CONTROLLER, 'cleanup')
    assert lifecycle.state(CONTROLLER) == 'active'  # the node lives on, as it was

    lifecycle.change(CONTROLLER, 'deactivate')
    lifecycle.change(CONTROLLER, 'cleanup')
    assert lifecycle.state(CONTROLLER) == 'unconfigured' and control.loop is None
    configure = [('unconfigured', 'configuring'), ('configuring', 'inactive')]
    activate = [('inactive', 'activating'), ('activating', 'active')]
    deactivate = [('active', 'deactivating'), ('deactivating', 'inactive')]
    cleanup = [('inactive', 'cleaningup'), ('cleaningup', 'unconfigured')]
    expected = configure + activate + deactivate + activate + deactivate + cleanup
    assert spinner.wait_for(lambda: len(operator.events) >= len(expected), 5)
    assert operator.events == expected  # on ~/transition_event (the refusal: no event)


def test_the_estop_zeroes_within_a_period_and_holds_until_cleared_and_activated(rig):
    control, operator, spinner = rig
    lifecycle = operator.lifecycle
    lifecycle.change(CONTROLLER, 'configure')
    lifecycle.change(CONTROLLER, 'activate')
    armed = time.monotonic()
    assert spinner.wait_for(lambda: len(_answering(operator.since(armed))) > 20, 5)

    stopped = operator.stop(True)  # (how fast: benchmarks/bench_ros.py measures it)
    assert spinner.wait_for(lambda: lifecycle.state(CONTROLLER) == 'inactive', 5)
    inactive = time.monotonic()
    assert spinner.wait_for(lambda: len(operator.since(inactive)) >= 6, 10)
    assert _zeros_from_the_first(operator.since(stopped))
    with pytest.raises(LifecycleError, match='refused activate'):
        lifecycle.change(CONTROLLER, 'activate')  # latched: refused
    assert spinner.wait_for(lambda: operator.reports.get(
        'uwr_controller_node: control', {}).get('estop') == 'true', 5)
    assert operator.reports['uwr_controller_node: control']['estops'] == '1'

    cleared = operator.stop(False)
    assert spinner.wait_for(lambda: not control.estop, 5)
    # cleared is not armed: still only zeros until activated
    assert _only_disarmed_zeros(_commands_after(spinner, operator, cleared, 4))
    lifecycle.change(CONTROLLER, 'activate')
    again = time.monotonic()
    assert spinner.wait_for(lambda: len(_answering(operator.since(again))) > 20, 5)
    assert control.estops == 1


def test_rearming_after_an_estop_leads_back_from_where_the_robot_is(rig):
    """The path ran 2 m away while disarmed: re-armed, the controller starts from the robot
    (no step to the motor limit, as the first arming toward it makes) and blends back."""
    control, operator, spinner = rig
    operator.reference_x = 2.0
    lifecycle = operator.lifecycle
    lifecycle.change(CONTROLLER, 'configure')
    lifecycle.change(CONTROLLER, 'activate')
    armed = time.monotonic()
    assert spinner.wait_for(lambda: len(_answering(operator.since(armed))) > 10, 5)
    assert max(map(abs, _answering(operator.since(armed)))) == MOTOR_SPEED_LIMIT
    operator.stop(True)
    assert spinner.wait_for(lambda: lifecycle.state(CONTROLLER) == 'inactive', 5)
    operator.stop(False)
    assert spinner.wait_for(lambda: not control.estop, 5)
    again = time.monotonic()  # (before: the first answer can come before the call returns)
    lifecycle.change(CONTROLLER, 'activate')
    assert spinner.wait_for(lambda: len(_answering(operator.since(again))) > 10, 5)
    answers = _answering(operator.since(again))[:10]
    # the first answers the robot where it is (0); then the blend's own pull, no step
    assert abs(answers[0]) < 1.0 and max(map(abs, answers)) < 0.5 * MOTOR_SPEED_LIMIT, answers
    assert control.counts['rejoins'] == 1


def test_a_restarted_controller_finds_the_latched_estop_and_stays_disarmed(ros):
    """Transient-local: a stop published before the node existed still holds it."""
    operator = Operator(ros.context)
    executor = SingleThreadedExecutor(context=ros.context)
    executor.add_node(operator)
    spinner = SpinningExecutor(executor)
    control = None
    try:
        operator.stop(True)
        control = ControllerNode(context=ros.context)
        executor.add_node(control)
        assert spinner.wait_for(lambda: control.estop, 10)
        operator.lifecycle.change(CONTROLLER, 'configure')
        with pytest.raises(LifecycleError, match=r'refused activate \(in state inactive\): '
                           'activate refused: the e-stop is latched'):  # its own reason
            operator.lifecycle.change(CONTROLLER, 'activate')
        assert _only_disarmed_zeros(_commands_after(spinner, operator, time.monotonic(), 6))
    finally:
        spinner.stop()
        for node in (control, operator):
            if node is not None:
                node.destroy_node()


def test_a_destroyed_managed_node_lets_a_later_one_of_its_name_log_to_rosout(ros):
    """rclpy 7.1.6 kept a destroyed lifecycle node's rcl node (its state machine holds it)
    until garbage collection: the next node of that name in the process logged over the old
    one's /rosout publisher, and a refusal's reason never came (a suite run's flake)."""
    from ros_helpers import RosContext
    earlier = RosContext()
    try:
        destroyed = ControllerNode(context=earlier.context)
        destroyed.destroy_node()  # and still referenced: not collected
        control = ControllerNode(context=ros.context, parameter_overrides=[
            Parameter('mass_min', value=500.0)])
        operator = Operator(ros.context, feed=False)
        with spinning(ros.context, control, operator):
            with pytest.raises(LifecycleError, match='configure failed: mass_min must be <'):
                operator.lifecycle.change(CONTROLLER, 'configure')
        assert destroyed.lifecycle_state == 'destroyed'  # (the state machine's gone: not read)
    finally:
        earlier.close()


def test_a_bad_parameter_fails_configure_with_the_reason_and_stays_unconfigured(ros):
    control = ControllerNode(context=ros.context, parameter_overrides=[
        Parameter('mass_min', value=500.0)])  # in range, above mass_max: inconsistent
    operator = Operator(ros.context)
    with spinning(ros.context, control, operator) as spinner:
        with pytest.raises(LifecycleError, match=r'refused configure \(in state '
                           r'unconfigured\): configure failed: mass_min must be < mass_max'):
            operator.lifecycle.change(CONTROLLER, 'configure')  # the reason it logged
        assert operator.lifecycle.state(CONTROLLER) == 'unconfigured'
        assert 'mass_min must be < mass_max' in control.configure_error
        assert spinner.wait_for(lambda: any(  # and its diagnostics say why
            'configure failed: mass_min must be < mass_max' in status.message
            for status in list(operator.diagnostics)), 5)
        assert _only_disarmed_zeros(_commands_after(spinner, operator, time.monotonic(), 6))
        # fixed while unconfigured (the value is only range-checked now), configure passes
        control.set_parameters([Parameter('mass_min', value=50.0)])
        operator.lifecycle.change(CONTROLLER, 'configure')
        assert operator.lifecycle.state(CONTROLLER) == 'inactive'


def test_a_refusal_by_another_loops_node_of_the_same_name_says_so(ros):
    """Two loops on one domain: the configure a launcher asks of its controller is answered
    by the other loop's, active already. The refusal says another loop runs there and how
    to keep them apart, not "its log says why" (that log is the other loop's)."""
    theirs = [ControllerNode(context=ros.context) for _ in range(2)]
    for node in theirs:  # (in-process: two services of one name answer a call both)
        assert node.trigger_configure() == TransitionCallbackReturn.SUCCESS
        assert node.trigger_activate() == TransitionCallbackReturn.SUCCESS
    operator = Operator(ros.context, feed=False)
    with spinning(ros.context, *theirs, operator) as spinner:
        assert spinner.wait_for(lambda: sum(
            name == CONTROLLER for name, _ in operator.get_node_names_and_namespaces()) == 2, 10)
        with pytest.raises(LifecycleError, match=(
                rf'refused configure \(in state active\): 2 nodes named /{CONTROLLER} are on '
                rf'ROS_DOMAIN_ID {ros.domain_id}: another loop runs there; give each loop its '
                r'own --domain-id \(or --namespace\)')):
            operator.lifecycle.change(CONTROLLER, 'configure')


def test_the_bridge_streams_commands_to_the_station_only_while_active(ros, tmp_path):
    """configure opens the link (states flow), activate forwards commands, deactivate sends
    the station zero and keeps the link, the e-stop does the same, cleanup closes it."""
    key = tmp_path / 'station.key'
    emulator, stop_emulator = serve_emulator(key, mode='realtime', failsafe_timeout=30.0)
    bridge = StationBridge(context=ros.context, parameter_overrides=[
        Parameter('mode', value='realtime'), Parameter('station_port', value=emulator.port),
        Parameter('key_file', value=str(key)),
        Parameter('command_source', value='uwr_test_injector')])  # the operator commands
    operator = Operator(ros.context, managed=('uwr_station_bridge',), feed=False)
    states = []
    operator.create_subscription(JointState, contract.THRUSTER_STATE.name,
                                 lambda m: states.append(time.monotonic()),
                                 qos_profile(contract.THRUSTER_STATE, 'observer'))
    executor = SingleThreadedExecutor(context=ros.context)
    for node in (bridge, operator):
        executor.add_node(node)
    spinner = SpinningExecutor(executor)
    commanding, finished = threading.Event(), threading.Event()

    def command_thrust():  # a controller that never stops asking for 50 rad/s
        while not finished.is_set():
            if commanding.is_set():
                operator.command.publish(encode_command(time.time_ns(), 50.0))
            time.sleep(PERIOD_S)
    threading.Thread(target=command_thrust, daemon=True).start()
    lifecycle = operator.lifecycle
    name = 'uwr_station_bridge'
    try:
        assert lifecycle.wait_for_services(name, 10)
        commanding.set()
        time.sleep(0.5)
        assert emulator.active is None and not states  # unconfigured: no link
        lifecycle.change(name, 'configure')
        assert spinner.wait_for(lambda: bridge.link.up and len(states) > 10, 10)
        time.sleep(0.3)
        assert emulator.counts.get('received_command', 0) == 0  # inactive: none forwarded
        lifecycle.change(name, 'activate')
        assert spinner.wait_for(lambda: emulator.command == 50.0, 5)
        lifecycle.change(name, 'deactivate')
        assert spinner.wait_for(lambda: emulator.command == 0.0, 5)  # sent before the reply
        received = emulator.counts['received_command']
        time.sleep(0.3)
        assert emulator.counts['received_command'] == received and emulator.command == 0.0
        assert bridge.link.up  # the link is kept
        lifecycle.change(name, 'activate')
        assert spinner.wait_for(lambda: emulator.command == 50.0, 5)
        operator.stop(True)
        assert spinner.wait_for(lambda: emulator.command == 0.0, 5)
        assert spinner.wait_for(lambda: lifecycle.state(name) == 'inactive', 5)
        time.sleep(0.3)
        assert emulator.command == 0.0
        operator.stop(False)
        assert spinner.wait_for(lambda: not bridge.estop, 5)
        lifecycle.change(name, 'cleanup')
        assert bridge.link is None
        assert spinner.wait_for(lambda: emulator.active is None, 5)
    finally:
        finished.set()
        spinner.stop()
        for node in (bridge, operator):
            node.destroy_node()
        stop_emulator()
    assert emulator.failsafe_trips == 0  # zero came from the bridge, not the robot's timeout


def test_uwr_estop_stops_and_releases_a_running_controller(rig, ros):
    """The operator's command: true disarms and deactivates; --release clears; --hold keeps
    the stop published until SIGINT (exit 0 each time, the controller confirmed)."""
    import os
    import signal
    import subprocess

    from conftest import console_script
    control, operator, spinner = rig
    operator.lifecycle.change(CONTROLLER, 'configure')
    operator.lifecycle.change(CONTROLLER, 'activate')
    env = dict(os.environ, ROS_DOMAIN_ID=str(ros.domain_id))
    done = subprocess.run([console_script('uwr_estop')], env=env, capture_output=True,
                          text=True, timeout=60)
    assert done.returncode == 0 and 'confirmed by uwr_controller_node' in done.stderr, \
        done.stderr
    assert spinner.wait_for(lambda: operator.lifecycle.state(CONTROLLER) == 'inactive', 5)
    assert control.estop and not control.armed
    done = subprocess.run([console_script('uwr_estop'), '--release'], env=env,
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 0 and 'released published; confirmed by uwr_controller_node' \
        in done.stderr, done.stderr
    assert spinner.wait_for(lambda: not control.estop, 5)
    held = subprocess.Popen([console_script('uwr_estop'), '--hold'], env=env,
                            stderr=subprocess.PIPE, text=True)
    try:
        first = held.stderr.readline()
        assert 'confirmed by uwr_controller_node' in first and 'not confirmed' not in first, \
            first
        assert spinner.wait_for(lambda: control.estop, 5)
    finally:
        held.send_signal(signal.SIGINT)
        try:
            code = held.wait(timeout=30)
        except subprocess.TimeoutExpired:
            held.kill()
            code = f'none: killed 30 s after SIGINT, its stderr after the first line: ' \
                   f'{held.communicate()[1]!r}'
    assert code == 0, code


def test_a_call_waiting_for_an_answer_ends_at_once_when_its_caller_is_interrupted(ros):
    """The launcher's calls give up on a signal (its STOP), not at their deadline: a node
    stopped by the same Ctrl-C never answers, and waiting the call's 10 s out ended the run
    with exit code 2 and an error instead of 'interrupted'."""
    from lifecycle_msgs.srv import ChangeState, GetState
    from rclpy.node import Node

    from uwr_msgs_json.ros.lifecycle import LifecycleInterrupted
    mute = Node('mute', context=ros.context)  # its service is never spun: no answer comes
    for service_type, name in ((GetState, 'get_state'), (ChangeState, 'change_state')):
        mute.create_service(service_type, f'mute/{name}', lambda request, response: response)
    caller = Node('caller', context=ros.context)
    interrupted = threading.Event()
    client = LifecycleClient(caller, ['mute'], interrupted=interrupted.is_set)
    executor = SingleThreadedExecutor(context=ros.context)
    executor.add_node(caller)
    spinner = SpinningExecutor(executor)
    try:
        assert client.wait_for_services('mute', 30)
        threading.Timer(0.3, interrupted.set).start()
        with pytest.raises(LifecycleInterrupted, match='mute/get_state: interrupted'):
            client.state('mute', timeout=60)
        assert client.retries == 0  # given up within its first attempt, not asked again
    finally:
        spinner.stop()
        caller.destroy_node()
        mute.destroy_node()
