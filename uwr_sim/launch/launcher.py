"""uwr_closed_loop: sim, trajectory, controller and recorder nodes as processes, and metrics.

The backend of `launch_scripts/closed_loop`: writes DIR/metrics.json, DIR/run.json, the
nodes' logs in DIR/logs/ and (unless --no-record) the bag DIR/bag-<UTC time>/ with (unless
--no-plot) its plot DIR/closed_loop.png; prints the metrics as JSON (the keys of
uwr_experiment --json).
"""

import argparse
import collections
import ctypes
import dataclasses
import json
import os
import shlex
import signal
import subprocess
import sys
import threading
import time
from typing import Callable, Dict, List, Optional, Sequence, Tuple

from diagnostic_msgs.msg import DiagnosticArray
from nav_msgs.msg import Odometry
from rcl_interfaces.msg import ParameterEvent
import rclpy
from rclpy.context import Context
from rclpy.parameter import parameter_value_to_python
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message
from rclpy.signals import SignalHandlerOptions
from std_msgs.msg import String

from uwr_control.controllers import CONTROLLERS
from uwr_control.loop_log import LoopLog
from uwr_control.trajectory import PATHS, CosinePath, Path, SweepSettings, make_path
from uwr_msgs_json import cdr, contract, early_signals
from uwr_msgs_json.cli import HelpFormatter
from uwr_msgs_json.codec import CommandSample, StateSample
from uwr_msgs_json.contract import MODES
from uwr_msgs_json.errors import ContractError
from uwr_msgs_json.processes import stop_processes
from uwr_msgs_json.ros.executables import find_executable
from uwr_msgs_json.ros.lifecycle import LifecycleClient, LifecycleError, LifecycleInterrupted
from uwr_msgs_json.ros.shm import remove_unfinished_segments
from uwr_msgs_json.ros.support import (
    BackgroundSpinner,
    SerializedNode,
    config_file,
    discovery_environment,
    end_process_keeping_participant,
    make_executor,
    qos_profile,
)
from uwr_msgs_json.station import KeyFileError, create_key_file
from uwr_msgs_json.status import decode_status
from uwr_msgs_json.time_base import period_nanoseconds, whole_steps
from uwr_sim.closed_loop import PlantConfig
from uwr_sim.node_set import (
    BRIDGE,
    CONTROLLER,
    FOXGLOVE,
    MANAGED,
    PLANTS,
    RECORDER,
    SIM,
    TRAJECTORY,
    arm_commands,
    check_namespace,
    lifecycle_plan,
    loop_nodes,
    loop_parameters,
    namespace_remaps,
    node_fqn,
)

__all__ = ['NODES', 'default_params_file', 'Monitor', 'main']

PROGRAM = 'uwr_closed_loop'
#: The monitor's node name: in lockstep, the sim's start_gate.
MONITOR = 'uwr_closed_loop_monitor'
NODES = (SIM, TRAJECTORY, CONTROLLER)
RECORDER_DIAGNOSTIC = contract.DIAGNOSTIC_NAMES[RECORDER]
FOXGLOVE_DIAGNOSTIC = contract.DIAGNOSTIC_NAMES[FOXGLOVE]
#: Publishers the recorder must be matched with before the loop starts (one node each;
#: /diagnostics from the three nodes and the recorder itself).
RECORDED_PUBLISHERS = {**{topic.name: 1 for topic in contract.TOPICS.values()},
                       contract.DIAGNOSTICS.name: len(NODES) + 1}
SIM_DIAGNOSTIC = contract.DIAGNOSTIC_NAMES[SIM]
EMULATOR = 'uwr_station_emulator'
#: Realtime: the path's origin, set once the loop is closed, is at least this far ahead [s]:
#: time for the plant and the trajectory to take it (each refuses an origin that has passed).
PATH_START_LEAD_S = 1.0
#: ... and at least this many times the slowest answer of theirs to asking it before [s].
PATH_START_LEAD_ANSWERS = 4.0
#: Times the path's origin is asked for again, each twice as far ahead, when the first node
#: refused it as passed (nothing has started then).
PATH_START_ATTEMPTS = 4
DONE_DIAGNOSTIC = {'sim': SIM_DIAGNOSTIC, 'bridge': contract.DIAGNOSTIC_NAMES[BRIDGE]}


def default_params_file() -> str:
    """config/uwr.yaml of the source tree, else of the installed package share."""
    try:
        return config_file('uwr.yaml')
    except ValueError as error:
        raise ValueError(f'{error}: source install/setup.bash, or give --params') from None


class Monitor(SerializedNode):
    """Listens to the controller's status (it carries the state answered and the command)
    and to the diagnostics, and fills a LoopLog.

    Its callbacks only keep the serialized bytes, so it keeps up with the fastest loop;
    drain() decodes them in the caller's thread. It does not listen to the state and command
    themselves, so each has one reader fewer (a step costs one DDS delivery per reader).
    """

    def __init__(self, log: LoopLog, context: Context, wait_for_recorder: bool = False,
                 plant_diagnostic: str = SIM_DIAGNOSTIC, namespace: str = '') -> None:
        """Subscribe (raw) with the contract's QoS in the loop's namespace; start the loop
        once the managed nodes are brought up (brought_up) and the recorder is ready."""
        super().__init__(MONITOR, context=context,
                         namespace='/' + namespace, cli_args=_ros_arguments(namespace))
        self.lifecycle = LifecycleClient(self, MANAGED, interrupted=early_signals.STOP.is_set)
        self.brought_up = threading.Event()
        self.log = log
        self.wait_for_recorder = wait_for_recorder
        self.plant_diagnostic = plant_diagnostic
        self.diagnostics: Dict[str, dict] = {}
        self.refused = 0
        self.received = collections.Counter()
        self._raw = {topic.name: collections.deque() for topic in self.TOPICS}
        self._topic_subscriptions = {}
        for topic in (contract.CONTROLLER_STATUS, contract.DIAGNOSTICS):
            self._subscribe(topic)
        self._gate = None
        self._arm_timer = self.every(0.01, self._arm)
        #: Parameters set during the run (`ros2 param set`, a Foxglove client's tuning):
        #: {stamp_ns, node, name, value} each, in order.
        self.parameter_changes: List[dict] = []
        self.create_subscription(ParameterEvent, '/parameter_events', self._on_parameters,
                                 QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE))

    def _on_parameters(self, event: ParameterEvent) -> None:
        if event.node.rsplit('/', 1)[-1] not in contract.NODE_NAMES:
            return
        for parameter in event.changed_parameters:
            self.parameter_changes.append({
                'stamp_ns': event.stamp.sec * 1_000_000_000 + event.stamp.nanosec,
                'node': event.node, 'name': parameter.name,
                'value': parameter_value_to_python(parameter.value)})

    def _subscribe(self, topic) -> None:
        keep = self._raw[topic.name].append
        self._topic_subscriptions[topic] = self.create_subscription(
            self.TOPICS[topic], topic.endpoint_name, lambda data, keep=keep: keep(data),
            qos_profile(topic, 'observer'), raw=True)

    def _arm(self) -> None:
        # In lockstep the sim starts once this node subscribes to the state (its
        # start_gate, waited for by name): do so (the gate) only when the controller is
        # active (its first answer is to the first state); with a recorder, also wait until
        # it is matched with every publisher of the loop. Once statuses flow, the gate has
        # done its work: drop it.
        if self._gate is None:
            if self.brought_up.is_set() and (not self.wait_for_recorder
                                             or self.recorder_ready()):
                self._gate = self.create_subscription(
                    Odometry, contract.STATE.endpoint_name, lambda data: None,
                    qos_profile(contract.STATE, 'observer'), raw=True)
        elif self._raw[contract.CONTROLLER_STATUS.name] or self.log.answered_count:
            self._arm_timer.cancel()
            self.destroy_subscription(self._gate)

    TOPICS = {contract.CONTROLLER_STATUS: String, contract.DIAGNOSTICS: DiagnosticArray}

    def drain(self) -> None:
        """Decode every message received so far into the log."""
        for topic, message_type in self.TOPICS.items():
            queue = self._raw[topic.name]
            while queue:
                self.received[topic.name] += 1
                try:
                    self._decode(topic, message_type, queue.popleft())
                except ContractError:
                    self.refused += 1

    def _decode(self, topic, message_type: type, data: bytes) -> None:
        if topic is contract.CONTROLLER_STATUS:
            status = decode_status(cdr.decode_string(data))
            if status['x'] is None:
                raise ContractError('controller status: version 2 carries no state')
            stamp = status['stamp_ns']
            self.log.add_state(StateSample(stamp, status['x'], status['xdot']))
            self.log.add_command(CommandSample(stamp, status['omega_ref']))
            self.log.add_saturated(stamp, status['saturated'])
        else:
            for status in deserialize_message(data, message_type).status:
                self.diagnostics[status.name] = {
                    'level': int.from_bytes(status.level, 'little'),
                    'message': status.message,
                    **{pair.key: pair.value for pair in status.values}}

    def recorder_ready(self, clock: bool = True) -> bool:
        """True once the recorder reports a match with every publisher of the loop (clock
        False: /clock aside, as realtime has none)."""
        values = self.diagnostics.get(RECORDER_DIAGNOSTIC, {})
        return all(int(values.get(f'publishers {topic}', 0)) >= count
                   for topic, count in RECORDED_PUBLISHERS.items()
                   if clock or topic != contract.CLOCK.name)

    def sim_done(self) -> bool:
        """True once the sim's diagnostics say its lockstep run is done."""
        self.drain()
        return '(done)' in self.diagnostics.get(self.plant_diagnostic, {}).get('message', '')

    def answered_past_end(self, grace_ns: int = 1_000_000_000) -> bool:
        """Realtime: True once a state stamped at or past the run's end is answered (the
        commands come in order, so every earlier answer is in), or grace_ns after the end."""
        self.drain()
        latest = self.log.latest_answered_ns
        return ((latest is not None and latest >= self.log.end_ns)
                or time.time_ns() > self.log.end_ns + grace_ns)

    def count_answered(self) -> int:
        """Drain, then count the samples answered so far (kept up as they come: O(1))."""
        self.drain()
        return self.log.answered_count


def _wait_for(predicate, timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline or STOP.is_set():
            return False
        time.sleep(0.01)
    return True


def _ros_arguments(namespace: str) -> List[str]:
    """--ros-args putting a node in the loop's namespace (nothing for the root one)."""
    if not namespace:
        return []
    return ['--ros-args', '-r', f'__ns:=/{namespace}',
            *(item for source, target in namespace_remaps(namespace)
              for item in ('-r', f'{source}:={target}'))]


def node_arguments(params_files: Sequence[str], overrides: Dict[str, object],
                   namespace: str = '', enclave: str = '') -> List[str]:
    """A node's command line after its executable: the namespace, every params file in
    order (later ones win), then the overrides and its SROS2 enclave."""
    arguments = [*_ros_arguments(namespace), '--ros-args',
                 *(item for path in params_files for item in ('--params-file', path))]
    for key, value in overrides.items():
        text = ('true' if value else 'false') if isinstance(value, bool) else str(value)
        arguments += ['-p', f'{key}:={text}']
    if enclave:
        arguments += ['--enclave', enclave]
    return arguments


def _start_node(node: str, params_files: Sequence[str], overrides: Dict[str, object],
                logs: str, env: dict, namespace: str = '') -> subprocess.Popen:
    return _start_process(node, node_arguments(params_files, overrides, namespace,
                                               contract.ENCLAVES[node]), logs, env)


def _start_process(name: str, arguments: List[str], logs: str, env: dict,
                   control: bool = False) -> subprocess.Popen:
    """Start an executable, its output in logs/NAME.log (control: its stdin a pipe)."""
    log = open(os.path.join(logs, name + '.log'), 'w')
    return subprocess.Popen([find_executable(name, PROGRAM), *arguments],
                            stdin=subprocess.PIPE if control else None, stdout=log,
                            stderr=subprocess.STDOUT, env=env, start_new_session=True,
                            preexec_fn=_die_with_parent)


def _emulator_port(process: subprocess.Popen, port_file: str, timeout: float = 30.0) -> int:
    """The port the emulator bound (it picks a free one and writes it to port_file)."""
    deadline = time.monotonic() + timeout
    while not os.path.exists(port_file):
        if process.poll() is not None or time.monotonic() > deadline or STOP.is_set():
            raise ValueError(f'{EMULATOR} did not start (exit code {process.poll()}); see '
                             'its log')
        time.sleep(0.01)
    with open(port_file) as stream:
        return int(stream.read())


def _station_key(path: Optional[str], out: str) -> str:
    """The key file to use: the one given, else a fresh one in out (mode 600)."""
    if path:
        return os.path.abspath(path)
    key = os.path.abspath(os.path.join(out, 'station.key'))
    try:
        create_key_file(key)
    except KeyFileError as error:
        raise ValueError(str(error)) from None
    return key


def _emulator_arguments(sim_params: dict, mode: str, period_s: float, origin_ns: int,
                        key: str, port_file: str, stats: str) -> List[str]:
    """uwr_station_emulator's command line: the sim node's plant parameters as options."""
    arguments = ['--key-file', key, '--port', '0', '--port-file', port_file, '--mode', mode,
                 '--control-period', repr(period_s), '--stats', stats]
    if mode == 'realtime':
        arguments += ['--time-origin', repr(origin_ns * 1e-9), '--control-stdin']
    for spec in dataclasses.fields(PlantConfig):
        if spec.name in sim_params:
            arguments += ['--' + spec.name.replace('_', '-'), str(sim_params[spec.name])]
    return arguments


def _die_with_parent() -> None:
    """In the child: get SIGTERM when the launcher dies, however it dies (Linux).

    SIGINT starts ignored, so one that lands while the child is still importing (before
    its handlers exist) is not a KeyboardInterrupt traceback; stop_processes sends it again.
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        libc = ctypes.CDLL('libc.so.6', use_errno=True)
        libc.prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except OSError:
        pass


def build_parser() -> argparse.ArgumentParser:
    """The closed_loop argument parser."""
    parser = argparse.ArgumentParser(
        prog=PROGRAM, formatter_class=HelpFormatter,
        description='Run uwr_sim_node, uwr_trajectory_node and uwr_controller_node as '
                    'separate processes, then print the metrics as JSON.')
    parser.add_argument('--controller', choices=CONTROLLERS, default=None,
                        help="control law (default: the params files' controller, rnpc if "
                        'none sets it)')
    parser.add_argument('--mode', choices=MODES, default='lockstep')
    parser.add_argument('--duration', type=float, default=20.0,
                        help='simulated time [s] (wall time in realtime mode)')
    parser.add_argument('--out', default='results/closed_loop', help='output folder')
    parser.add_argument('--params', action='append', default=None, metavar='FILE',
                        help='ROS parameters file (default: config/uwr.yaml); give it again '
                        'to add files: later ones override earlier keys, as repeated '
                        '--params-file does in ROS')
    parser.add_argument('--path', choices=PATHS, default=None,
                        help="override the trajectory's path: cosine (the paper) or "
                        'excitation (identification runs: uwr_identify)')
    parser.add_argument('--domain-id', type=int,
                        default=int(os.environ.get('ROS_DOMAIN_ID', '0')),
                        help='ROS_DOMAIN_ID of the run')
    parser.add_argument('--timeout', type=float, default=None,
                        help='give up after this many seconds of wall time, start-up '
                        'included (default: 600 s plus twice --duration)')
    parser.add_argument('--control-period', type=float, default=None,
                        help='override control_period of the params file [s]')
    parser.add_argument('--quiet', action='store_true', help='no progress on stderr')
    parser.add_argument('--plant', choices=PLANTS, default='sim',
                        help='sim: uwr_sim_node; bridge: uwr_station_emulator (the robot side '
                        'of the station protocol) behind uwr_station_bridge')
    parser.add_argument('--arm', action='store_true',
                        help='--plant bridge: activate the controller and the bridge once '
                        'configured (without it the loop waits to be armed: the command is '
                        'printed); --plant sim is always armed')
    parser.add_argument('--key-file', help='--plant bridge: pre-shared key (default: a new '
                        'one in DIR/station.key)')
    parser.add_argument('--namespace', default='', metavar='NS',
                        help='run every node in namespace NS (its /clock and /diagnostics '
                        'too): two loops on one domain, or two robots')
    parser.add_argument('--no-record', action='store_true',
                        help='do not record the bag (DIR/bag-<UTC time>/) nor plot it')
    parser.add_argument('--no-plot', action='store_true',
                        help='record and analyse the bag, but do not plot it '
                        '(DIR/closed_loop.png; matplotlib takes ~1 s of CPU)')
    parser.add_argument('--foxglove-port', type=int, default=None, metavar='P',
                        help='also run uwr_foxglove on port P (127.0.0.1; 0: any free one, '
                        'in its log): watch the loop in Foxglove')
    parser.add_argument('--foxglove-tuning', action='store_true',
                        help="with --foxglove-port: let Foxglove's parameter panel set the "
                        "controller's parameters (off: shown only; never with --plant bridge "
                        "unless the params file sets uwr_foxglove's allow_tuning_real_robot)")
    parser.add_argument('--realtime-priority', type=int, default=None, metavar='N',
                        help='override realtime_priority of the plant and controller nodes: '
                        'SCHED_FIFO priority 1-99 of their processes, 0 normal scheduling')
    return parser


@dataclasses.dataclass
class RunPlan:
    """Everything a run needs, worked out from the command line and the params file before
    anything starts."""

    args: argparse.Namespace
    namespace: str
    params_files: Tuple[str, ...]
    sim_params: dict
    path: Path
    period_ns: int
    steps: int
    origin_ns: int
    end_ns: int
    bag: str
    env: dict
    key: str = ''  # the station key file (bridge runs)
    controller: str = 'rnpc'  # the law the controller runs (--controller, else the files')
    overrides: Dict[str, Dict[str, object]] = dataclasses.field(default_factory=dict)
    nodes: tuple = ()  # the loop's executables, the recorder aside
    emulator_arguments: Optional[List[str]] = None
    port_file: str = ''
    loop_closed_ns: Optional[int] = None  # realtime: the first state answered (ROS time)

    def start_clock(self, origin_ns: int) -> None:
        """Plan the nodes for a path that starts at origin_ns (realtime; lockstep: 0): their
        parameters and the emulator's command line carry it."""
        args = self.args
        self.origin_ns, self.end_ns = origin_ns, origin_ns + self.steps * self.period_ns
        nodes = loop_nodes(controller=args.controller, mode=args.mode, plant=args.plant,
                           record=self.record, duration=args.duration if self.lockstep else 0.0,
                           control_period=self.period_ns * 1e-9,
                           origin_s=None if self.lockstep else origin_ns * 1e-9, bag=self.bag,
                           key_file=self.key, realtime_priority=args.realtime_priority,
                           path=args.path, foxglove_port=args.foxglove_port,
                           start_gate=MONITOR, foxglove_tuning=args.foxglove_tuning,
                           exit_when_done=False)  # (_stop_all stops them, the recorder last)
        self.overrides = {node.executable: dict(node.parameters) for node in nodes}
        self.nodes = tuple(node.executable for node in nodes if node.executable != RECORDER)
        if args.plant == 'bridge':
            self.emulator_arguments = _emulator_arguments(
                self.sim_params, args.mode, self.period_ns * 1e-9, origin_ns, self.key,
                self.port_file, os.path.abspath(os.path.join(args.out, 'station_stats.json')))

    @property
    def record(self) -> bool:
        """True when the run is recorded."""
        return not self.args.no_record

    @property
    def lockstep(self) -> bool:
        """True in lockstep mode."""
        return self.args.mode == 'lockstep'

    @property
    def logs(self) -> str:
        """The folder of the processes' logs."""
        return os.path.join(self.args.out, 'logs')


def plan_run(args: argparse.Namespace) -> RunPlan:
    """Check the arguments, read the params file, and plan the nodes and their parameters;
    ValueError naming what is wrong."""
    if not 0 <= args.domain_id <= 232:
        raise ValueError(f'--domain-id must be within [0, 232], got {args.domain_id}')
    if args.timeout is None:  # start-up, then the run (realtime: its wall time) twice over
        args.timeout = 600.0 + 2.0 * max(0.0, args.duration)
    if not 0 < args.timeout <= 1e6:
        raise ValueError(f'--timeout must be within (0, 1e6] s, got {args.timeout}')
    if args.realtime_priority is not None and not 0 <= args.realtime_priority <= 99:
        raise ValueError(f'--realtime-priority must be within [0, 99], got '
                         f'{args.realtime_priority}')
    if args.foxglove_port is not None and not 0 <= args.foxglove_port <= 65535:
        raise ValueError(f'--foxglove-port must be within [0, 65535], got {args.foxglove_port}')
    namespace = check_namespace(args.namespace)
    params_files = tuple(os.path.abspath(path) for path in args.params or
                         [default_params_file()])
    for params_file in params_files:
        if not os.path.isfile(params_file):
            raise ValueError(f'--params {params_file}: no such file')
    parameters = loop_parameters(params_files, namespace, default_params_file())
    sim_params = parameters.for_node(node_fqn(namespace, SIM))
    path_params = parameters.for_node(node_fqn(namespace, TRAJECTORY))
    controller = args.controller or str(parameters.for_node(
        node_fqn(namespace, CONTROLLER)).get('controller', 'rnpc'))
    if args.control_period is not None:
        sim_params['control_period'] = args.control_period
    if args.path is not None:
        path_params['path'] = args.path
    period_ns = period_nanoseconds(float(sim_params.get('control_period', 0.01)))
    path = make_path(*(settings_type(**{spec.name: path_params[spec.name]
                                        for spec in dataclasses.fields(settings_type)
                                        if spec.name in path_params})
                       for settings_type in (CosinePath, SweepSettings)))
    steps = whole_steps(args.duration, period_ns * 1e-9, '--duration')
    os.makedirs(os.path.join(args.out, 'logs'), exist_ok=True)
    bag = os.path.abspath(os.path.join(args.out, time.strftime('bag-%Y%m%d-%H%M%S',
                                                               time.gmtime())))
    if not args.no_record and os.path.exists(bag):
        raise ValueError(f'{bag} exists already (one run per second per --out)')
    env = discovery_environment(dict(os.environ, ROS_DOMAIN_ID=str(args.domain_id),
                                     PYTHONFAULTHANDLER='1'))
    key = _station_key(args.key_file, args.out) if args.plant == 'bridge' else ''
    plan = RunPlan(args, namespace, params_files, sim_params, path, period_ns, steps, 0, 0,
                   bag, env, key, controller)
    if args.plant == 'bridge':
        plan.port_file = os.path.abspath(os.path.join(args.out, 'station.port'))
        if os.path.exists(plan.port_file):
            os.unlink(plan.port_file)
    # realtime: an origin past the run's timeout, so the path waits at its start until
    # run() sets the real one once the loop is closed
    plan.start_clock(0 if plan.lockstep else
                     time.time_ns() + round((args.timeout + 60.0) * 1e9))
    return plan


def run(args: argparse.Namespace) -> dict:
    """Run the loop; return {'metrics', 'exit_codes', 'diagnostics', ...}."""
    plan = plan_run(args)
    # The monitor's own participant reads the discovery range and profile from this
    # process's environment (rclpy has no option for them), so it gets what the nodes get.
    for name in ('ROS_AUTOMATIC_DISCOVERY_RANGE', 'FASTRTPS_DEFAULT_PROFILES_FILE'):
        if name in plan.env:
            os.environ[name] = plan.env[name]
    remove_unfinished_segments()  # a node killed mid-start must not hang this run
    context = Context()
    rclpy.init(context=context, domain_id=args.domain_id, args=list(contract.OPERATOR_ARGUMENTS),
               signal_handler_options=SignalHandlerOptions.NO)
    log = LoopLog(plan.path, plan.origin_ns, plan.end_ns)
    monitor = Monitor(log, context, wait_for_recorder=plan.record and plan.lockstep,
                      plant_diagnostic=DONE_DIAGNOSTIC[args.plant], namespace=plan.namespace)
    executor = make_executor(context)
    executor.add_node(monitor)
    spinner = BackgroundSpinner(executor)
    processes: Dict[str, subprocess.Popen] = {}
    ended: Optional[BaseException] = None  # what ended the run before its end
    # Lockstep: the plant starts once the controller is up, as it starts the run (on its
    # first step the trajectory publishes a reference once: a controller not configured yet
    # would drop it). Realtime: all at once, the path waits for the loop to close.
    plant = (SIM, BRIDGE) if plan.lockstep else ()
    first = tuple(node for node in plan.nodes if node not in plant)
    try:
        _start(plan, processes, ((RECORDER,) if plan.record else ()) + first)
        _bring_up(plan, monitor, processes, tuple(node for node in first if node in MANAGED))
        later = tuple(node for node in plan.nodes if node in plant)
        _start(plan, processes, later)
        _bring_up(plan, monitor, processes, tuple(node for node in later if node in MANAGED))
        _report_arming(plan)
        monitor.brought_up.set()
        if not plan.lockstep:
            _start_path(plan, monitor, processes)
            log.origin_ns, log.end_ns = plan.origin_ns, plan.end_ns
        _supervise(plan, monitor, processes)
    except (KeyboardInterrupt, RuntimeError) as error:
        ended = error
    finally:
        executables = {name: process.args[0] for name, process in processes.items()}
        codes = _stop_all(processes)
        spinner.stop()
        # As the nodes do (run_node): a launcher process keeps its participant, deleting it
        # just as the nodes' go away is the Fast DDS 2.14 deadlock; main() ends the process.
        monitor.keep_participant = early_signals.PROCESS_ENTRY.is_set()
        monitor.destroy_node()
        if monitor.keep_participant:
            PARTICIPANT_KEPT.set()
        else:
            rclpy.try_shutdown(context=context)
    if ended is None:
        return _report(plan, monitor, log, codes, executables)
    try:  # what ran until then, if anything did
        result = _report(plan, monitor, log, codes, executables,
                         ended='interrupted' if isinstance(ended, KeyboardInterrupt)
                         else str(ended))
    except RuntimeError:
        result = None
    raise RunEnded(ended, result)


class RunEnded(Exception):
    """The run ended before its end (a signal, a timeout, a node that exited): what ended
    it, and the report of what ran (None when no step was answered)."""

    def __init__(self, cause: BaseException, result: Optional[dict]) -> None:
        """cause: KeyboardInterrupt (a signal) or the RuntimeError that ended the run."""
        super().__init__(str(cause))
        self.cause = cause
        self.result = result


def run_summary(plan: 'RunPlan', result: dict) -> str:
    """The run in one line: steps answered of those planned, time disarmed, e-stops,
    watchdog trips and, in realtime, the plant's state -> command p99 and missed commands."""
    control = result['diagnostics'].get(contract.DIAGNOSTIC_NAMES['uwr_controller_node'], {})
    parts = [f'{result["metrics"]["steps"]} of {plan.steps} steps answered',
             f'disarmed {float(control.get("disarmed_s", 0.0)):.1f} s',
             f'e-stops {control.get("estops", 0)}',
             f'watchdog trips {control.get("trips", 0)}']
    plant = result['diagnostics'].get(DONE_DIAGNOSTIC[plan.args.plant], {})
    if not plan.lockstep and 'latency_p99_s' in plant:
        parts.append(f'state -> command p99 {float(plant["latency_p99_s"]) * 1e3:.2f} ms')
    if not plan.lockstep and plant:
        parts.append(f'missed commands {plant.get("missed_commands", 0)}')  # (counted once)
    return '; '.join(parts)


def _start(plan: RunPlan, processes: Dict[str, subprocess.Popen], nodes: tuple) -> None:
    """Start nodes (the bridge after the station emulator, whose port it gets)."""
    for node in nodes:
        if node == BRIDGE:
            processes[EMULATOR] = _start_process(EMULATOR, plan.emulator_arguments, plan.logs,
                                                 plan.env, control=not plan.lockstep)
            plan.overrides[BRIDGE]['station_port'] = _emulator_port(processes[EMULATOR],
                                                                    plan.port_file)
        processes[node] = _start_node(node, plan.params_files, plan.overrides[node], plan.logs,
                                      plan.env, plan.namespace)


def _bring_up(plan: RunPlan, monitor: 'Monitor', processes: Dict[str, subprocess.Popen],
              nodes: tuple) -> None:
    """Take the managed nodes among nodes through lifecycle_plan, as a lifecycle manager
    does, over their services; RuntimeError with the node's own reason when one refuses."""
    deadline = time.monotonic() + plan.args.timeout
    for node, transitions in lifecycle_plan(plan.args.plant, plan.args.arm):
        if node not in nodes:
            continue
        while not monitor.lifecycle.wait_for_services(node, 0.2):
            if STOP.is_set():
                raise KeyboardInterrupt
            if processes[node].poll() is not None:
                raise RuntimeError(_exited_early(plan, processes, [node]))
            if time.monotonic() > deadline:
                raise RuntimeError(f'{node}: no lifecycle services within {plan.args.timeout} s')
        for transition in transitions:
            try:
                monitor.lifecycle.change(node, transition)
            except LifecycleInterrupted:
                raise KeyboardInterrupt from None  # a signal: the launcher stops, exit 0
            except LifecycleError as error:
                if processes[node].poll() is not None:  # it ended under the call
                    raise RuntimeError(_exited_early(plan, processes, [node])) from None
                raise RuntimeError(f'{error}: {_exit_reason(plan, node)}') from None


def _start_path(plan: RunPlan, monitor: 'Monitor',
                processes: Dict[str, subprocess.Popen]) -> None:
    """Realtime: once the loop is closed (the controller answered a state; with a recorder,
    it is matched with every publisher), start the path PATH_START_LEAD_S ahead: its origin
    goes to the plant (the sim, or the station emulator) and the trajectory, which take it
    only while it is to come; RuntimeError saying why the path could not start."""
    deadline = time.monotonic() + plan.args.timeout
    while True:
        monitor.drain()
        if monitor.log.latest_answered_ns is not None and (
                not plan.record or monitor.recorder_ready(clock=False)):
            break
        _check_waiting(plan, processes, deadline, f'the loop did not close within '
                       f'{plan.args.timeout} s (no state answered); see {plan.logs}')
        time.sleep(0.01)
    plan.loop_closed_ns = min(monitor.log.answered())

    def set_trajectory(origin_s: float) -> None:
        monitor.lifecycle.set_parameters(TRAJECTORY, {'time_origin': origin_s})

    if plan.args.plant == 'bridge':
        setters = (lambda origin_s: _move_emulator_origin(plan, processes[EMULATOR], origin_s),
                   set_trajectory)
    else:
        setters = (lambda origin_s: monitor.lifecycle.set_parameters(
            SIM, {'time_origin': origin_s}), set_trajectory)
    try:
        origin_s = set_path_origin(setters, plan.origin_ns * 1e-9)
    except LifecycleInterrupted:
        raise KeyboardInterrupt from None
    except LifecycleError as error:
        raise RuntimeError(f'the path could not start: {error}') from None
    plan.start_clock(round(origin_s * 1e9))


def set_path_origin(setters: Sequence[Callable[[float], None]], waiting_origin_s: float,
                    clock: Callable[[], float] = time.time) -> float:
    """Give every node, through its setter (in order; LifecycleError when it refuses), one
    path origin still to come, and return it [s]. Each is first asked the origin it waits
    at (which moves nothing, and matches the launcher with its parameter service: the slow
    part of a first answer); the origin is then at least PATH_START_LEAD_S and
    PATH_START_LEAD_ANSWERS times their slowest answer ahead, and asked again further ahead
    when the first node refused it as passed, up to PATH_START_ATTEMPTS times."""
    slowest = 0.0
    for set_origin in setters:
        asked = clock()
        set_origin(waiting_origin_s)
        slowest = max(slowest, clock() - asked)
    lead = max(PATH_START_LEAD_S, PATH_START_LEAD_ANSWERS * slowest)
    for attempt in range(PATH_START_ATTEMPTS):
        origin_s = clock() + lead  # a double, as the nodes take it
        try:
            setters[0](origin_s)
        except LifecycleError:
            if clock() < origin_s or attempt == PATH_START_ATTEMPTS - 1:
                raise
            lead *= 2
            continue
        for set_origin in setters[1:]:
            set_origin(origin_s)
        return origin_s
    raise AssertionError('unreachable')


def _move_emulator_origin(plan: RunPlan, emulator: subprocess.Popen, origin_s: float,
                          timeout: float = 10.0) -> None:
    """Give the station emulator the path's origin on its control input; LifecycleError
    with its answer when it refused (its answers are in its log)."""
    log = os.path.join(plan.logs, EMULATOR + '.log')
    answer = f'{EMULATOR}: time origin '
    with open(log, 'rb') as stream:
        stream.seek(0, os.SEEK_END)
        emulator.stdin.write(f'time_origin {origin_s!r}\n'.encode())
        emulator.stdin.flush()
        deadline = time.monotonic() + timeout
        pending = b''
        while time.monotonic() < deadline:
            pending += stream.read()
            for line in pending.decode(errors='replace').splitlines():
                if line.startswith(answer + 'moved'):
                    return
                if line.startswith(answer + 'refused'):
                    raise LifecycleError(f'{EMULATOR} refused it: {line[len(answer):]}')
            if emulator.poll() is not None:
                break
            time.sleep(0.01)
    raise LifecycleError(f'{EMULATOR} did not answer its time origin within {timeout:g} s')


def _report_arming(plan: RunPlan) -> None:
    """Say how to arm a loop the launcher left configured only (a bridge run without --arm)."""
    if all('activate' in transitions
           for _, transitions in lifecycle_plan(plan.args.plant, plan.args.arm)):
        return
    if not plan.args.quiet:
        # the run's domain and discovery range with each, so the lines work when copied
        prefix = ' '.join(f'{name}={shlex.quote(plan.env[name])}' for name in (
            'ROS_DOMAIN_ID', 'ROS_AUTOMATIC_DISCOVERY_RANGE') if plan.env.get(name))
        print(f'{PROGRAM}: configured, not armed: nothing moves until you run\n  '
              + '\n  '.join(f'{prefix} {line}' for line in arm_commands(plan.namespace))
              + '\n(without ros2cli: uwr_lifecycle set NODE activate, with the same '
              'variables)', file=sys.stderr)


def _exited_early(plan: RunPlan, processes: Dict[str, subprocess.Popen],
                  dead: List[str]) -> str:
    """Which processes ended before the run did, each with the reason its log gives."""
    return '; '.join(f'{name} exited early (exit code {processes[name].returncode}): '
                     f'{_exit_reason(plan, name)}' for name in dead)


def _exit_reason(plan: RunPlan, node: str) -> str:
    """The line of node's log that says why it ended: its one-line error (`error: ...`),
    else its last error or warning, else the last line of a traceback; else where the log
    is."""
    path = os.path.join(plan.logs, node + '.log')
    try:
        with open(path, errors='replace') as stream:
            lines = [line.strip() for line in stream if line.strip()]
    except OSError:
        lines = []
    for pick in (lambda line: line.startswith('error: '),
                 lambda line: '[ERROR]' in line or '[WARN]' in line or '[FATAL]' in line):
        found = [line for line in lines if pick(line)]
        if found:
            return found[-1]
    if any(line.startswith('Traceback') for line in lines):
        return f'{lines[-1]} (traceback in {path})'
    return f'see {path}'


def _supervise(plan: RunPlan, monitor: 'Monitor',
               processes: Dict[str, subprocess.Popen]) -> None:
    """Wait until the run's steps are answered (lockstep) or its time is over (realtime);
    RuntimeError when a process exits early or the run times out."""
    args, steps = plan.args, plan.steps
    deadline = time.monotonic() + args.timeout
    shown = -1
    viewer = args.foxglove_port is not None  # its URL still to print (0: a port it chose)
    while True:
        done = monitor.count_answered()
        if viewer:
            served = monitor.diagnostics.get(FOXGLOVE_DIAGNOSTIC, {}).get('message', '')
            if 'ws://' in served:
                viewer = False
                print(f'{PROGRAM}: Foxglove: {served.split("serving ", 1)[-1]} (Open '
                      'connection -> Foxglove WebSocket; layout: '
                      f'{write_foxglove_layout(args.out, plan.namespace)})', file=sys.stderr)
        if not args.quiet and done * 10 // steps > shown:
            shown = done * 10 // steps
            print(f'{PROGRAM}: {args.mode} {plan.controller}: {done}/{steps} steps',
                  file=sys.stderr)
        if done >= steps:
            if plan.lockstep:  # the sim reports its pace once done
                _wait_for(lambda: monitor.sim_done(), 2.0)
            return
        if not plan.lockstep and time.time_ns() > plan.end_ns and monitor.answered_past_end():
            return
        _check_waiting(plan, processes, deadline, f'timed out after {args.timeout} s at '
                       f'{done}/{steps} steps (received {dict(monitor.received)})')
        time.sleep(0.02)


def write_foxglove_layout(out: str, namespace: str) -> str:
    """DIR/foxglove_layout.json: config/foxglove/uwr_loop.json with the loop's topic names
    (its namespace applied); its path."""
    from uwr_bag.foxglove import layout_in_namespace
    with open(config_file(os.path.join('foxglove', 'uwr_loop.json'))) as stream:
        layout = json.load(stream)
    path = os.path.abspath(os.path.join(out, 'foxglove_layout.json'))
    with open(path, 'w') as stream:
        json.dump(layout_in_namespace(layout, namespace), stream, indent=2)
        stream.write('\n')
    return path


def _check_waiting(plan: RunPlan, processes: Dict[str, subprocess.Popen], deadline: float,
                   timed_out: str) -> None:
    """While the launcher waits on the loop: KeyboardInterrupt on a signal, RuntimeError when
    a process exited or deadline [monotonic s] passed (timed_out says what)."""
    if STOP.is_set():
        raise KeyboardInterrupt
    dead = [name for name, process in processes.items() if process.poll() is not None]
    if dead:
        raise RuntimeError(_exited_early(plan, processes, dead))
    if time.monotonic() > deadline:
        raise RuntimeError(timed_out)


def _stop_all(processes: Dict[str, subprocess.Popen]) -> Dict[str, int]:
    """Stop the loop's nodes, then the station, and the recorder last (it records the
    nodes' final reports); their exit codes."""
    later = [{name: processes.pop(name)} for name in (EMULATOR, RECORDER) if name in processes]
    codes = stop_processes(processes).codes
    for group in later:
        codes.update(stop_processes(group).codes)
    return codes


def _report(plan: RunPlan, monitor: 'Monitor', log: LoopLog, codes: Dict[str, int],
            executables: Dict[str, str], ended: str = 'complete') -> dict:
    """The run's metrics and record, written to metrics.json and run.json in --out; ended
    says what ended it ('complete': its planned end)."""
    args = plan.args
    monitor.drain()
    if not log.answered(plan.origin_ns, plan.end_ns):
        raise RuntimeError(f'no state sample of the run got a command (overloaded?); see '
                           f'{plan.logs}')
    metrics = log.metrics(plan.origin_ns, plan.end_ns)
    result = {'metrics': metrics, 'mode': args.mode, 'controller': plan.controller,
              'control_period_s': plan.period_ns * 1e-9,
              'exit_codes': codes, 'executables': executables, 'parameters': plan.overrides,
              'diagnostics': monitor.diagnostics, 'params_files': list(plan.params_files),
              'duplicates': log.duplicates, 'plant': args.plant, 'ended': ended,
              'steps_planned': plan.steps, 'parameter_changes': monitor.parameter_changes}
    result['summary'] = run_summary(plan, result)
    if not plan.lockstep:  # the path started once the loop was closed, not before
        result.update(path_origin_ns=plan.origin_ns, loop_closed_ns=plan.loop_closed_ns)
    stats = os.path.join(args.out, 'station_stats.json')
    if args.plant == 'bridge' and os.path.isfile(stats):
        with open(stats) as stream:
            result['station'] = json.load(stream)
    if plan.record:
        result.update(_analyze_bag(plan.bag, None if args.no_plot else os.path.abspath(
            os.path.join(args.out, 'closed_loop.png'))))
        result['latest'] = _link_latest(args.out, plan.bag)
    with open(os.path.join(args.out, 'metrics.json'), 'w') as stream:
        json.dump(metrics, stream, indent=2, sort_keys=True)
    with open(os.path.join(args.out, 'run.json'), 'w') as stream:
        json.dump(result, stream, indent=2, sort_keys=True)
    return result


def _link_latest(out: str, bag: str) -> Optional[str]:
    """out/latest, a link to the bag just recorded (relative; replaced at once): the path
    the bag tools take for the newest run, on the tenth run too. None when out/latest is
    something else than a link (it is left alone)."""
    link = os.path.join(out, 'latest')
    if os.path.lexists(link) and not os.path.islink(link):
        return None
    temporary = f'{link}.{os.getpid()}'
    os.symlink(os.path.relpath(bag, out), temporary)
    os.replace(temporary, link)
    return os.path.abspath(link)


def _analyze_bag(bag: str, plot: Optional[str]) -> dict:
    """The bag's own metrics and (plot: to that file) plot, as uwr_analyze makes them, or why
    they could not be made."""
    from uwr_bag.analysis import load_loop, loop_metrics, plot_loop
    try:
        record = load_loop(bag)
        result = {'bag': bag, 'bag_metrics': loop_metrics(record),
                  'bag_complete': record.complete, 'bag_messages': record.counts}
        if plot is not None:
            result['plot'] = plot_loop(record, plot, f'{record.controller}: ROS 2 closed loop, '
                                                     f'{record.steps} samples from the bag')
        return result
    except ValueError as error:
        return {'bag': bag, 'bag_error': str(error)}


#: Set by SIGINT and SIGTERM (from the process's start: see early_signals); the run loop
#: checks it (a KeyboardInterrupt raised inside an rclpy call would surface as an unrelated
#: pybind11 error).
STOP = early_signals.STOP
#: Set when run() ended with its DDS participant left for the process's end to take.
PARTICIPANT_KEPT = threading.Event()


def interrupted_at_start() -> int:
    """A signal came while the launcher was still importing: nothing started, say so."""
    print(f'{PROGRAM}: interrupted before any node started', file=sys.stderr)
    return 0


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Entry point of uwr_closed_loop (launch_scripts/closed_loop)."""
    code = _run_and_report(argv)
    if PARTICIPANT_KEPT.is_set():
        end_process_keeping_participant(code)
    return code


def _run_and_report(argv: Optional[Sequence[str]]) -> int:
    args = build_parser().parse_args(argv)
    early_signals.install()
    try:
        if STOP.is_set():
            raise KeyboardInterrupt  # a signal while the launcher was starting
        result = run(args)
    except KeyboardInterrupt:  # SIGINT or SIGTERM before any node started
        print(f'{PROGRAM}: interrupted; nodes stopped', file=sys.stderr)
        return 0
    except RunEnded as ended:  # the nodes were stopped, the bag closed: what ran, and why
        if ended.result is not None:
            _print_result(ended.result)
        if isinstance(ended.cause, KeyboardInterrupt):
            print(f'{PROGRAM}: interrupted; nodes stopped', file=sys.stderr)
            return 0
        print(f'{PROGRAM}: error: {ended.cause}', file=sys.stderr)
        return 2
    except (ValueError, OSError, RuntimeError) as error:
        print(f'{PROGRAM}: error: {error}', file=sys.stderr)
        return 2
    finally:
        STOP.clear()  # for a next in-process run
    if not _print_result(result):
        return 1
    failed: List[str] = [f'{name} exited {code}' for name, code in result['exit_codes'].items()
                         if code != 0]
    if failed:
        print(f'{PROGRAM}: error: {"; ".join(failed)}', file=sys.stderr)
        return 1
    return 0


def _print_result(result: dict) -> bool:
    """Print the bag's path, the metrics (stdout), the summary and the plot's path; False
    when the bag could not be analysed (said on stderr)."""
    if 'bag' in result:
        print(f'{PROGRAM}: bag: {result["bag"]}', file=sys.stderr)
    print(json.dumps(result['metrics'], sort_keys=True))
    sys.stdout.flush()
    complete = result['ended'] == 'complete' and \
        result['metrics']['steps'] >= result['steps_planned']
    print(f'{PROGRAM}: {"summary" if complete else "warning: incomplete run"}: '
          f'{result["summary"]}', file=sys.stderr)
    if 'plot' in result:
        print(f'{PROGRAM}: plot: {result["plot"]}', file=sys.stderr)
    elif 'bag_error' in result:
        print(f'{PROGRAM}: error: the bag could not be analysed: {result["bag_error"]}',
              file=sys.stderr)
        return False
    return True


if __name__ == '__main__':
    sys.exit(main())
