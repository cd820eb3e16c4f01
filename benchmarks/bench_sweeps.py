"""Benchmark: sweeps on a local Dask cluster against the same sweep serial, in the same run.

Figures: the NMPC Monte Carlo's speed-up on the workers (a plant a task), the batch Monte
Carlo's at 100 and 1000 plants (a chunk per worker) and its efficiency (speed-up / workers),
the scheduler's overhead per task (no-op tasks) against the batch task's length, the local
cluster's start and each worker's memory after the sweeps. Every sweep's result is checked
equal to the serial one before its time counts.
Usage: python benchmarks/bench_sweeps.py [--quick] [--json] [--workers N]
"""

import argparse
import hashlib
import io
import json
import os
import platform
import subprocess
import sys
import time
from typing import Tuple

import venv_guard  # noqa: F401 - before the rest: without uwr, one line, not a traceback

# isort: split

from uwr_sim.batch import _METRICS
from uwr_sim.montecarlo import UncertaintyModel, batch_chunks, monte_carlo
from uwr_sim.study import MC_CONTROLLERS
from uwr_sim.sweeps import open_runner

HERE = os.path.dirname(os.path.abspath(__file__))
UNCERTAINTY = UncertaintyModel(time_varying=1)
BATCH_PLANTS = (100, 1000)


def _serial_elsewhere(laws, runs, steps) -> Tuple[float, str]:
    """Seconds and digest of the serial Monte Carlo in a fresh process (no Dask thread beside
    it, as `--serial` runs)."""
    code = ('import sys, time\n'
            f'sys.path.insert(0, {HERE!r})\n'
            'from bench_sweeps import UNCERTAINTY, digest, monte_carlo\n'
            'from uwr_sim.sweeps import SerialRunner\n'
            f'laws, runs, steps = {list(laws)!r}, {runs}, {steps}\n'
            'monte_carlo(laws, 2, 0, UNCERTAINTY, steps=2, runner=SerialRunner())  # imports\n'
            'started = time.perf_counter()\n'
            'report = monte_carlo(laws, runs, 0, UNCERTAINTY, steps=steps, '
            'runner=SerialRunner())\n'
            'print(time.perf_counter() - started, digest(report))\n')
    done = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                          check=True)
    seconds, digested = done.stdout.split()[-2:]
    return float(seconds), digested


def _timed_monte_carlo(laws, runs, steps, runner):
    started = time.perf_counter()
    report = monte_carlo(laws, runs, 0, UNCERTAINTY, steps=steps, runner=runner)
    return time.perf_counter() - started, report


def digest(report: dict) -> str:
    """SHA-256 of every per-run array of a Monte Carlo report (its numbers to the last bit)."""
    hashed = hashlib.sha256()
    for result in report['results']:
        for name in _METRICS:
            hashed.update(getattr(result, name).tobytes())
    return hashed.hexdigest()


def _noop(value):
    return value


def _rss_mib() -> float:
    import psutil
    return psutil.Process().memory_info().rss / 2**20


def _steal_ticks() -> int:
    with open('/proc/stat') as stream:
        fields = stream.readline().split()
    return int(fields[8]) if len(fields) > 8 else 0


def _all_ticks() -> int:
    with open('/proc/stat') as stream:
        return sum(int(field) for field in stream.readline().split()[1:])


def measure(quick: bool = False, workers: int = 2, repeats: int = 0) -> dict:
    """Return the benchmark figures as a dict: each sweep's best of repeats, serial and on the
    workers in turn (the serial ones in a process of their own, without Dask's threads)."""
    nmpc_plants, nmpc_steps = (2 * workers, 100) if quick else (4 * workers, 1000)
    batch_steps = 200 if quick else 2000
    repeats = repeats or (1 if quick else 3)
    cases = {'nmpc': (['nmpc'], nmpc_plants, nmpc_steps),
             **{plants: (MC_CONTROLLERS, plants, batch_steps) for plants in BATCH_PLANTS}}
    steal, ticks = _steal_ticks(), _all_ticks()
    started = time.perf_counter()
    serial, spread = {}, {}
    with open_runner(workers=workers, stream=io.StringIO()) as runner:
        figures = {'workers': runner.workers, 'cluster_start_s': time.perf_counter() - started,
                   'repeats': repeats}
        for _ in range(repeats):
            for key, (laws, plants, steps) in cases.items():
                alone, expected = _serial_elsewhere(laws, plants, steps)
                serial[key] = min(serial.get(key, alone), alone)
                elapsed, report = _timed_monte_carlo(laws, plants, steps, runner)
                if digest(report) != expected:
                    raise RuntimeError(f'the {key} Monte Carlo on the workers differs from '
                                       'serial')
                spread[key] = min(spread.get(key, elapsed), elapsed)
        count = 200 if quick else 1000
        client = runner.client
        started = time.perf_counter()
        client.gather([client.submit(_noop, index, pure=False) for index in range(count)])
        overhead_s = (time.perf_counter() - started) / count * runner.workers
        figures['worker_rss_mib'] = max(client.run(_rss_mib).values())
    figures['steal_fraction'] = (_steal_ticks() - steal) / max(1, _all_ticks() - ticks)
    speedup = {key: serial[key] / spread[key] for key in serial}
    figures['nmpc'] = {'plants': nmpc_plants, 'steps': nmpc_steps, 'serial_s': serial['nmpc'],
                       'workers_s': spread['nmpc'], 'speedup': speedup['nmpc']}
    lanes = [plants * len(MC_CONTROLLERS) for plants in BATCH_PLANTS]
    per_step = [serial[plants] / batch_steps for plants in BATCH_PLANTS]
    per_lane_s = (per_step[1] - per_step[0]) / (lanes[1] - lanes[0])
    figures['batch_step'] = {'fixed_ms': (per_step[0] - per_lane_s * lanes[0]) * 1e3,
                             'per_lane_us': per_lane_s * 1e6}
    figures['batch'] = {}
    for plants in BATCH_PLANTS:
        tasks = len(batch_chunks(plants, len(MC_CONTROLLERS), batch_steps, runner.workers))
        figures['batch'][plants] = {
            'steps': batch_steps, 'tasks': tasks, 'serial_s': serial[plants],
            'workers_s': spread[plants], 'speedup': speedup[plants],
            'efficiency': speedup[plants] / runner.workers}
    shortest_task_s = spread[BATCH_PLANTS[0]]
    figures['overhead'] = {'tasks': count, 'per_task_ms': overhead_s * 1e3,
                           'fraction_of_shortest_batch_task': overhead_s / shortest_task_s}
    figures['python'] = platform.python_version()
    figures['cores'] = len(os.sched_getaffinity(0))
    return figures


def _report(figures: dict) -> str:
    nmpc = figures['nmpc']
    lines = [f'local cluster of {figures["workers"]} workers started in '
             f'{figures["cluster_start_s"]:.2f} s ({figures["cores"]} cores)',
             f'NMPC Monte Carlo, {nmpc["plants"]} plants x {nmpc["steps"]} steps: serial '
             f'{nmpc["serial_s"]:.2f} s, workers {nmpc["workers_s"]:.2f} s, '
             f'{nmpc["speedup"]:.2f}x']
    for plants, batch in figures['batch'].items():
        lines.append(f'batch Monte Carlo, {plants} plants x 5 laws x {batch["steps"]} steps, '
                     f'{batch["tasks"]} task(s): serial {batch["serial_s"]:.2f} s, workers '
                     f'{batch["workers_s"]:.2f} s, {batch["speedup"]:.2f}x, efficiency '
                     f'{batch["efficiency"]:.0%}')
    step = figures['batch_step']
    lines.append(f'a batch step: {step["fixed_ms"]:.2f} ms fixed + {step["per_lane_us"]:.2f} us '
                 'a lane (law x plant), from the two serial runs')
    overhead = figures['overhead']
    lines.append(f'scheduler overhead {overhead["per_task_ms"]:.2f} ms a task '
                 f'({overhead["tasks"]} no-op tasks), '
                 f'{overhead["fraction_of_shortest_batch_task"]:.2%} of the 100-plant batch '
                 'task')
    lines.append(f'largest worker RSS after the sweeps {figures["worker_rss_mib"]:.0f} MiB')
    lines.append(f'best of {figures["repeats"]}; CPU steal during the run '
                 f'{figures["steal_fraction"]:.1%}')
    return '\n'.join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--quick', action='store_true', help='fewer plants and steps')
    parser.add_argument('--json', action='store_true', help='print the figures as JSON')
    parser.add_argument('--workers', type=int, default=2, help='local worker processes')
    parser.add_argument('--repeat', type=int, default=0, metavar='N',
                        help='best of N of each sweep (default 3, quick 1)')
    args = parser.parse_args()
    figures = measure(args.quick, args.workers, args.repeat)
    print(json.dumps(figures, sort_keys=True) if args.json else _report(figures))


if __name__ == '__main__':
    main()
