"""The three nodes on one executor over real DDS: lockstep equals the offline loop."""

import pytest
from rclpy.executors import MultiThreadedExecutor, SingleThreadedExecutor
from rclpy.experimental import EventsExecutor
from rclpy.parameter import Parameter
from ros_helpers import LoopProbe, RosContext, SpinningExecutor, armed, spin_until

from uwr_control.controllers import ControllerSettings
from uwr_control.nodes.controller_node import ControllerNode
from uwr_control.nodes.trajectory_node import TrajectoryNode
from uwr_sim.closed_loop import ExperimentConfig, PlantConfig, run_experiment
from uwr_sim.nodes.sim_node import SimNode

pytestmark = pytest.mark.ros

SIM_TIME = [Parameter('use_sim_time', value=True)]


def build_loop(context, duration, controller='rnpc', extra_sim=(), extra_controller=()):
    """Sim, trajectory, controller and a probe; the sim waits for all of them."""
    probe = LoopProbe(context)
    sim = SimNode(context=context, parameter_overrides=[
        Parameter('duration', value=duration), Parameter('min_state_subscribers', value=2),
        Parameter('min_clock_subscribers', value=3), *extra_sim])
    trajectory = TrajectoryNode(context=context, parameter_overrides=SIM_TIME)
    control = armed(ControllerNode(context=context, parameter_overrides=[
        *SIM_TIME, Parameter('controller', value=controller), *extra_controller]))
    return probe, sim, trajectory, control


@pytest.mark.parametrize('executor_type, controller, duration', [
    (SingleThreadedExecutor, 'rnpc', 3.0),
    (SingleThreadedExecutor, 'pi', 3.0),
    (EventsExecutor, 'rnpc', 3.0),  # what run_node spins the nodes with
    # rclpy's MultiThreadedExecutor costs ~0.1 s a step here (docs/performance.md): shorter.
    (MultiThreadedExecutor, 'rnpc', 0.5),
])
def test_lockstep_equals_offline_step_for_step(executor_type, controller, duration):
    ros = RosContext()
    nodes = build_loop(ros.context, duration, controller)
    probe, sim = nodes[0], nodes[1]
    offline = run_experiment(ExperimentConfig(
        plant=PlantConfig(), controller=ControllerSettings(controller=controller),
        duration=duration)).trace
    steps = len(offline['t'])
    executor = executor_type(context=ros.context)
    try:
        for node in nodes:
            executor.add_node(node)
        # the probe's state and command callbacks run in either order (one another's thread
        # under the MultiThreadedExecutor): wait for both of every step
        assert spin_until(executor, lambda: sim.finished and len(probe.commands) == steps
                          and probe.states.keys() >= probe.commands.keys(),
                          timeout=120.0), f'lockstep stopped at step {sim.side.step}'
    finally:
        for node in nodes:
            node.destroy_node()
        ros.close()
    assert sim.side.step == steps
    stamps = sorted(probe.commands)
    assert len(stamps) == steps
    for k, stamp in enumerate(stamps):
        assert stamp == k * 10_000_000
        state = probe.states[stamp]
        assert (state.x, state.xdot, probe.commands[stamp].omega_ref) == (
            offline['x'][k], offline['xdot'][k], offline['omega_ref'][k])  # to the last bit


def test_a_start_gate_is_waited_for_by_name_not_stood_in_for_by_any_subscriber():
    """A lockstep sim with start_gate starts once that node subscribes to the state, not
    when an outside subscriber (a `ros2 topic echo`) makes the count it needs."""
    from nav_msgs.msg import Odometry
    from rclpy.node import Node
    from sensor_msgs.msg import JointState

    from uwr_msgs_json import contract
    from uwr_msgs_json.errors import ParameterError
    from uwr_msgs_json.ros.qos import qos_profile

    def subscriber(name):
        node = Node(name, context=ros.context)
        node.create_subscription(Odometry, contract.STATE.endpoint_name, lambda data: None,
                                 qos_profile(contract.STATE, 'observer'), raw=True)
        return node

    ros = RosContext()
    for bad in ('9lives', 'a/b', 'uwr closed loop'):
        with pytest.raises(ParameterError, match='start_gate must be a node name'):
            SimNode(context=ros.context, parameter_overrides=[Parameter('start_gate',
                                                                        value=bad)])
    sim = SimNode(context=ros.context, parameter_overrides=[
        Parameter('min_state_subscribers', value=1), Parameter('start_gate', value='gate')])
    commander = Node('uwr_controller_node', context=ros.context)  # the command source
    commander.create_publisher(JointState, contract.COMMAND.endpoint_name,
                               qos_profile(contract.COMMAND, 'publisher'))
    outsider = subscriber('uwr_test_outsider')
    nodes = [sim, commander, outsider]
    executor = SingleThreadedExecutor(context=ros.context)
    for node in nodes:
        executor.add_node(node)
    spinner = SpinningExecutor(executor)
    try:
        seen = lambda name: any(endpoint.node_name == name  # noqa: E731
                                for endpoint in sim.get_subscriptions_info_by_topic(
                                    sim.topics.state.topic_name))
        # the counts are met (the outsider is the state subscriber asked for) and the sim
        # sees who subscribes: still waiting, for its gate
        assert spinner.wait_for(lambda: sim.topics.state.get_subscription_count() >= 1
                                and sim.topics.command.get_publisher_count() >= 1
                                and seen('uwr_test_outsider'), 30)
        with sim.callback_lock:  # (its start timer runs in the spinner's thread)
            assert not sim.topics.participants_matched()
            assert sim.side.lockstep.awaiting_ns is None and sim.side.step == 0
        nodes.append(subscriber('gate'))
        executor.add_node(nodes[-1])
        assert spinner.wait_for(lambda: sim.side.lockstep.awaiting_ns == 0, 30)
    finally:
        spinner.stop()
        for node in nodes:
            node.destroy_node()
        ros.close()
