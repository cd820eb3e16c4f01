"""What a run is, worked out before anything starts: the command line, the params files, the
nodes and their parameters."""

import argparse
import dataclasses
import os
import time
from typing import Dict, List, Optional, Tuple

from uwr_control.controllers import CONTROLLERS
from uwr_control.trajectory import PATHS, CosinePath, Path, SweepSettings, make_path
from uwr_msgs_json import contract
from uwr_msgs_json.cli import HelpFormatter
from uwr_msgs_json.contract import MODES
from uwr_msgs_json.ros.environment import config_file, discovery_environment
from uwr_msgs_json.station import KeyFileError, create_key_file
from uwr_msgs_json.time_base import period_nanoseconds, whole_steps
from uwr_sim.node_set import (
    BRIDGE,
    CONTROLLER,
    PLANTS,
    RECORDER,
    SIM,
    TRAJECTORY,
    check_namespace,
    loop_nodes,
    loop_parameters,
    node_fqn,
)
from uwr_sim.plant_config import PlantConfig

__all__ = ['PROGRAM', 'MONITOR', 'NODES', 'EMULATOR', 'DONE_DIAGNOSTIC', 'SIM_DIAGNOSTIC',
           'default_params_file', 'build_parser', 'RunPlan', 'plan_run']


PROGRAM = 'uwr_closed_loop'
#: The monitor's node name: in lockstep, the sim's start_gate.
MONITOR = 'uwr_closed_loop_monitor'
NODES = (SIM, TRAJECTORY, CONTROLLER)
EMULATOR = 'uwr_station_emulator'
SIM_DIAGNOSTIC = contract.DIAGNOSTIC_NAMES[SIM]
#: The diagnostic of the plant that says when its run is done, by --plant.
DONE_DIAGNOSTIC = {'sim': SIM_DIAGNOSTIC, 'bridge': contract.DIAGNOSTIC_NAMES[BRIDGE]}


def default_params_file() -> str:
    """config/uwr.yaml of the source tree, else of the installed package share."""
    try:
        return config_file('uwr.yaml')
    except ValueError as error:
        raise ValueError(f'{error}: source install/setup.bash, or give --params') from None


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
