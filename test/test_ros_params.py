"""Parameters of the nodes: config/uwr.yaml mirrors the defaults; runtime changes validated."""

import math
import os
import subprocess

from conftest import REPO, console_script
import pytest
from rcl_interfaces.msg import Parameter as ParameterMessage
from rcl_interfaces.msg import ParameterType, ParameterValue
from rcl_interfaces.srv import SetParameters
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from ros_helpers import SpinningExecutor, next_domain_id
import yaml

from uwr_bag.recorder_node import RecorderNode
from uwr_control.controller_node import ControllerNode
from uwr_control.trajectory_node import TrajectoryNode
from uwr_sim.fault_relay_node import FaultRelay
from uwr_sim.sim_node import SimNode
from uwr_sim.station_bridge_node import StationBridge

pytestmark = pytest.mark.ros

CONFIG = os.path.join(REPO, 'config', 'uwr.yaml')
ROS_OWN = {'use_sim_time', 'start_type_description_service'}


@pytest.mark.parametrize('node_type', [SimNode, TrajectoryNode, ControllerNode, RecorderNode,
                                       StationBridge, FaultRelay])
def test_config_file_mirrors_every_declared_default(ros, node_type, tmp_path):
    # the recorder opens its bag at once, the bridge needs its key: give them theirs
    key = tmp_path / 'key'
    key.write_text('ab' * 32)
    key.chmod(0o600)
    required = {RecorderNode: ('output', str(tmp_path / 'bag'), ''),
                StationBridge: ('key_file', str(key), '')}.get(node_type)
    overrides = [Parameter(required[0], value=required[1])] if required else []
    node = node_type(context=ros.context, parameter_overrides=overrides)
    node_name = node.get_name()
    try:
        declared = {name: node.get_parameter(name).value
                    for name in node._parameters if name not in ROS_OWN}
        if required:
            declared[required[0]] = required[2]
        for name in declared:
            assert node.describe_parameter(name).description, name
    finally:
        node.destroy_node()
    with open(CONFIG) as stream:
        config = yaml.safe_load(stream)[node_name]['ros__parameters']
    assert config == declared


def test_params_file_is_loaded(ros, tmp_path):
    params = tmp_path / 'params.yaml'
    params.write_text('uwr_controller_node:\n  ros__parameters:\n    h: 0.5\n'
                      '    controller: smc\n')
    node = ControllerNode(context=ros.context,
                          cli_args=['--ros-args', '--params-file', str(params)])
    try:
        assert node.get_parameter('h').value == 0.5
        assert node.loop.controller.name == 'smc'
    finally:
        node.destroy_node()


def _set(client, executor, name, value):
    kinds = {float: ParameterType.PARAMETER_DOUBLE, str: ParameterType.PARAMETER_STRING}
    message = ParameterMessage(name=name, value=ParameterValue(type=kinds[type(value)]))
    if isinstance(value, float):
        message.value.double_value = value
    else:
        message.value.string_value = value
    future = client.call_async(SetParameters.Request(parameters=[message]))
    assert executor.wait_for(future.done, 10.0)
    return future.result().results[0]


def test_runtime_changes_are_validated_over_the_parameter_service(ros):
    node = ControllerNode(context=ros.context)
    client_node = Node('uwr_test_param_client', context=ros.context)
    client = client_node.create_client(SetParameters, '/uwr_controller_node/set_parameters')
    executor = SingleThreadedExecutor(context=ros.context)
    executor.add_node(node)
    executor.add_node(client_node)
    spinner = SpinningExecutor(executor)
    try:
        assert client.wait_for_service(timeout_sec=10.0)
        refused = _set(client, spinner, 'h', -1.0)  # outside the declared range
        assert not refused.successful and refused.reason
        refused = _set(client, spinner, 'mass_min', 500.0)  # in range, but >= mass_max
        assert not refused.successful
        assert 'mass_min must be < mass_max' in refused.reason
        refused = _set(client, spinner, 'controller', 'lqr')
        assert not refused.successful and 'controller must be one of' in refused.reason
        refused = _set(client, spinner, 'h', math.nan)
        assert not refused.successful
        assert node.get_parameter('h').value == 1.0
        accepted = _set(client, spinner, 'h', 0.5)
        assert accepted.successful
        assert node.get_parameter('h').value == 0.5
        assert node.loop.controller.config.npc.h == 1.0  # takes effect on the next step
        assert node.loop._next_controller.config.npc.h == 0.5
    finally:
        spinner.stop()
        client_node.destroy_node()
        node.destroy_node()


def test_invalid_params_file_stops_the_node_with_one_line(tmp_path):
    params = tmp_path / 'bad.yaml'
    params.write_text('uwr_controller_node:\n  ros__parameters:\n    mass_min: 500.0\n')
    done = subprocess.run([console_script('uwr_controller_node'), '--ros-args',
                           '--params-file', str(params)], capture_output=True, text=True,
                          timeout=60, env={**os.environ, 'ROS_DOMAIN_ID': str(next_domain_id()),
                                           'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST'})
    assert done.returncode == 2
    assert 'Traceback' not in done.stderr
    assert 'mass_min must be < mass_max' in done.stderr
