"""Parameters of the nodes: config/uwr.yaml mirrors the defaults; runtime changes validated."""

import math
import os
import subprocess
import time

from conftest import REPO, console_script
import pytest
from rcl_interfaces.msg import Parameter as ParameterMessage
from rcl_interfaces.msg import ParameterType, ParameterValue
from rcl_interfaces.srv import SetParameters
from rclpy.exceptions import ParameterException
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from ros_helpers import SpinningExecutor, next_domain_id
import yaml

from uwr_bag.nodes.foxglove_node import FoxgloveNode
from uwr_bag.nodes.recorder_node import RecorderNode
from uwr_control.control_loop import CONTROLLER_NODE_PARAMETERS
from uwr_control.nodes.controller_node import ControllerNode
from uwr_control.nodes.trajectory_node import TrajectoryNode
from uwr_msgs_json import contract
from uwr_msgs_json.station import create_key_file
from uwr_sim.nodes.fault_relay_node import FaultRelay
from uwr_sim.nodes.sim_node import SimNode
from uwr_sim.nodes.station_bridge_node import StationBridge

pytestmark = pytest.mark.ros

CONFIG = os.path.join(REPO, 'config', 'uwr.yaml')
ROS_OWN = {'use_sim_time', 'start_type_description_service'}


@pytest.mark.parametrize('node_type', [SimNode, TrajectoryNode, ControllerNode, RecorderNode,
                                       StationBridge, FaultRelay, FoxgloveNode])
def test_config_file_mirrors_every_declared_default(ros, node_type, tmp_path):
    # the recorder opens its bag at once, the bridge needs its key, the Foxglove server
    # listens at once: give them theirs
    key = tmp_path / 'key'
    create_key_file(str(key))
    required = {RecorderNode: ('output', str(tmp_path / 'bag'), ''),
                StationBridge: ('key_file', str(key), ''),
                FoxgloveNode: ('port', 0, 8765)}.get(node_type)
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
        document = yaml.safe_load(stream)
    assert node_name not in document  # keyed /**/<node>: it applies in any namespace
    config = document[f'/**/{node_name}']['ros__parameters']
    assert config == declared
    # what the params-file checks know without rclpy (uwr_regress: the controller's)
    assert {key.rsplit('/', 1)[-1] for key in document} == set(contract.NODE_NAMES)
    if node_type is ControllerNode:
        assert set(CONTROLLER_NODE_PARAMETERS) == set(declared)


def test_params_file_is_loaded(ros, tmp_path):
    params = tmp_path / 'params.yaml'
    params.write_text('uwr_controller_node:\n  ros__parameters:\n    h: 0.5\n'
                      '    controller: smc\n')
    node = ControllerNode(context=ros.context,
                          cli_args=['--ros-args', '--params-file', str(params)])
    try:
        node.trigger_configure()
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
    node.trigger_configure()  # configured: each change is checked against the others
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


def test_the_path_origin_moves_at_runtime_only_while_it_is_to_come(ros):
    """What uwr_closed_loop does once the loop is closed, over the real parameter services:
    plant and trajectory wait at the path's start under a provisional origin, take the real
    one while it is to come, and refuse to move it once it came or to a time passed."""
    from uwr_msgs_json.ros.lifecycle import LifecycleClient, LifecycleError
    provisional = time.time() + 3600.0
    sim = SimNode(context=ros.context, parameter_overrides=[
        Parameter('mode', value='realtime'), Parameter('time_origin', value=provisional)])
    trajectory = TrajectoryNode(context=ros.context, parameter_overrides=[
        Parameter('time_origin', value=provisional)])
    client_node = Node('uwr_test_origin_client', context=ros.context)
    client = LifecycleClient(client_node, ())
    executor = SingleThreadedExecutor(context=ros.context)
    for node in (sim, trajectory, client_node):
        executor.add_node(node)
    spinner = SpinningExecutor(executor)
    try:
        assert spinner.wait_for(lambda: sim.side.clock.last_ns is not None, 10.0)
        origin_s = time.time() + 2.0
        for name in ('/uwr_sim_node', '/uwr_trajectory_node'):
            client.set_parameters(name, {'time_origin': origin_s})
        assert sim.side.clock.origin_ns == trajectory.origin_ns == round(origin_s * 1e9)
        assert sim.get_parameter('time_origin').value == origin_s
        # the plant's eq. (29) time was put under the new origin
        with sim.callback_lock:
            assert sim.plant.time == pytest.approx(
                (sim.side.clock.last_ns - round(origin_s * 1e9)) * 1e-9, abs=1e-6)
        for name in ('/uwr_sim_node', '/uwr_trajectory_node'):
            with pytest.raises(LifecycleError, match='has passed already'):
                client.set_parameters(name, {'time_origin': time.time() - 1.0})
        while time.time() <= origin_s + 0.01:  # the path starts
            time.sleep(0.01)
        for name in ('/uwr_sim_node', '/uwr_trajectory_node'):
            client.set_parameters(name, {'time_origin': origin_s})  # asked again: no move
            with pytest.raises(LifecycleError, match='has started already'):
                client.set_parameters(name, {'time_origin': time.time() + 10.0})
        assert sim.side.clock.origin_ns == trajectory.origin_ns == round(origin_s * 1e9)
    finally:
        spinner.stop()
        for node in (client_node, trajectory, sim):
            node.destroy_node()


@pytest.mark.parametrize('line, reason', [  # (inconsistent values: configure refuses them)
    ('h: .nan', 'out of range'),
    ('h: -.inf', 'out of range'),
    ('h: fast', "expecting type 'DOUBLE'"),
])
def test_invalid_params_file_stops_the_node_with_one_line(tmp_path, line, reason):
    params = tmp_path / 'bad.yaml'
    params.write_text(f'uwr_controller_node:\n  ros__parameters:\n    {line}\n')
    done = subprocess.run([console_script('uwr_controller_node'), '--ros-args',
                           '--params-file', str(params)], capture_output=True, text=True,
                          timeout=60, env={**os.environ, 'ROS_DOMAIN_ID': str(next_domain_id()),
                                           'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST'})
    assert done.returncode == 2
    assert 'Traceback' not in done.stderr
    assert reason in done.stderr and len(done.stderr.strip().splitlines()) == 1


@pytest.mark.parametrize('content', [
    b'a: &x\n  ros__parameters: {h: 1.0}\nuwr_controller_node: *x\n',  # an alias
    b'uwr_controller_node:\n  ros__parameters: [1, 2]\n',  # a list as ros__parameters
    b'- uwr_controller_node\n- h\n',  # a top-level list
    bytes(range(256)) * 4,  # binary
], ids=['alias', 'list-parameters', 'top-level-list', 'binary'])
@pytest.mark.parametrize('executable', ['uwr_controller_node', 'uwr_sim_node'])
def test_a_params_file_rcl_cannot_read_stops_the_node_with_one_line(tmp_path, content,
                                                                     executable):
    """rcl refuses these files when rclpy.init parses the command line: one line, exit 2."""
    params = tmp_path / 'bad.yaml'
    params.write_bytes(content)
    done = subprocess.run([console_script(executable), '--ros-args', '--params-file',
                           str(params)], capture_output=True, text=True, timeout=60,
                          env={**os.environ, 'ROS_DOMAIN_ID': str(next_domain_id()),
                               'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST'})
    assert done.returncode == 2, done.stderr
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith('error: ') and str(params) in lines[0], lines
    assert '.c:' not in lines[0]


def _required(node_type, tmp_path):
    """What a node needs to be built at all (the recorder's bag, the bridge's key; the
    Foxglove server any free port)."""
    key = tmp_path / 'key'
    create_key_file(str(key))
    return {RecorderNode: [Parameter('output', value=str(tmp_path / 'bag'))],
            StationBridge: [Parameter('key_file', value=str(key))],
            FoxgloveNode: [Parameter('port', value=0)]}.get(node_type, [])


def _bad_values(descriptor, value):
    """Values a parameter must refuse: non-finite, beyond its range, of the wrong type."""
    if isinstance(value, (list, tuple)):
        return [1.5, 'one']
    if isinstance(value, bool) or isinstance(value, str):
        return [1.5, 7] if isinstance(value, str) else [1.5, 'yes']
    if isinstance(value, int):
        low, high = descriptor.integer_range[0].from_value, descriptor.integer_range[0].to_value
        return [low - 1, high + 1, 0.5, 'many']
    low = descriptor.floating_point_range[0].from_value
    high = descriptor.floating_point_range[0].to_value
    return [math.nan, math.inf, -math.inf, low - abs(low) - 1.0, high + abs(high) + 1.0, 'x']


NODE_TYPES = [SimNode, TrajectoryNode, ControllerNode, RecorderNode, StationBridge, FaultRelay]


@pytest.mark.parametrize('node_type', NODE_TYPES)
def test_every_parameter_refuses_every_bad_value_at_runtime(ros, node_type, tmp_path):
    node = node_type(context=ros.context, parameter_overrides=_required(node_type, tmp_path))
    tried = 0
    try:
        for name in sorted(set(node._parameters) - ROS_OWN):
            descriptor = node.describe_parameter(name)
            before = node.get_parameter(name).value
            for bad in _bad_values(descriptor, before):
                result = node.set_parameters([Parameter(name, value=bad)])[0]
                assert not result.successful and result.reason, (name, bad)
                assert node.get_parameter(name).value == before or (
                    isinstance(before, float) and math.isnan(before))
                tried += 1
    finally:
        node.destroy_node()
    assert tried > 10


@pytest.mark.parametrize('node_type', NODE_TYPES)
def test_every_parameter_refuses_a_bad_value_from_a_params_file(ros, node_type, tmp_path):
    probe = node_type(context=ros.context, parameter_overrides=_required(node_type, tmp_path))
    try:
        declared = {name: (probe.describe_parameter(name), probe.get_parameter(name).value)
                    for name in set(probe._parameters) - ROS_OWN}
    finally:
        probe.destroy_node()
    for name, (descriptor, value) in sorted(declared.items()):
        if name in {item.name for item in _required(node_type, tmp_path)}:
            continue
        bad = _bad_values(descriptor, value)[0]
        overrides = [*_required(node_type, tmp_path), Parameter(name, value=bad)]
        with pytest.raises((ValueError, ParameterException)) as refused:
            node_type(context=ros.context, parameter_overrides=overrides).destroy_node()
        assert name in str(refused.value), (name, bad, str(refused.value))
