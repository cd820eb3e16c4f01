"""launch/closed_loop.launch.py without launch installed: it is executed against a stand-in
for the part of the launch API it uses (the signatures of launch and launch_ros on Jazzy),
and what it would start is held against what the nodes declare and what uwr_closed_loop
starts for the same arguments."""

import importlib.util
import inspect
import json
import os
import signal
import subprocess
import sys
import time
import types

from conftest import REPO, console_script, wait_for
import pytest
from ros_helpers import next_domain_id, run_closed_loop, stop_processes
from test_package import declared_console_scripts
from test_ros_params import _required
import yaml

from uwr_bag.nodes.foxglove_node import FoxgloveNode
from uwr_bag.nodes.recorder_node import RecorderNode
from uwr_control.nodes.controller_node import ControllerNode
from uwr_control.nodes.trajectory_node import TrajectoryNode
from uwr_msgs_json.contract import ENCLAVES
from uwr_msgs_json.security import GRANTS
from uwr_sim.closed_loop import ExperimentConfig, run_experiment
from uwr_sim.launch.plan import MONITOR
from uwr_sim.node_set import LAUNCH_ARGUMENTS
from uwr_sim.nodes.sim_node import SimNode
from uwr_sim.nodes.station_bridge_node import StationBridge

pytestmark = pytest.mark.ros
LAUNCH_FILE = os.path.join(REPO, 'launch', 'closed_loop.launch.py')
NODE_TYPES = {'uwr_sim_node': SimNode, 'uwr_station_bridge': StationBridge,
              'uwr_trajectory_node': TrajectoryNode, 'uwr_controller_node': ControllerNode,
              'uwr_recorder': RecorderNode, 'uwr_foxglove': FoxgloveNode}


class _Action:
    """An action as constructed: keyword arguments checked against the real signature."""

    SIGNATURE = inspect.Signature()

    def __init__(self, *args, **kwargs) -> None:
        """Bind as the real constructor would (a wrong keyword is a TypeError there too)."""
        self.arguments = self.SIGNATURE.bind(*args, **kwargs).arguments


def _signature(text: str) -> inspect.Signature:
    namespace: dict = {}
    exec(f'def f{text}: pass', namespace)  # noqa: S102 - a signature, written out below
    return inspect.signature(namespace['f'])


class DeclareLaunchArgument(_Action):
    """launch.actions.DeclareLaunchArgument (Jazzy)."""

    SIGNATURE = _signature('(name, *, default_value=None, description=None, choices=None, '
                           '**kwargs)')


class OpaqueFunction(_Action):
    """launch.actions.OpaqueFunction (Jazzy)."""

    SIGNATURE = _signature('(*, function, args=None, kwargs=None, **left_over_kwargs)')


class LaunchConfiguration(_Action):
    """launch.substitutions.LaunchConfiguration (Jazzy): perform() reads the context."""

    SIGNATURE = _signature('(variable_name, *, default=None)')

    def perform(self, context) -> str:
        """The configuration's value in context."""
        return context.launch_configurations[self.arguments['variable_name']]


class Node(_Action):
    """launch_ros.actions.Node (Jazzy)."""

    SIGNATURE = _signature('(*, executable, package=None, name=None, namespace=None, '
                           'exec_name=None, parameters=None, remappings=None, '
                           'ros_arguments=None, arguments=None, **kwargs)')


class LifecycleNode(Node):
    """launch_ros.actions.LifecycleNode (Jazzy): a Node with a required namespace."""

    SIGNATURE = _signature('(*, executable, name=None, namespace, node_name=None, '
                           'package=None, exec_name=None, parameters=None, remappings=None, '
                           'ros_arguments=None, arguments=None, **kwargs)')


class EmitEvent(_Action):
    """launch.actions.EmitEvent (Jazzy)."""

    SIGNATURE = _signature('(*, event, **kwargs)')


class RegisterEventHandler(_Action):
    """launch.actions.RegisterEventHandler (Jazzy)."""

    SIGNATURE = _signature('(event_handler)')


class OnProcessExit(_Action):
    """launch.event_handlers.OnProcessExit (Jazzy)."""

    SIGNATURE = _signature('(*, target_action=None, on_exit, **kwargs)')


class Shutdown(_Action):
    """launch.actions.Shutdown (Jazzy): every process left is sent SIGINT, SIGTERM after
    sigterm_timeout (5 s), SIGKILL after sigkill_timeout more (ExecuteLocal.__on_shutdown)."""

    SIGNATURE = _signature("(*, reason='reason not given', **kwargs)")


class OnStateTransition(_Action):
    """launch_ros.event_handlers.OnStateTransition (Jazzy): matches a StateTransition event,
    whose start_state and goal_state are the TransitionEvent's state labels."""

    SIGNATURE = _signature('(*, entities, target_lifecycle_node=None, transition=None, '
                           'start_state=None, goal_state=None, matcher=None, **kwargs)')

    def matches(self, action, event) -> bool:
        """Whether the handler fires for event, a lifecycle_msgs TransitionEvent of action."""
        wanted = self.arguments
        return (wanted.get('target_lifecycle_node') in (None, action)
                and wanted.get('transition') in (None, event.transition.label)
                and wanted.get('start_state') in (None, event.start_state.label)
                and wanted.get('goal_state') in (None, event.goal_state.label))


class ChangeState(_Action):
    """launch_ros.events.lifecycle.ChangeState (Jazzy)."""

    SIGNATURE = _signature('(*, lifecycle_node_matcher, transition_id)')


def matches_action(target_action):
    """launch.events.matches_action (Jazzy)."""
    return lambda action: action == target_action


class LaunchDescription(_Action):
    """launch.LaunchDescription (Jazzy)."""

    SIGNATURE = _signature('(initial_entities=None, *, deprecated_reason=None)')


@pytest.fixture
def launch_file(monkeypatch):
    """The launch file's module, loaded with the stand-in launch API."""
    modules = {'launch': {'LaunchDescription': LaunchDescription},
               'launch.actions': {'DeclareLaunchArgument': DeclareLaunchArgument,
                                  'OpaqueFunction': OpaqueFunction, 'EmitEvent': EmitEvent,
                                  'RegisterEventHandler': RegisterEventHandler,
                                  'Shutdown': Shutdown},
               'launch.event_handlers': {'OnProcessExit': OnProcessExit},
               'launch.events': {'matches_action': matches_action},
               'launch.substitutions': {'LaunchConfiguration': LaunchConfiguration},
               'launch_ros': {}, 'launch_ros.actions': {'Node': Node,
                                                        'LifecycleNode': LifecycleNode},
               'launch_ros.event_handlers': {'OnStateTransition': OnStateTransition},
               'launch_ros.events': {},
               'launch_ros.events.lifecycle': {'ChangeState': ChangeState}}
    for name, members in modules.items():
        module = types.ModuleType(name)
        module.__dict__.update(members)
        monkeypatch.setitem(sys.modules, name, module)
    spec = importlib.util.spec_from_file_location('closed_loop_launch', LAUNCH_FILE)
    loaded = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(loaded)
    return loaded


def _launch(launch_file, **given) -> list:
    """The Node actions the launch file makes for the given arguments (others: defaults)."""
    return [entity for entity in _entities(launch_file, **given) if isinstance(entity, Node)]


def _entities(launch_file, **given) -> list:
    """Every action the launch file makes for the given arguments, in order."""
    description = launch_file.generate_launch_description()
    entities = description.arguments['initial_entities']
    declared = [e for e in entities if isinstance(e, DeclareLaunchArgument)]
    values = {e.arguments['name']: e.arguments['default_value'] for e in declared}
    values.update(params_file=os.path.join(REPO, 'config', 'uwr.yaml'), **given)
    [opaque] = [e for e in entities if isinstance(e, OpaqueFunction)]
    context = types.SimpleNamespace(launch_configurations=values)
    return opaque.arguments['function'](context)


def test_the_arguments_are_the_ones_documented(launch_file):
    description = launch_file.generate_launch_description()
    declared = {e.arguments['name']: e.arguments for e in description.arguments[
        'initial_entities'] if isinstance(e, DeclareLaunchArgument)}
    assert list(declared) == [argument.name for argument in LAUNCH_ARGUMENTS]
    for argument in LAUNCH_ARGUMENTS:
        assert declared[argument.name]['default_value'] == argument.default
        assert declared[argument.name].get('choices', []) == list(argument.choices)
    reference = open(os.path.join(REPO, 'docs', 'ros.md')).read()
    assert all(f'`{argument.name}`' in reference for argument in LAUNCH_ARGUMENTS)


@pytest.mark.parametrize('given', [
    {}, {'mode': 'realtime'}, {'plant': 'bridge', 'key_file': '/etc/uwr/station.key'},
    {'mode': 'realtime', 'plant': 'bridge', 'record': 'false', 'controller': 'smc'},
    {'namespace': 'robot1', 'duration': '20.0', 'bag': '/tmp/bag'},
    {'path': 'excitation', 'extra_params_file': 'identified.yaml'},
    {'foxglove_port': '8765', 'record': 'false'}, {'foxglove_port': '0'}])
def test_every_node_is_an_installed_executable_with_parameters_it_declares(
        launch_file, ros, tmp_path, given):
    installed = {line.split('=')[0].strip() for line in declared_console_scripts()}
    if 'extra_params_file' in given:  # what uwr_identify writes
        extra = tmp_path / given['extra_params_file']
        extra.write_text('/**/uwr_controller_node:\n  ros__parameters:\n    beta: 2.0\n')
        given = {**given, 'extra_params_file': str(extra)}
    nodes = _launch(launch_file, **given)
    expected = ['uwr_station_bridge' if given.get('plant') == 'bridge' else 'uwr_sim_node',
                'uwr_trajectory_node', 'uwr_controller_node']
    if 'foxglove_port' in given:
        expected.insert(0, 'uwr_foxglove')
    if given.get('record', 'true') == 'true':
        expected.insert(0, 'uwr_recorder')
    assert [node.arguments['executable'] for node in nodes] == expected
    for node in nodes:
        executable = node.arguments['executable']
        assert node.arguments['package'] == 'uwr' and executable in installed
        assert node.arguments['namespace'] == given.get('namespace', '')
        *files, overrides = node.arguments['parameters']
        assert files == [os.path.join(REPO, 'config', 'uwr.yaml'),
                         *([given['extra_params_file']] if 'extra_params_file' in given
                           else [])]
        if executable == 'uwr_trajectory_node' and 'path' in given:
            assert overrides['path'] == given['path']
        if executable == 'uwr_foxglove':
            assert overrides == {'port': int(given['foxglove_port'])}  # tuning off
        if executable == 'uwr_controller_node':  # else the params files' controller
            assert overrides.get('controller') == given.get('controller')
        # its SROS2 enclave, one the policy grants (test_security holds what each may do)
        assert node.arguments['ros_arguments'] == ['--enclave', ENCLAVES[executable]]
        assert ENCLAVES[executable] in GRANTS
        if executable == 'uwr_sim_node' and given.get('mode', 'lockstep') == 'lockstep':
            watchers = (given.get('record', 'true') == 'true') + ('foxglove_port' in given)
            assert (overrides['min_state_subscribers'],
                    overrides['min_clock_subscribers']) == (1 + watchers, 3 + watchers)
            assert 'start_gate' not in overrides  # no monitor under ros2 launch
        built = NODE_TYPES[executable](context=ros.context,
                                       parameter_overrides=_required(NODE_TYPES[executable],
                                                                     tmp_path))
        try:
            declared = set(built.list_parameters([], 0).names)  # depth 0: all
        finally:
            built.destroy_node()
        assert set(overrides) <= declared, (executable, set(overrides) - declared)
        assert all(isinstance(v, (bool, int, float, str)) for v in overrides.values())


def test_a_params_file_naming_what_no_node_has_stops_the_launch(launch_file, tmp_path):
    """The launch file reads its params files as rcl does before it makes a node: a
    misspelled parameter is refused, naming the nearest (ros2 launch prints the error)."""
    from uwr_msgs_json.params_files import ParamsError
    extra = tmp_path / 'typo.yaml'
    extra.write_text('/**/uwr_controller_node:\n  ros__parameters:\n    s_limit: 0.1\n')
    with pytest.raises(ParamsError, match='did you mean s_lim'):
        _launch(launch_file, extra_params_file=str(extra))


def test_the_launch_file_starts_what_uwr_closed_loop_starts(launch_file, tmp_path):
    done, _, out = run_closed_loop(tmp_path, '--duration', '0.3', '--no-record')
    assert done.returncode == 0, done.stderr
    started = json.loads((out / 'run.json').read_text())['parameters']
    # two differences: uwr_closed_loop's sim also waits for its monitor (ros2 launch has
    # none), and it stays when done (uwr_closed_loop stops the nodes, the recorder last)
    assert started['uwr_sim_node'].pop('start_gate') == MONITOR
    assert started['uwr_sim_node'].pop('exit_when_done') is False
    nodes = _launch(launch_file, duration='0.3', record='false')
    launched = {node.arguments['executable']: dict(node.arguments['parameters'][-1])
                for node in nodes}
    assert launched['uwr_sim_node'].pop('exit_when_done') is True
    assert launched == started


def _transition_events(node) -> list:
    """The TransitionEvents a managed node publishes for configure, activate, deactivate."""
    from lifecycle_msgs.msg import TransitionEvent
    from rclpy.node import Node as RclpyNode
    events = []
    listener = RclpyNode('uwr_test_transition_listener', context=node.context)
    listener.create_subscription(TransitionEvent, f'/{node.get_name()}/transition_event',
                                 events.append, 10)
    from rclpy.executors import SingleThreadedExecutor
    executor = SingleThreadedExecutor(context=node.context)
    executor.add_node(listener)
    try:
        deadline = time.monotonic() + 10
        while listener.count_publishers(f'/{node.get_name()}/transition_event') < 1:
            assert time.monotonic() < deadline
            executor.spin_once(timeout_sec=0.05)
        for trigger in (node.trigger_configure, node.trigger_activate, node.trigger_deactivate):
            trigger()
        while len(events) < 6 and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
    finally:
        executor.shutdown()
        listener.destroy_node()
    return events


@pytest.mark.parametrize('given, activated', [
    ({}, ['uwr_controller_node']),
    ({'plant': 'bridge', 'key_file': '/etc/uwr/station.key'}, []),
    ({'plant': 'bridge', 'key_file': '/etc/uwr/station.key', 'arm': 'true'},
     ['uwr_station_bridge', 'uwr_controller_node'])])
def test_managed_nodes_are_configured_and_activated_only_after_configure(
        launch_file, ros, given, activated):
    """Each managed node is a LifecycleNode sent configure; activate follows configuring ->
    inactive only (what launch_ros's handler matches in the events our node really
    publishes), so a deactivation (the e-stop) never re-arms it."""
    from lifecycle_msgs.msg import Transition
    entities = _entities(launch_file, **given)
    managed = {e.arguments['executable']: e for e in entities if isinstance(e, LifecycleNode)}
    assert sorted(managed) == sorted(
        ['uwr_controller_node'] + (['uwr_station_bridge'] if given.get('plant') else []))
    for executable, action in managed.items():
        assert action.arguments['name'] == executable
    emitted = [(e.arguments['event'].arguments['lifecycle_node_matcher'],
                e.arguments['event'].arguments['transition_id'])
               for e in entities if isinstance(e, EmitEvent)]
    for action in managed.values():
        assert [t for matcher, t in emitted if matcher(action)] == [
            Transition.TRANSITION_CONFIGURE]
    handlers = [e.arguments['event_handler'] for e in entities
                if isinstance(e, RegisterEventHandler)
                and isinstance(e.arguments['event_handler'], OnStateTransition)]
    assert sorted(h.arguments['target_lifecycle_node'].arguments['executable']
                  for h in handlers) == sorted(activated)
    node = ControllerNode(context=ros.context)
    try:
        events = _transition_events(node)
    finally:
        node.destroy_node()
    assert [(e.start_state.label, e.goal_state.label) for e in events] == [
        ('unconfigured', 'configuring'), ('configuring', 'inactive'),
        ('inactive', 'activating'), ('activating', 'active'),
        ('active', 'deactivating'), ('deactivating', 'inactive')]
    for handler in handlers:
        action = handler.arguments['target_lifecycle_node']
        fired = [e for e in events if handler.matches(action, e)]
        assert [(e.start_state.label, e.goal_state.label) for e in fired] == [
            ('configuring', 'inactive')]
        [activate] = handler.arguments['entities']
        event = activate.arguments['event'].arguments
        assert event['lifecycle_node_matcher'](action)
        assert event['transition_id'] == Transition.TRANSITION_ACTIVATE


def _ends_the_run(entities, plant) -> bool:
    """Whether an OnProcessExit handler on plant's process shuts the launch down."""
    return any(isinstance(e, RegisterEventHandler)
               and isinstance(e.arguments['event_handler'], OnProcessExit)
               and e.arguments['event_handler'].arguments.get('target_action') is plant
               and any(isinstance(action, Shutdown)
                       for action in e.arguments['event_handler'].arguments['on_exit'])
               for e in entities)


@pytest.mark.parametrize('plant', ['sim', 'bridge'])
def test_the_run_ends_when_its_plant_ends(launch_file, plant):
    """Under ros2 launch a bounded run's plant exits once done (exit_when_done) and the
    launch shuts down on that exit (uwr_closed_loop's differs: the test above)."""
    entities = _entities(launch_file, plant=plant, duration='2.0')
    executable = {'sim': 'uwr_sim_node', 'bridge': 'uwr_station_bridge'}[plant]
    [action] = [e for e in entities if isinstance(e, Node)
                and e.arguments['executable'] == executable]
    assert _ends_the_run(entities, action)
    assert action.arguments['parameters'][-1]['exit_when_done'] is True
    others = [e for e in entities if isinstance(e, Node) and e is not action]
    assert not any(_ends_the_run(entities, other) for other in others)


def _as_launch_ros_runs(action, folder) -> list:
    """The command line launch_ros's Node action runs for action (Jazzy): the executable,
    then --ros-args with its node name, namespace, each params file in order (a dict written
    to a `/**` file first, as its _create_params_file_from_dict does) and its remappings,
    after its ros_arguments in a --ros-args of their own."""
    given = action.arguments
    ros_arguments = list(given.get('ros_arguments') or [])  # its own --ros-args, first
    command = [console_script(given['executable']),
               *(['--ros-args', *ros_arguments] if ros_arguments else []), '--ros-args']
    if given.get('name'):
        command += ['-r', f'__node:={given["name"]}']
    if given.get('namespace'):
        command += ['-r', f'__ns:=/{given["namespace"]}']
    for index, params in enumerate(given.get('parameters') or []):
        if isinstance(params, dict):
            path = folder / f'launch_params_{given["executable"]}_{index}'
            path.write_text(yaml.dump({'/**': {'ros__parameters': params}},
                                      default_flow_style=False))
            params = path
        command += ['--params-file', str(params)]
    for source, target in given.get('remappings') or []:
        command += ['-r', f'{source}:={target}']
    return command


@pytest.mark.slow
@pytest.mark.parametrize('first', ['the_controller_active', 'the_sim_started'])
def test_the_lockstep_loop_runs_to_its_end_as_ros2_launch_starts_it(launch_file, tmp_path,
                                                                     first):
    """Every node started as launch_ros starts it, the controller configured and then
    activated as its event handler asks, on a domain of its own: the run starts without
    uwr_closed_loop's monitor, ends, and its bag equals uwr_experiment to the last bit.
    (Until 2026-12-21 the sim waited for one /uwr/state subscriber more than ros2 launch
    starts, uwr_closed_loop's monitor: the run never began.) Either may come first under
    ros2 launch: the controller active before the sim starts, or the sim started (its gate
    needs only the controller's endpoints) before configure; until 2026-12-24 the second hung
    for ever (the reference of step 0 came while unconfigured and was dropped, and a resent
    step repeats only the state), in one run of a pair of suites."""
    env = {**os.environ, 'ROS_DOMAIN_ID': str(next_domain_id()),
           'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST'}
    entities = _entities(launch_file, duration='1.0', bag=str(tmp_path / 'bag'))
    logs = {}
    processes = {}
    nodes = {entity.arguments['executable']: entity for entity in entities
             if isinstance(entity, Node)}

    def start(name: str) -> None:
        logs[name] = tmp_path / f'{name}.log'
        with open(logs[name], 'w') as log:
            processes[name] = subprocess.Popen(_as_launch_ros_runs(nodes[name], tmp_path),
                                               env=env, stdout=log, stderr=subprocess.STDOUT)
    for name in nodes:
        if name != 'uwr_sim_node' or first == 'the_sim_started':
            start(name)
    activated = [handler.arguments['event_handler'].arguments['target_lifecycle_node']
                 .arguments['executable'] for handler in entities
                 if isinstance(handler, RegisterEventHandler)
                 and isinstance(handler.arguments['event_handler'], OnStateTransition)]
    try:
        if first == 'the_sim_started':
            assert wait_for(lambda: 'starting' in logs['uwr_sim_node'].read_text(), 60)
        for transition in ('configure', 'activate'):
            for name in activated:
                done = subprocess.run([console_script('uwr_lifecycle'), 'set', name, transition],
                                      env=env, capture_output=True, text=True, timeout=60)
                assert done.returncode == 0, done.stderr
        if first == 'the_controller_active':
            start('uwr_sim_node')
        # the run ends by itself: the sim exits 0 once done, and the launch file's
        # OnProcessExit handler's Shutdown sends every other node SIGINT, which each must
        # end within sigterm_timeout (5 s) before launch would escalate
        assert wait_for(lambda: processes['uwr_sim_node'].poll() is not None, 120), \
            '\n'.join(f'--- {name}:\n{log.read_text()[-1500:]}' for name, log in logs.items())
        assert 'steps done' in logs['uwr_sim_node'].read_text()
        assert processes['uwr_sim_node'].returncode == 0
        assert _ends_the_run(entities, nodes['uwr_sim_node'])
        rest = {name: process for name, process in processes.items()
                if name != 'uwr_sim_node'}
        for process in rest.values():
            process.send_signal(signal.SIGINT)
        assert wait_for(lambda: all(p.poll() is not None for p in rest.values()), 5.0), \
            [name for name, p in rest.items() if p.poll() is None]
    finally:
        codes = stop_processes(processes, 30)
    assert codes == {name: 0 for name in processes}, codes
    analyzed = subprocess.run([console_script('uwr_analyze'), str(tmp_path / 'bag')],
                              capture_output=True, text=True, timeout=120)
    assert analyzed.returncode == 0, analyzed.stderr
    offline = run_experiment(ExperimentConfig(duration=1.0)).metrics
    assert json.loads(analyzed.stdout) == offline and offline['steps'] == 100
