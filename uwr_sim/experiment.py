"""uwr_experiment: the UWR closed loop offline (no ROS), with metrics, trace and plot."""

import argparse
import csv
import json
import os
import sys
from typing import Optional, Sequence

from uwr_control.controllers import BATCH_CONTROLLERS, CONTROLLERS, ControllerSettings
from uwr_control.rnpc import BOUND_VARIANTS
from uwr_control.trajectory import PATHS, CosinePath, SweepSettings, make_path
from uwr_msgs_json.cli import HelpFormatter, add_settings_options, run_cli, settings_from_args
from uwr_msgs_json.contract import TRACE_COLUMNS
from uwr_msgs_json.time_base import period_nanoseconds
from uwr_sim.closed_loop import ExperimentConfig, ExperimentResult, PlantConfig, run_experiment
from uwr_sim.montecarlo import UncertaintyModel
from uwr_sim.plant import SCENARIOS, THRUSTER_MODELS
from uwr_sim.sweeps import add_runner_arguments, runner_from_args

__all__ = ['build_parser', 'config_from_args', 'write_trace', 'main']

PROGRAM = 'uwr_experiment'


def build_parser() -> argparse.ArgumentParser:
    """The uwr_experiment argument parser."""
    parser = argparse.ArgumentParser(
        prog=PROGRAM, description='Run the UWR closed loop offline and report its metrics.',
        formatter_class=HelpFormatter)
    parser.add_argument('--duration', type=float, default=20.0,
                        help='simulated time [s]; a whole number of control periods')
    parser.add_argument('--control-period', type=float, default=0.01,
                        help='controller sampling period [s]')
    parser.add_argument('--json', action='store_true', help='print the metrics as JSON')
    parser.add_argument('--trace', metavar='FILE.csv',
                        help='write one CSV row per control step')
    parser.add_argument('--plot', metavar='FILE.png',
                        help='plot position, error and command to a PNG')
    add_settings_options(parser, ControllerSettings, choices={
        'controller': CONTROLLERS, 'bound': BOUND_VARIANTS})
    add_settings_options(parser, PlantConfig, choices={
        'scenario': SCENARIOS, 'thruster_model': THRUSTER_MODELS})
    add_settings_options(parser, CosinePath, prefix='path_')
    add_settings_options(parser, SweepSettings, choices={'path': PATHS})  # as the node's
    robustness = parser.add_argument_group('Monte Carlo and sweeps (the batch path)')
    robustness.add_argument('--monte-carlo', type=int, metavar='N',
                            help='run N plants drawn from the uncertainty model (mc_ options) '
                            'for every controller of --mc-controllers')
    robustness.add_argument('--seed', type=int, default=0, help='seed of the draws')
    robustness.add_argument('--mc-controllers', default=','.join(BATCH_CONTROLLERS),
                            help='comma-separated controllers (nmpc runs the scalar loop, '
                            'milliseconds a step)')
    robustness.add_argument('--sweep', nargs='+', metavar='NAME=V1,V2',
                            help='robustness map over one or two controller settings for '
                            '--controller, each point over the same --monte-carlo draws')
    robustness.add_argument('--sweep-out', default='results/sweep',
                            help='folder for sweep.csv and sweep.png')
    add_settings_options(parser, UncertaintyModel, prefix='mc_')
    add_runner_arguments(parser)
    return parser


def config_from_args(args: argparse.Namespace) -> ExperimentConfig:
    """Build the ExperimentConfig the parsed options describe."""
    return ExperimentConfig(plant=settings_from_args(args, PlantConfig),
                            path=make_path(settings_from_args(args, CosinePath, 'path_'),
                                           settings_from_args(args, SweepSettings)),
                            controller=settings_from_args(args, ControllerSettings),
                            duration=args.duration, control_period=args.control_period)


def write_trace(result: ExperimentResult, path: str) -> None:
    """Write the trace as CSV (TRACE_COLUMNS header), replacing path only when complete."""
    partial = path + '.partial'
    with open(partial, 'w', newline='') as stream:
        writer = csv.writer(stream)
        writer.writerow(TRACE_COLUMNS)
        for row in result.rows():
            writer.writerow([repr(value) if isinstance(value, float) else int(value)
                             for value in row])
    os.replace(partial, path)


def _check_writable(path: Optional[str], option: str) -> None:
    if path is None:
        return
    folder = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(folder):
        raise OSError(f'{option}: folder {folder} does not exist')


def _robustness(args: argparse.Namespace, config: ExperimentConfig) -> int:
    from uwr_sim import montecarlo
    uncertainty = settings_from_args(args, UncertaintyModel, 'mc_')
    runs = args.monte_carlo or 100
    common = dict(uncertainty=uncertainty, settings=config.controller, plant=config.plant,
                  model=config.model, path=config.path, steps=config.steps,
                  period_ns=period_nanoseconds(config.control_period))
    if args.sweep:
        grid = montecarlo.parse_sweep(args.sweep)
        with runner_from_args(args) as runner:
            rows = montecarlo.sweep(grid, config.controller.controller, runs, args.seed,
                                    runner=runner, **common)
        files = montecarlo.write_sweep(rows, grid, args.sweep_out,
                                       f'{config.controller.controller}: median RMS over '
                                       f'{runs} drawn plants')
        print(json.dumps({'sweep': rows, 'files': files}, sort_keys=True) if args.json
              else '\n'.join([f'{row}' for row in rows] + [f'wrote {", ".join(files)}']))
        return 0
    controllers = [name for name in args.mc_controllers.split(',') if name]
    unknown = sorted(set(controllers) - set(CONTROLLERS))
    if unknown:
        raise ValueError(f'--mc-controllers: unknown {", ".join(unknown)}')
    with runner_from_args(args) as runner:
        report = montecarlo.monte_carlo(controllers, runs, args.seed, runner=runner, **common)
    if args.json:
        print(json.dumps({key: report[key] for key in ('runs', 'seed', 'summary', 'regions',
                                                       'steps_per_s')}, sort_keys=True))
        return 0
    print(f'{runs} plants (seed {args.seed}); median / p95 / worst')
    for row in report['summary']:
        rms, peak = row['rms_error_m'], row['max_abs_error_m']
        tv, sat = row['control_total_variation'], row['saturated_fraction']
        if rms is None:
            print(f'{row["controller"]:8s} every run failed')
            continue
        print(f'{row["controller"]:8s} RMS {rms["median"] * 1e3:.3f} / {rms["p95"] * 1e3:.3f} /'
              f' {rms["worst"] * 1e3:.3f} mm, max |e| {peak["median"] * 1e3:.3f} / '
              f'{peak["worst"] * 1e3:.3f} mm, TV {tv["median"]:.0f} rad/s, saturated '
              f'{sat["median"]:.1%}, failures {row["failures"]}')
    for region in report['regions']:
        print(f'{region["mass"]:6s} {region["thrust"]:13s} ({region["runs"]} runs): best '
              f'{region["best"]}; ' + ', '.join(f'{name} {value * 1e3:.2f} mm' for name, value
                                                in region['median_rms_m'].items()))
    return 0


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Entry point of uwr_experiment."""
    args = build_parser().parse_args(argv)

    def body() -> int:
        config = config_from_args(args)
        if args.sweep or args.monte_carlo:
            return _robustness(args, config)
        _check_writable(args.trace, '--trace')
        _check_writable(args.plot, '--plot')
        result = run_experiment(config)
        if args.trace:
            write_trace(result, args.trace)
        if args.plot:
            from uwr_sim.plots import plot_runs
            plot_runs([(config.controller.controller, result.trace)], args.plot,
                      f'{config.controller.controller} on the {config.plant.scenario} plant')
        if args.json:
            print(json.dumps(result.metrics, sort_keys=True))
        else:
            metrics = result.metrics
            print(f'{config.controller.controller} / {config.plant.scenario}: '
                  f'rms {metrics["rms_error_m"] * 1000:.3f} mm, '
                  f'max {metrics["max_abs_error_m"] * 1000:.3f} mm, '
                  f'TV {metrics["control_total_variation"]:.1f} rad/s, '
                  f'saturated {metrics["saturated_fraction"]:.1%}, '
                  f'{metrics["steps"]} steps in {result.wall_time:.3f} s')
        return 0

    return run_cli(PROGRAM, body)


if __name__ == '__main__':
    sys.exit(main())
