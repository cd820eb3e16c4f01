"""uwr_foxglove's pure side (uwr_bag.foxglove), its parameter conversion and the layout."""

import json
import os
import re

from conftest import REPO
import pytest

from uwr_bag.foxglove import (
    CONTROLLER_PARAMETERS,
    FoxgloveSettings,
    channel_specs,
    layout_in_namespace,
    node_parameter,
    panel_name,
)
from uwr_bag.msgdefs import message_definition, typestore
from uwr_control.controllers import ControllerSettings
from uwr_msgs_json import contract
from uwr_msgs_json.errors import ParameterError
from uwr_msgs_json.status import FIELDS


def test_the_defaults_serve_every_contract_topic_on_localhost_only():
    settings = FoxgloveSettings()
    assert (settings.address, settings.port) == ('127.0.0.1', 8765)
    assert set(settings.topics) == set(contract.ALL_TOPICS)
    assert settings.parameters == CONTROLLER_PARAMETERS == ControllerSettings.names()


@pytest.mark.parametrize('changes, reason', [
    ({'address': 'localhost'}, 'address must be an IP address'),
    ({'address': '127.0.0.1; rm -rf /'}, 'address must be an IP address'),
    ({'port': 65536}, 'port must be within'),
    ({'port': -1}, 'port must be within'),
    ({'topics': ('/uwr/state', '/tf')}, r"not contract topics: \['/tf'\]"),
    ({'controller_node': '/'}, 'controller_node must name a node'),
    ({'message_backlog': 0}, 'message_backlog must be within'),
])
def test_bad_settings_are_refused_with_the_reason(changes, reason):
    with pytest.raises(ParameterError, match=reason):
        FoxgloveSettings(**changes)


def test_every_channel_carries_the_schema_the_recorder_writes():
    specs = channel_specs(tuple(contract.ALL_TOPICS))
    assert [spec.topic for spec in specs] == list(contract.ALL_TOPICS)
    for spec in specs:
        assert (spec.schema_name, spec.schema) == message_definition(
            contract.ALL_TOPICS[spec.topic].type_name)
        flat = spec.schema_name in ('std_msgs/msg/String', 'std_msgs/msg/Bool')
        assert (b'MSG: ' in spec.schema) != flat  # every dependency's definition is in it


def test_panel_names_are_node_dot_parameter_and_only_the_nodes_own_are_taken():
    name = panel_name('uwr_controller_node', 's_lim')
    assert name == 'uwr_controller_node.s_lim'
    assert node_parameter(name, 'uwr_controller_node') == 's_lim'
    for other in ('s_lim', 'uwr_sim_node.s_lim', 'uwr_controller_node.', 'uwr_controller_nodes.h'):
        with pytest.raises(ParameterError, match='not a parameter of uwr_controller_node'):
            node_parameter(other, 'uwr_controller_node')


@pytest.mark.ros
def test_client_values_become_the_controllers_parameter_types():
    from rcl_interfaces.msg import ParameterType

    from uwr_bag.nodes.foxglove_node import to_parameter_value
    assert to_parameter_value(1, ParameterType.PARAMETER_DOUBLE).double_value == 1.0
    assert to_parameter_value(2.0, ParameterType.PARAMETER_INTEGER).integer_value == 2
    assert to_parameter_value('pi', ParameterType.PARAMETER_STRING).string_value == 'pi'
    assert list(to_parameter_value([1, 2.5], ParameterType.PARAMETER_DOUBLE_ARRAY)
                .double_array_value) == [1.0, 2.5]
    for value, like, reason in ((True, ParameterType.PARAMETER_DOUBLE, 'expected float'),
                                ('1', ParameterType.PARAMETER_DOUBLE, 'expected float'),
                                (2.5, ParameterType.PARAMETER_INTEGER, 'expected int'),
                                (1, ParameterType.PARAMETER_BOOL, 'expected bool'),
                                ({'a': 1}, ParameterType.PARAMETER_STRING, 'expected str'),
                                ([1, 'x'], ParameterType.PARAMETER_DOUBLE_ARRAY, 'list of float'),
                                ('x', ParameterType.PARAMETER_INTEGER_ARRAY, 'expected a list'),
                                (b'x', ParameterType.PARAMETER_BYTE_ARRAY, 'not settable')):
        with pytest.raises(ParameterError, match=reason):
            to_parameter_value(value, like)


LAYOUT = os.path.join(REPO, 'config', 'foxglove', 'uwr_loop.json')
SCRIPT_TOPIC = '/studio_script/uwr_status'


def _field_path_holds(type_name: str, path: str) -> bool:
    """Whether a Foxglove message path (a.b[0].c) names a field of type_name."""
    store = typestore()
    for part in path.split('.'):
        name, _, index = part.partition('[')
        fields = dict(store.fielddefs[type_name][1])
        if name not in fields:
            return False
        kind, detail = fields[name]
        if index:
            if kind.name not in ('ARRAY', 'SEQUENCE'):
                return False
            kind, detail = detail[0]
        type_name = detail if kind.name == 'NAME' else None
    return True


def test_the_foxglove_layout_plots_what_the_contract_and_the_status_carry():
    """Every plotted path is a field of its contract topic's type, or of the status the
    layout's own script makes from /uwr/controller/status, whose fields the status has."""
    layout = json.loads(open(LAYOUT).read())
    script = layout['userNodes']['uwr-status']['sourceCode']
    assert 'export const inputs = ["/uwr/controller/status"];' in script
    assert f'export const output = "{SCRIPT_TOPIC}";' in script
    made = set(re.findall(r'^\s+(\w+): status\.(\w+),$', script, re.MULTILINE))
    assert made and all(name == source and name in FIELDS for name, source in made)
    plotted = [path['value'] for config in layout['configById'].values()
               for path in config.get('paths', [])]
    assert len(plotted) == 7
    for value in plotted:
        topic, _, path = value.partition('.')
        if topic == SCRIPT_TOPIC:
            assert (path, path) in made, value
        else:
            assert _field_path_holds(contract.ALL_TOPICS[topic].type_name, path), value
    panels = {key.partition('!')[0] for key in layout['configById']}
    assert {'Plot', 'DiagnosticSummary', 'Parameters'} <= panels
    assert layout['configById']['DiagnosticSummary!nodes']['topicToRender'] == \
        contract.DIAGNOSTICS.name
    leaves = re.findall(r'"(\w+![\w]+)"', json.dumps(layout['layout']))
    assert sorted(leaves) == sorted(layout['configById'])
    # synced plots line up: every one on the header stamp (the state's, in the status too)
    assert {path['timestampMethod'] for config in layout['configById'].values()
            for path in config.get('paths', [])} == {'headerStamp'}
    assert 'header: { stamp: stampOf(status.stamp_ns), frame_id: "" },' in script
    assert 'header: { stamp: Time; frame_id: string };' in script


def test_the_layout_of_a_namespaced_loop_names_its_topics():
    """A loop in robot1 has /robot1/uwr/state, /robot1/diagnostics, ...: the layout written
    for it names those, in its plots, its panels and its script's inputs."""
    layout = json.loads(open(LAYOUT).read())
    assert layout_in_namespace(layout, '') == layout == layout_in_namespace(layout, '/')
    moved = layout_in_namespace(layout, 'robot1')
    plotted = [path['value'] for config in moved['configById'].values()
               for path in config.get('paths', [])]
    assert all(value.startswith(('/robot1/uwr/', SCRIPT_TOPIC)) for value in plotted), plotted
    assert moved['configById']['DiagnosticSummary!nodes']['topicToRender'] == \
        '/robot1/diagnostics'
    script = moved['userNodes']['uwr-status']['sourceCode']
    assert 'export const inputs = ["/robot1/uwr/controller/status"];' in script
    assert 'Input<"/robot1/uwr/controller/status">' in script
    assert f'export const output = "{SCRIPT_TOPIC}";' in script
    unchanged = json.dumps(layout).replace('/uwr/', '/robot1/uwr/').replace(
        '"/diagnostics"', '"/robot1/diagnostics"')
    assert json.dumps(moved) == unchanged  # nothing else moved
