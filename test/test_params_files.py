"""Parameters files read by rcl's rules (uwr_msgs_json.params_files), held against what
rclpy itself gives a node for the same files and overrides, and the refusals."""

import itertools

import pytest

from uwr_msgs_json.params_files import ParameterTable, ParamsError, node_matches

#: Files exercising every rule: wildcards, a key without slash, nested namespaces, parameter
#: namespaces, the same key in two files, a /** that first appears after a node key.
FILES = {
    'a.yaml': '/**/uwr_controller_node:\n  ros__parameters:\n    h: 0.5\n    lam: 0.1\n'
              '/**:\n  ros__parameters:\n    s_lim: 0.001\n',
    'b.yaml': '/**:\n  ros__parameters:\n    h: 2.0\n    gains:\n      kp: 3\n'
              'uwr_controller_node:\n  ros__parameters:\n    controller: smc\n',
    'c.yaml': 'robot1:\n  uwr_controller_node:\n    ros__parameters:\n      h: 0.25\n'
              '/*/uwr_controller_node:\n  ros__parameters:\n    lam: 0.2\n    flags: [1, 2]\n',
    'd.yaml': '/robot1/uwr_controller_node:\n  ros__parameters:\n    s_lim: 0.01\n'
              '/**/uwr_sim_node:\n  ros__parameters:\n    h: 9.0\n',
}
OVERRIDES = ('h:=0.75', 'uwr_controller_node:lam:=0.3', 'controller:=pi')


def _rclpy_parameters(ros, folder, files, overrides, namespace):
    """What rclpy gives uwr_controller_node in namespace for these arguments."""
    from rclpy.node import Node
    arguments = ['--ros-args']
    for name in files:
        arguments += ['--params-file', str(folder / name)]
    for rule in overrides:
        arguments += ['-p', rule]
    node = Node('uwr_controller_node', namespace=namespace, context=ros.context,
                cli_args=arguments, automatically_declare_parameters_from_overrides=True)
    try:
        return {name: parameter.value for name, parameter in node._parameters.items()
                if name not in ('use_sim_time', 'start_type_description_service')}
    finally:
        node.destroy_node()


@pytest.mark.ros
@pytest.mark.parametrize('namespace', ['/', '/robot1', '/fleet/robot2'])
def test_the_table_gives_a_node_what_rclpy_gives_it(ros, tmp_path, namespace):
    """Every order of two files of FILES, with and without the overrides, in three
    namespaces: the same parameters with the same values as rclpy's own node."""
    for name, text in FILES.items():
        (tmp_path / name).write_text(text)
    fqn = namespace.rstrip('/') + '/uwr_controller_node'
    cases = [(list(pair), overrides) for pair in itertools.permutations(FILES, 2)
             for overrides in ((), OVERRIDES)]
    for files, overrides in cases:
        table = ParameterTable.of([str(tmp_path / name) for name in files], overrides)
        expected = _rclpy_parameters(ros, tmp_path, files, overrides, namespace)
        got = {name: (list(value) if isinstance(value, list) else value)
               for name, value in table.for_node(fqn).items()}
        expected = {name: (list(value) if not isinstance(value, (str, bool, int, float))
                           else value) for name, value in expected.items()}
        assert got == expected, (files, overrides, namespace)


@pytest.mark.parametrize('key, fqn, applies', [
    ('/**', '/a/b/node', True), ('/**/node', '/node', True), ('/**/node', '/a/b/node', True),
    ('/**/node', '/a/other', False), ('node', '/node', True), ('node', '/a/node', False),
    ('/*/node', '/a/node', True), ('/*/node', '/node', False), ('/*/node', '/a/b/node', False),
    ('/a/node', '/a/node', True), ('a/node', '/a/node', True), ('/a/node', '/b/node', False),
])
def test_node_keys_match_as_rclpy_matches_them(key, fqn, applies):
    assert node_matches(key, fqn) is applies


SCHEMA = {'uwr_controller_node': ('controller', 'h', 's_lim'), 'uwr_sim_node': ('mode',)}


@pytest.mark.parametrize('text, message', [
    ('/**/uwr_controler_node:\n  ros__parameters:\n    h: 1.0\n',
     'names no node of the loop (did you mean /**/uwr_controller_node?)'),
    ('/**/uwr_controller_node:\n  ros__parameters:\n    s_limit: 0.1\n',
     "uwr_controller_node has no parameter 's_limit' (did you mean s_lim?)"),
    ('/**:\n  ros__parameters:\n    nothing_has_it: 1\n', "has no parameter 'nothing_has_it'"),
    ('- a\n- b\n', 'not a ROS parameters file'),
    ('/**:\n  ros__parameters: [1, 2]\n', 'ros__parameters must be a map'),
    ('a: &x\n  ros__parameters: {h: 1}\nb: *x\n', 'aliases are not read by ROS'),
    ('/**:\n  h: 1\n', 'a node key needs a map holding ros__parameters'),
    ('\xff\xfe', 'not YAML'),
])
def test_unknown_names_and_bad_files_are_refused_in_one_line(tmp_path, text, message):
    path = tmp_path / 'p.yaml'
    path.write_bytes(text.encode('latin-1'))
    with pytest.raises(ParamsError) as raised:
        ParameterTable.of([str(path)]).check(SCHEMA)
    assert message in str(raised.value) and '\n' not in str(raised.value)


def test_a_key_for_another_namespace_names_no_node_of_this_loop(tmp_path):
    path = tmp_path / 'p.yaml'
    path.write_text('/robot2/uwr_controller_node:\n  ros__parameters:\n    h: 1.0\n')
    ParameterTable.of([str(path)]).check(SCHEMA, namespace='robot2')
    with pytest.raises(ParamsError, match='names no node of the loop in namespace /robot1'):
        ParameterTable.of([str(path)]).check(SCHEMA, namespace='robot1')


@pytest.mark.parametrize('rule', ['h', 'h:=', ':=1', 'h:={a: 1}', 'a b:=1'])
def test_a_bad_override_is_refused(rule):
    if rule == 'h:=':  # rcl reads an empty value as the empty string
        assert ParameterTable.of((), [rule]).for_node('/n') == {'h': ''}
        return
    with pytest.raises(ParamsError):
        ParameterTable.of((), [rule])


def test_a_key_for_several_nodes_needs_one_that_declares_each_name(tmp_path):
    """`/**` gives every node its values: a name one of them declares passes; with a node
    whose parameters are not known (uwr_regress knows the controller's only) it is not
    judged; checking one node leaves the keys that do not apply to it alone."""
    path = tmp_path / 'p.yaml'
    path.write_text('/**:\n  ros__parameters:\n    mode: realtime\n    h: 0.5\n'
                    '/**/uwr_sim_node:\n  ros__parameters:\n    not_a_sim_parameter: 1\n')
    table = ParameterTable.of([str(path)])
    with pytest.raises(ParamsError, match="uwr_sim_node has no parameter 'not_a_sim_param"):
        table.check(SCHEMA)
    table.check(SCHEMA, nodes=['uwr_controller_node'])  # the sim's key is not checked
    table.check({**SCHEMA, 'uwr_sim_node': ()})  # its parameters not known: not judged
    (tmp_path / 'q.yaml').write_text('/**:\n  ros__parameters:\n    s_limit: 0.1\n')
    with pytest.raises(ParamsError, match='did you mean s_lim'):
        ParameterTable.of([str(tmp_path / 'q.yaml')]).check(SCHEMA)
