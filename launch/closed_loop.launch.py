"""ros2 launch uwr closed_loop.launch.py: the closed loop of uwr_closed_loop, as launch actions.

The node set and what each node gets over the params file come from uwr_sim.node_set, the
launcher's own source, so the two cannot drift. Arguments (`k:=v`): controller, mode, plant,
params_file, extra_params_file, path, record, bag, duration, namespace, key_file, foxglove_port,
arm (see LAUNCH_ARGUMENTS). With
plant:=bridge the station is the real one (station_host and station_port of the params
file); uwr_station_emulator stands in for it only in uwr_closed_loop --plant bridge.

The managed nodes (controller, bridge) are LifecycleNode actions taken through
uwr_sim.node_set.lifecycle_plan by ChangeState events, as uwr_closed_loop does over their
services: configured, and activated once configured (plant:=sim, or plant:=bridge arm:=true).
Only the configure transition (configuring -> inactive) triggers the activation, so a node
deactivated later (an e-stop) stays inactive.

A bounded run (lockstep with a duration) ends by itself: the plant exits 0 once done
(exit_when_done) and an OnProcessExit handler shuts the launch down, which stops every other
node with SIGINT (the recorder closes the bag whole).
"""

import time

from launch import LaunchDescription
from launch.actions import (
    DeclareLaunchArgument,
    EmitEvent,
    OpaqueFunction,
    RegisterEventHandler,
    Shutdown,
)
from launch.event_handlers import OnProcessExit
from launch.events import matches_action
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import LifecycleNode, Node
from launch_ros.event_handlers import OnStateTransition
from launch_ros.events.lifecycle import ChangeState
from lifecycle_msgs.msg import Transition

from uwr_msgs_json.ros.environment import config_file
from uwr_sim.node_set import (
    BRIDGE,
    LAUNCH_ARGUMENTS,
    MANAGED,
    REALTIME_STARTUP_S,
    SIM,
    check_namespace,
    lifecycle_plan,
    loop_nodes,
    loop_parameters,
    namespace_remaps,
    node_fqn,
)


def _nodes(context):
    """The loop's Node actions for the launch arguments in context."""
    def value(name: str) -> str:
        return LaunchConfiguration(name).perform(context)
    default_file = config_file('uwr.yaml')  # the package share's on an install
    files = [value('params_file') or default_file,
             *([value('extra_params_file')] if value('extra_params_file') else [])]
    namespace = check_namespace(value('namespace'))
    # refused in one line before any node starts: a key or name no node of the loop has
    parameters = loop_parameters(files, namespace, default_file)
    control_period = float(parameters.for_node(node_fqn(namespace, SIM)).get(
        'control_period', 0.01))
    realtime = value('mode') == 'realtime'
    plan = loop_nodes(controller=value('controller') or None, mode=value('mode'),
                      plant=value('plant'),
                      record=value('record').lower() == 'true',
                      duration=float(value('duration')), control_period=control_period,
                      origin_s=time.time() + REALTIME_STARTUP_S if realtime else None,
                      bag=value('bag'), key_file=value('key_file'),
                      path=value('path') or None,
                      foxglove_port=int(value('foxglove_port')) if value('foxglove_port')
                      else None,
                      foxglove_tuning=value('foxglove_tuning').lower() == 'true')
    transitions = dict(lifecycle_plan(value('plant'), value('arm').lower() == 'true'))
    entities = []
    for node in plan:
        common = dict(package='uwr', executable=node.executable, namespace=namespace,
                      parameters=[*files, dict(node.parameters)],
                      remappings=list(namespace_remaps(namespace)),
                      ros_arguments=['--enclave', node.enclave], output='screen')
        action = (LifecycleNode(name=node.executable, **common) if node.executable in MANAGED
                  else Node(**common))
        entities.append(action)
        if node.executable in (SIM, BRIDGE):
            entities.append(_end_with(action))
        if node.executable not in MANAGED:
            continue
        if 'activate' in transitions[node.executable]:
            entities.append(RegisterEventHandler(OnStateTransition(
                target_lifecycle_node=action, start_state='configuring', goal_state='inactive',
                entities=[_change_state(action, Transition.TRANSITION_ACTIVATE)])))
        entities.append(_change_state(action, Transition.TRANSITION_CONFIGURE))
    return entities


def _end_with(plant) -> RegisterEventHandler:
    """The run ends when its plant does: a bounded run's plant exits 0 once done (and one
    that fails ends the run too); Shutdown stops every other node with SIGINT."""
    return RegisterEventHandler(OnProcessExit(target_action=plant, on_exit=[
        Shutdown(reason='the plant ended (a bounded run is done)')]))


def _change_state(action, transition_id: int) -> EmitEvent:
    """An action asking the LifecycleNode action's node to take a transition."""
    return EmitEvent(event=ChangeState(lifecycle_node_matcher=matches_action(action),
                                       transition_id=transition_id))


def generate_launch_description() -> LaunchDescription:
    """Declare the arguments; the nodes are made once they are known."""
    arguments = [DeclareLaunchArgument(argument.name, default_value=argument.default,
                                       description=argument.description,
                                       **({'choices': list(argument.choices)}
                                          if argument.choices else {}))
                 for argument in LAUNCH_ARGUMENTS]
    return LaunchDescription([*arguments, OpaqueFunction(function=_nodes)])
