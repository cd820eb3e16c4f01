"""uwr_experiment: the UWR closed loop offline (no ROS), with metrics, trace and plot."""

import argparse
import csv
import json
import os
import sys
from typing import Optional, Sequence

from uwr_control.controllers import CONTROLLERS, ControllerSettings
from uwr_control.rnpc import BOUND_VARIANTS
from uwr_control.trajectory import CosinePath
from uwr_sim.cli import add_settings_options, run_cli, settings_from_args
from uwr_sim.closed_loop import (
    TRACE_COLUMNS,
    ExperimentConfig,
    ExperimentResult,
    PlantConfig,
    run_experiment,
)
from uwr_sim.plant import SCENARIOS, THRUSTER_MODELS

__all__ = ['build_parser', 'config_from_args', 'write_trace', 'main']

PROGRAM = 'uwr_experiment'


def build_parser() -> argparse.ArgumentParser:
    """The uwr_experiment argument parser."""
    parser = argparse.ArgumentParser(
        prog=PROGRAM, description='Run the UWR closed loop offline and report its metrics.',
        formatter_class=argparse.ArgumentDefaultsHelpFormatter)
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
    return parser


def config_from_args(args: argparse.Namespace) -> ExperimentConfig:
    """Build the ExperimentConfig the parsed options describe."""
    return ExperimentConfig(plant=settings_from_args(args, PlantConfig),
                            path=settings_from_args(args, CosinePath, 'path_'),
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


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Entry point of uwr_experiment."""
    args = build_parser().parse_args(argv)

    def body() -> int:
        config = config_from_args(args)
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
