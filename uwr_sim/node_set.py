"""The closed loop's node set: which executables run and what each gets on top of the params
file - once, for uwr_closed_loop and for launch/closed_loop.launch.py (pure: no rclpy)."""

from dataclasses import dataclass, field
from typing import Dict, Optional, Sequence, Tuple

from uwr_control.controllers import CONTROLLERS
from uwr_control.trajectory import PATHS
from uwr_msgs_json import contract
from uwr_msgs_json.contract import MODES
from uwr_msgs_json.params_files import ParameterTable, node_schema

__all__ = ['SIM', 'TRAJECTORY', 'CONTROLLER', 'RECORDER', 'BRIDGE', 'FOXGLOVE', 'PLANTS',
           'REALTIME_STARTUP_S', 'LaunchArgument', 'LAUNCH_ARGUMENTS', 'NodeLaunch', 'MANAGED',
           'lifecycle_plan', 'arm_commands', 'node_fqn', 'loop_parameters', 'namespace_remaps',
           'check_namespace', 'loop_nodes']

SIM, TRAJECTORY, CONTROLLER = 'uwr_sim_node', 'uwr_trajectory_node', 'uwr_controller_node'
RECORDER, BRIDGE = 'uwr_recorder', 'uwr_station_bridge'
FOXGLOVE = 'uwr_foxglove'
PLANTS = ('sim', 'bridge')
#: The managed (lifecycle) nodes: unconfigured at start, nothing moves until they are active.
MANAGED = (BRIDGE, CONTROLLER)
#: Realtime under `ros2 launch`: the path starts this long after the launch, by when every
#: node should have matched [s] (uwr_closed_loop starts it once the loop is closed instead).
REALTIME_STARTUP_S = 3.0


@dataclass(frozen=True)
class LaunchArgument:
    """One argument of closed_loop.launch.py (`ros2 launch uwr closed_loop.launch.py k:=v`)."""

    name: str
    default: str
    description: str
    choices: Tuple[str, ...] = ()


LAUNCH_ARGUMENTS = (
    LaunchArgument('controller', '', "control law; '': the params files' (rnpc if none sets "
                   'it)', ('', *CONTROLLERS)),
    LaunchArgument('mode', 'lockstep', 'lockstep (the plant owns /clock) | realtime', MODES),
    LaunchArgument('plant', 'sim', 'sim: uwr_sim_node; bridge: uwr_station_bridge to the '
                   "station at the params file's station_host and station_port", PLANTS),
    LaunchArgument('params_file', '', "ROS parameters file; '': the package's config/uwr.yaml"),
    LaunchArgument('extra_params_file', '', 'a second parameters file, loaded after '
                   'params_file (its keys win): the one uwr_identify writes'),
    LaunchArgument('path', '', "reference path: cosine | excitation (identification runs); "
                   "'': the params file's", ('', *PATHS)),
    LaunchArgument('record', 'true', 'record every contract topic with uwr_recorder',
                   ('true', 'false')),
    LaunchArgument('bag', '', "bag directory to create; '': uwr_bag_<UTC date-time>"),
    LaunchArgument('duration', '0.0', 'lockstep: simulated time to run [s]; 0 runs for ever'),
    LaunchArgument('namespace', '', 'namespace of every node (two robots: robot1, robot2)'),
    LaunchArgument('key_file', '', "plant bridge: the station's pre-shared key file"),
    LaunchArgument('foxglove_port', '', "serve the loop to Foxglove with uwr_foxglove on "
                   "this port (127.0.0.1 only); '': not at all"),
    LaunchArgument('foxglove_tuning', 'false', "let Foxglove's parameter panel set the "
                   "controller's parameters (never while the plant is the bridge, unless the "
                   "params file sets uwr_foxglove's allow_tuning_real_robot)",
                   ('true', 'false')),
    LaunchArgument('arm', 'false', 'plant bridge: activate the controller and the bridge once '
                   'configured (plant sim: always)', ('true', 'false')),
)


@dataclass(frozen=True)
class NodeLaunch:
    """One node process: its executable, and the parameters set over the params file."""

    executable: str
    parameters: Dict[str, object] = field(default_factory=dict)

    @property
    def enclave(self) -> str:
        """Its SROS2 enclave (`--ros-args --enclave`)."""
        return contract.ENCLAVES[self.executable]


def lifecycle_plan(plant: str, arm: bool) -> Tuple[Tuple[str, Tuple[str, ...]], ...]:
    """What a launch does with the managed nodes, in order: (executable, transitions).

    Each is configured; with the sim each is activated too, with the bridge (the real robot)
    only when arm is given: otherwise an operator arms them (arm_commands).
    """
    if plant not in PLANTS:
        raise ValueError(f'plant must be one of {PLANTS}, got {plant!r}')
    managed = (CONTROLLER,) if plant == 'sim' else (CONTROLLER, BRIDGE)
    transitions = ('configure', 'activate') if plant == 'sim' or arm else ('configure',)
    return tuple((node, transitions) for node in managed)


def arm_commands(namespace: str = '') -> Tuple[str, ...]:
    """The commands that arm a configured bridge loop, controller first (ros2cli)."""
    space = '/' + namespace.strip('/') if namespace.strip('/') else ''
    return tuple(f'ros2 lifecycle set {space}/{node} activate' for node in (CONTROLLER, BRIDGE))


def node_fqn(namespace: str, node: str) -> str:
    """The fully qualified name of node in namespace (without its slashes)."""
    return f'/{namespace}/{node}' if namespace else f'/{node}'


def loop_parameters(files: Sequence[str], namespace: str, schema_file: str) -> ParameterTable:
    """The params files as rcl reads them, refused (ParamsError, one line naming the nearest
    valid name) when a key names no node of the loop in namespace or a parameter its node
    does not declare (the nodes' parameters: schema_file, config/uwr.yaml)."""
    table = ParameterTable.of(files)
    table.check(node_schema(schema_file), namespace)
    return table


def namespace_remaps(namespace: str) -> Tuple[Tuple[str, str], ...]:
    """The remaps every node of a loop in namespace gets: its global topics become its own
    (two lockstep loops on one domain must not share /clock, nor their launchers /diagnostics).
    The contract's other topics are relative names: the namespace applies by itself."""
    space = namespace.strip('/')
    if not space:
        return ()
    return tuple((spec.name, f'/{space}{spec.name}') for spec in (contract.CLOCK,
                                                                   contract.DIAGNOSTICS))


def check_namespace(namespace: str) -> str:
    """namespace without its slashes, if it is a valid ROS namespace (ValueError if not)."""
    space = namespace.strip('/')
    if space and not all(part and (part[0].isalpha() or part[0] == '_') and all(
            c.isalnum() or c == '_' for c in part) for part in space.split('/')):
        raise ValueError(f'--namespace {namespace!r} is not a ROS namespace (letters, digits '
                         'and _, parts separated by /, none starting with a digit)')
    return space


def loop_nodes(*, controller: Optional[str], mode: str, plant: str, record: bool,
               duration: float, control_period: float, origin_s: Optional[float] = None,
               bag: str = '', key_file: str = '', realtime_priority: Optional[int] = None,
               path: Optional[str] = None, foxglove_port: Optional[int] = None,
               start_gate: str = '', foxglove_tuning: bool = False,
               exit_when_done: bool = True) -> Tuple[NodeLaunch, ...]:
    """The loop's nodes in start order (recorder, Foxglove server, plant, trajectory,
    controller); the Foxglove server only with a foxglove_port.

    exit_when_done: a lockstep plant with a duration ends its process once done (under ros2
    launch the launch file's exit handler then shuts the run down); uwr_closed_loop passes
    False and stops the nodes itself, the recorder last.

    lockstep: the plant owns time and starts once the controller, the trajectory (and the
    recorder, the Foxglove server) are matched, and with a start_gate (uwr_closed_loop's
    monitor) once that node subscribes to the state too; preview points fall on the sample
    times. realtime: plant and trajectory share origin_s (wall time [s]) as eq. (29)'s time 0.
    """
    if (controller is not None and controller not in CONTROLLERS) or mode not in MODES or \
            plant not in PLANTS:
        raise ValueError(f'controller, mode and plant must be in {CONTROLLERS}, {MODES} and '
                         f'{PLANTS}; got {controller!r}, {mode!r}, {plant!r}')
    if foxglove_port is not None and not 0 <= foxglove_port <= 65535:
        raise ValueError(f'foxglove_port must be within [0, 65535], got {foxglove_port}')
    if path is not None and path not in PATHS:
        raise ValueError(f'path must be one of {", ".join(PATHS)}, got {path!r}')
    watchers = record + (foxglove_port is not None)
    if mode == 'lockstep':
        # state: the controller; /clock: the controller's TimeSource and the trajectory's
        # own subscription and TimeSource; the recorder and the Foxglove server take both
        # (the run starts once they see it from its first step). A start gate is waited for
        # by name, not counted.
        plant_params = {'mode': 'lockstep', 'duration': duration,
                        'control_period': control_period, 'exit_when_done': exit_when_done,
                        'min_state_subscribers': 1 + watchers,
                        'min_clock_subscribers': 3 + watchers,
                        **({'start_gate': start_gate} if start_gate else {})}
        trajectory = {'use_sim_time': True, 'time_origin': 0.0, 'preview_step': control_period}
        control = {'use_sim_time': True}
    else:
        if origin_s is None:
            raise ValueError('realtime needs the time origin shared by plant and trajectory')
        plant_params = {'mode': 'realtime', 'duration': 0.0, 'control_period': control_period}
        trajectory = {'use_sim_time': False, 'time_origin': origin_s}
        control = {'use_sim_time': False}
    if controller is not None:  # else the params files' (a file's value must not be lost)
        control['controller'] = controller
    if realtime_priority is not None:
        plant_params['realtime_priority'] = control['realtime_priority'] = realtime_priority
    if path is not None:
        trajectory['path'] = path
    if plant == 'sim':
        plant_node = NodeLaunch(SIM, {**plant_params, **(
            {'time_origin': origin_s} if mode == 'realtime' else {})})
    else:
        plant_node = NodeLaunch(BRIDGE, {**plant_params, **(
            {'key_file': key_file} if key_file else {})})
    recorder = (NodeLaunch(RECORDER, {'discovery_period': 0.1, **(
        {'output': bag} if bag else {})}),) if record else ()
    viewer = ((NodeLaunch(FOXGLOVE, {'port': foxglove_port, **(
        {'allow_tuning': True} if foxglove_tuning else {})}),) if foxglove_port is not None
              else ())
    return (*recorder, *viewer, plant_node, NodeLaunch(TRAJECTORY, trajectory),
            NodeLaunch(CONTROLLER, control))
