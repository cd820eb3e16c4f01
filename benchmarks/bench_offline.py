"""Benchmark: microseconds per control step of each controller and offline closed-loop speed.

Each figure is printed next to a baseline measured in the same run (a no-op method call with
the controller's signature; for the batch Monte Carlo, the scalar closed loop), since
absolute times on a shared 2-core machine are noisy. NMPC is timed over fewer calls (its
solve takes milliseconds) from states along the path, warm-started as in a run.
Usage: python benchmarks/bench_offline.py [--quick] [--json]
"""

import argparse
import json
import platform
import time
import timeit

import venv_guard  # noqa: F401 - before the rest: without uwr, one line, not a traceback

# isort: split

from uwr_control.controllers import CONTROLLERS, ControllerSettings, make_controller
from uwr_control.trajectory import CosinePath, Reference
from uwr_sim.batch import run_batch
from uwr_sim.closed_loop import ExperimentConfig, PlantConfig, run_experiment
from uwr_sim.montecarlo import UncertaintyModel, draw


class _NoOp:
    def compute(self, t, x, xdot, reference):
        return None


def _per_call_us(function, calls: int, repeats: int) -> float:
    return min(timeit.repeat(function, number=calls, repeat=repeats)) / calls * 1e6


def measure(quick: bool = False) -> dict:
    """Return the benchmark figures as a dict."""
    calls, repeats = (20_000, 3) if quick else (200_000, 7)
    reference = Reference(0.1, 0.05, 0.02)
    noop = _NoOp()
    baseline = _per_call_us(lambda: noop.compute(1.0, 0.11, 0.04, reference), calls, repeats)
    controllers = {}
    path = CosinePath()
    for name in CONTROLLERS:
        controller = make_controller(ControllerSettings(controller=name))
        clock = [0.0]

        def step(controller=controller, clock=clock):
            clock[0] += 0.01
            controller.compute(clock[0], 0.11, 0.04, reference)

        def step_along_path(controller=controller, clock=clock):
            clock[0] += 0.01
            sample = path.sample(clock[0])
            controller.compute(clock[0], sample.x_d + 0.001, sample.xdot_d, sample)

        count = (20 if quick else 300) if name == 'nmpc' else calls
        cost = (_per_call_us(step_along_path, count, 1) if name == 'nmpc'
                else _per_call_us(step, count, repeats))
        controllers[name] = {'us_per_step': cost, 'ratio_to_call': cost / baseline}
    nmpc_over_rnpc = controllers['nmpc']['us_per_step'] / controllers['rnpc']['us_per_step']
    config = ExperimentConfig(plant=PlantConfig(scenario='paper', substeps=10))
    runs = []
    for _ in range(2 if quick else 5):
        started = time.perf_counter()
        result = run_experiment(config)
        runs.append(time.perf_counter() - started)
    wall = min(runs)
    batch_runs = 1000 if quick else 10_000
    plants = draw(UncertaintyModel(time_varying=1), batch_runs, 0)
    started = time.perf_counter()
    run_batch(plants, ControllerSettings(), steps=200)
    batch_wall = time.perf_counter() - started
    batch_rate = batch_runs * 200 / batch_wall
    scalar_rate = result.metrics['steps'] / wall
    return {
        'machine': f'{platform.machine()} {platform.python_implementation()} '
                   f'{platform.python_version()}',
        'baseline_noop_call_us': baseline,
        'controllers': controllers,
        'closed_loop_20s_100hz_10_substeps_s': wall,
        'closed_loop_steps_per_s': scalar_rate,
        'nmpc_over_rnpc': nmpc_over_rnpc,
        'batch': {'runs': batch_runs, 'steps': 200, 'controller': 'rnpc',
                  'plants': 'time-varying draws', 'steps_per_s': batch_rate,
                  'ratio_to_scalar_loop': batch_rate / scalar_rate},
    }


def main() -> None:
    """Print the figures as a table (or JSON)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--quick', action='store_true', help='fewer repetitions (CI)')
    parser.add_argument('--json', action='store_true', help='print JSON')
    args = parser.parse_args()
    figures = measure(args.quick)
    if args.json:
        print(json.dumps(figures, indent=2, sort_keys=True))
        return
    print(f'machine: {figures["machine"]}')
    print(f'baseline: no-op call {figures["baseline_noop_call_us"]:.3f} us')
    print('| controller | us per step | x no-op call |')
    print('|---|---:|---:|')
    for name, row in figures['controllers'].items():
        print(f'| {name} | {row["us_per_step"]:.2f} | {row["ratio_to_call"]:.1f} |')
    print(f'closed loop, RNPC, eq. 29, 20 s at 100 Hz, 10 RK4 sub-steps: '
          f'{figures["closed_loop_20s_100hz_10_substeps_s"]:.3f} s '
          f'({figures["closed_loop_steps_per_s"]:.0f} steps/s)')
    print(f'NMPC solve / RNPC step: {figures["nmpc_over_rnpc"]:.0f}x')
    batch = figures['batch']
    print(f'batch Monte Carlo, {batch["runs"]} runs x {batch["steps"]} steps: '
          f'{batch["steps_per_s"]:.0f} control steps/s '
          f'({batch["ratio_to_scalar_loop"]:.0f}x the scalar loop)')


if __name__ == '__main__':
    main()
