"""Monte Carlo robustness and parameter sweeps over many plants, on the batch path.

The uncertainty model (UncertaintyModel): M, C_D and both C_T drawn uniformly from their
ranges, independently per run; optionally time-varying like eq. (29) around the draw
(M + 35/85 M sin(|xdot| t), C_D + 15/25 C_D sin(|xdot| t), C_T + 0.0005 cos t); optionally a
constant current force uniform in [-current_max, current_max] N; optionally sensor noise.
"""

import csv
from dataclasses import dataclass, replace
import os
from typing import Dict, List, Optional, Sequence, Tuple

import numpy as np

from uwr_control.controllers import BATCH_CONTROLLERS, ControllerSettings
from uwr_control.model import NominalModel
from uwr_control.trajectory import CosinePath, Path
from uwr_msgs_json.parameters import check_ranges, setting
from uwr_sim.batch import BatchResult, PlantBatch, RunNoise, run_batches, summary
from uwr_sim.closed_loop import PlantConfig, run_closed_loop
from uwr_sim.sweeps import SerialRunner, SweepRunner

__all__ = ['UncertaintyModel', 'draw', 'monte_carlo', 'regions', 'sweep', 'parse_sweep',
           'write_sweep', 'batch_chunks']

MASS_WAVE = 35.0 / 85.0  # eq. (29)'s relative amplitudes
DRAG_WAVE = 15.0 / 25.0
THRUST_WAVE = 0.0005
#: The fewest steps a batch task is cut for: 20x the scheduler's overhead a task (~5 ms)
#: over a batch step's fixed ~0.7 ms, so the overhead stays under 5 % (both measured by
#: benchmarks/bench_sweeps.py).
MIN_TASK_STEPS = 160
#: The fewest lanes (laws x plants) a batch is cut for: about where the lanes' cost a step
#: passes the step's fixed cost (0.6 ms / 0.66 us, benchmarks/bench_sweeps.py).
MIN_SPLIT_LANES = 1000


@dataclass(frozen=True)
class UncertaintyModel:
    """The Monte Carlo draw (SI units; uniform ranges, independent per run)."""

    mass_min: float = setting(50.0, 'lowest mass M [kg]', 1e-3, 1e6)
    mass_max: float = setting(120.0, 'highest mass M [kg]', 1e-3, 1e6)
    drag_min: float = setting(10.0, 'lowest drag C_D [N s^2/m^2]', 0.0, 1e6)
    drag_max: float = setting(40.0, 'highest drag C_D [N s^2/m^2]', 0.0, 1e6)
    thrust_forward_min: float = setting(0.00117, 'lowest forward C_T', 1e-9, 1.0)
    thrust_forward_max: float = setting(0.00217, 'highest forward C_T', 1e-9, 1.0)
    thrust_backward_min: float = setting(0.00243, 'lowest backward C_T', 1e-9, 1.0)
    thrust_backward_max: float = setting(0.00343, 'highest backward C_T', 1e-9, 1.0)
    time_varying: int = setting(0, '1: vary M, C_D, C_T in time like eq. (29) around each '
                                'draw', 0, 1)
    current_max: float = setting(0.0, 'current force |F_c| up to this [N]', 0.0, 1e4)
    noise_std_x: float = setting(0.0, 'position noise std [m]', 0.0, 1.0)
    noise_std_xdot: float = setting(0.0, 'velocity noise std [m/s]', 0.0, 10.0)

    def __post_init__(self) -> None:
        """Refuse values out of range and empty ranges."""
        check_ranges(self, ValueError)
        for low in ('mass', 'drag', 'thrust_forward', 'thrust_backward'):
            if getattr(self, low + '_min') > getattr(self, low + '_max'):
                raise ValueError(f'{low}_min must be <= {low}_max')


def draw(model: UncertaintyModel, runs: int, seed: int,
         plant: PlantConfig = PlantConfig()) -> PlantBatch:
    """runs plants drawn from model with numpy's generator seeded by seed."""
    if runs < 1:
        raise ValueError(f'--monte-carlo needs at least 1 run, got {runs}')
    rng = np.random.default_rng(seed)

    def uniform(low, high):
        return rng.uniform(low, high, runs)
    mass = uniform(model.mass_min, model.mass_max)
    drag = uniform(model.drag_min, model.drag_max)
    forward = uniform(model.thrust_forward_min, model.thrust_forward_max)
    backward = uniform(model.thrust_backward_min, model.thrust_backward_max)
    current = uniform(-model.current_max, model.current_max) if model.current_max else \
        np.zeros(runs)
    varying = 1.0 if model.time_varying else 0.0
    if plant.thruster_model != 'velocity':
        raise ValueError('the batch path models the velocity thruster (eq. 3) only')
    return PlantBatch(mass, drag, forward, backward, MASS_WAVE * mass * varying,
                      DRAG_WAVE * drag * varying, np.full(runs, THRUST_WAVE * varying),
                      current, thruster_tau=plant.thruster_tau, substeps=plant.substeps)


def _scalar_task(batch: PlantBatch, settings: ControllerSettings, model: NominalModel,
                 path: Path, steps: int, period_ns: int) -> BatchResult:
    """A task of controllers without a batch form (nmpc): the scalar loop run by run."""
    import time

    from uwr_control.controllers import make_controller
    from uwr_sim.plant import UWRPlant, make_thruster
    from uwr_sim.sensors import SensorNoise
    metrics = {name: np.zeros(batch.runs) for name in (
        'rms_error_m', 'max_abs_error_m', 'control_total_variation', 'saturated_fraction')}
    failed = np.zeros(batch.runs, dtype=bool)
    started = time.perf_counter()
    for run in range(batch.runs):
        plant = UWRPlant(batch.scenario(run), make_thruster('velocity', batch.thruster_tau),
                         batch.substeps)
        try:
            result = run_closed_loop(plant, SensorNoise(), make_controller(settings, model),
                                     path, steps, period_ns)
        except ValueError:
            failed[run] = True
            continue
        for name in metrics:
            metrics[name][run] = result.metrics[name]
    nan = np.where(failed, np.nan, 1.0)
    return BatchResult(settings.controller, *(metrics[name] * nan for name in metrics), failed,
                       steps, time.perf_counter() - started)


def _batch_task(batch: PlantBatch, first_run: int, settings: Sequence[ControllerSettings],
                model: NominalModel, path: Path, steps: int, period_ns: int,
                noise: Sequence[float]) -> List[BatchResult]:
    """A task of the batch path: every settings over runs first_run on of the draws."""
    std_x, std_xdot, seed = noise
    streams = (RunNoise(std_x, std_xdot, int(seed), first_run, batch.runs)
               if std_x or std_xdot else None)
    return run_batches(batch, settings, model, path, steps, period_ns, streams)


def batch_chunks(runs: int, laws: int, steps: int, workers: int) -> List[Tuple[int, int]]:
    """(start, stop) of each batch task: one per worker, unless there is too little to cut.

    A batch step costs a fixed ~0.6 ms of numpy calls plus ~0.66 us a lane (a law on a
    plant), and every task pays the fixed part: a chunk per worker is the widest batch each
    can run, and below MIN_SPLIT_LANES the lanes a cut would share out cost less than the fixed
    part. A task of fewer than MIN_TASK_STEPS steps is too short against the scheduler's ~5 ms
    a task. The results do not depend on the chunks (RunNoise, and numpy's arithmetic per
    element).
    """
    worth_cutting = steps >= MIN_TASK_STEPS and runs * laws >= MIN_SPLIT_LANES
    tasks = max(1, min(workers, runs)) if worth_cutting else 1
    size, longer = divmod(runs, tasks)  # the first `longer` tasks take one plant more
    starts = [index * size + min(index, longer) for index in range(tasks + 1)]
    return list(zip(starts, starts[1:]))


def monte_carlo(controllers: Sequence[str], runs: int, seed: int,
                uncertainty: UncertaintyModel = UncertaintyModel(),
                settings: ControllerSettings = ControllerSettings(),
                plant: PlantConfig = PlantConfig(), model: NominalModel = NominalModel(),
                path: Path = CosinePath(), steps: int = 2000,
                period_ns: int = 10_000_000, runner: Optional[SweepRunner] = None) -> dict:
    """Every controller on the same runs drawn plants; summary rows, regions, raw results."""
    batch = draw(uncertainty, runs, seed, plant)
    chosen = [replace(settings, controller=name) for name in controllers]
    results = _run_all(batch, chosen, uncertainty, seed, model, path, steps, period_ns,
                       runner)
    steps_per_s = {r.controller: runs * steps / r.wall_time_s for r in results}
    return {'runs': runs, 'seed': seed, 'summary': summary(results),
            'regions': regions(batch, results), 'steps_per_s': steps_per_s,
            'results': results, 'batch': batch}


def _run_all(batch: PlantBatch, settings: Sequence[ControllerSettings],
             uncertainty: UncertaintyModel, seed: int, model: NominalModel, path: Path,
             steps: int, period_ns: int, runner: Optional[SweepRunner]) -> List[BatchResult]:
    """Each settings on the batch, in order: the batch controllers in one pass per chunk of
    the draws (run i's noise from the stream (seed + 1, i)), the others (nmpc) a plant a
    task; the tasks run where runner says."""
    runner = runner or SerialRunner()
    batched = [chosen for chosen in settings if chosen.controller in BATCH_CONTROLLERS]
    scalar = [chosen for chosen in settings if chosen.controller not in BATCH_CONTROLLERS]
    noise = (uncertainty.noise_std_x, uncertainty.noise_std_xdot, seed + 1)
    chunks = (batch_chunks(batch.runs, len(batched), steps, runner.workers) if batched
              else [])
    passes = runner.map(_batch_task, [(batch.part(start, stop), start, batched, model, path,
                                       steps, period_ns, noise) for start, stop in chunks],
                        'batch Monte Carlo')
    joined = iter([BatchResult.joined([chunk[index] for chunk in passes])
                   for index in range(len(batched))])
    plants = runner.map(_scalar_task, [(batch.part(run, run + 1), chosen, model, path, steps,
                                        period_ns) for chosen in scalar
                                       for run in range(batch.runs)], 'scalar Monte Carlo')
    by_law = iter([BatchResult.joined(plants[index * batch.runs:(index + 1) * batch.runs])
                   for index in range(len(scalar))])
    return [next(joined) if chosen.controller in BATCH_CONTROLLERS else next(by_law)
            for chosen in settings]


def regions(batch: PlantBatch, results: List[BatchResult]) -> List[dict]:
    """Median RMS per controller in each (mass tercile, thrust ratio half) of the draws.

    The thrust ratio is the drawn forward C_T over the nominal 0.00167: below 1 the thruster
    is weaker than the controllers assume.
    """
    mass_cuts = np.percentile(batch.mass, [100 / 3, 200 / 3])
    mass_bin = np.digitize(batch.mass, mass_cuts)
    weak = batch.thrust_forward < 0.00167
    rows = []
    for m, m_label in enumerate(('light', 'medium', 'heavy')):
        for flag, t_label in ((True, 'weak thrust'), (False, 'strong thrust')):
            chosen = (mass_bin == m) & (weak == flag)
            if not chosen.any():
                continue
            medians = {r.controller: float(np.nanmedian(r.rms_error_m[chosen]))
                       for r in results}
            rows.append({'mass': m_label, 'thrust': t_label, 'runs': int(chosen.sum()),
                         'median_rms_m': medians, 'best': min(medians, key=medians.get)})
    return rows


def parse_sweep(items: Sequence[str]) -> Dict[str, List[float]]:
    """['h=0.5,1', 's_lim=1e-4,1e-3'] -> {'h': [0.5, 1.0], 's_lim': [1e-4, 1e-3]}."""
    grid: Dict[str, List[float]] = {}
    names = set(ControllerSettings.names())
    for item in items:
        name, sep, values = item.partition('=')
        if not sep or name not in names:
            raise ValueError(f'--sweep {item}: expected NAME=V1,V2,... with NAME a controller '
                             'setting')
        try:
            grid[name] = [float(value) for value in values.split(',') if value]
        except ValueError:
            raise ValueError(f'--sweep {item}: values must be numbers') from None
        if not grid[name]:
            raise ValueError(f'--sweep {item}: no values')
    if not 1 <= len(grid) <= 2:
        raise ValueError('--sweep takes one or two settings')
    return grid


def sweep(grid: Dict[str, List[float]], controller: str, runs: int, seed: int,
          uncertainty: UncertaintyModel = UncertaintyModel(),
          settings: ControllerSettings = ControllerSettings(),
          plant: PlantConfig = PlantConfig(), model: NominalModel = NominalModel(),
          path: Path = CosinePath(), steps: int = 2000,
          period_ns: int = 10_000_000, runner: Optional[SweepRunner] = None) -> List[dict]:
    """Median / p95 RMS and failures of controller for every grid point, same draws."""
    batch = draw(uncertainty, runs, seed, plant)
    names = list(grid)
    points = [[]]
    for name in names:
        points = [point + [value] for point in points for value in grid[name]]
    changes = [dict(zip(names, point)) for point in points]
    chosen = [replace(settings, controller=controller, **{
        k: (int(v) if isinstance(getattr(settings, k), int) else v) for k, v in change.items()})
        for change in changes]
    rows = []
    for change, result in zip(changes, _run_all(batch, chosen, uncertainty, seed, model, path,
                                                 steps, period_ns, runner)):
        ok = result.rms_error_m[~result.failed]
        rows.append({**change, 'median_rms_m': float(np.median(ok)) if len(ok) else None,
                     'p95_rms_m': float(np.percentile(ok, 95)) if len(ok) else None,
                     'failures': int(result.failed.sum()), 'runs': runs})
    return rows


def write_sweep(rows: List[dict], grid: Dict[str, List[float]], folder: str,
                title: str) -> List[str]:
    """sweep.csv and a heat map sweep.png (median RMS [mm]) in folder; returns the paths."""
    os.makedirs(folder, exist_ok=True)
    names = list(grid)
    table = os.path.join(folder, 'sweep.csv')
    with open(table, 'w', newline='') as stream:
        writer = csv.writer(stream)
        writer.writerow([*names, 'median_rms_m', 'p95_rms_m', 'failures', 'runs'])
        for row in rows:
            writer.writerow([*(row[name] for name in names), row['median_rms_m'],
                             row['p95_rms_m'], row['failures'], row['runs']])
    from uwr_msgs_json.dependencies import pyplot
    plt = pyplot()
    xs = grid[names[0]]
    ys = grid[names[1]] if len(names) == 2 else [0.0]
    image = np.full((len(ys), len(xs)), np.nan)
    for row in rows:
        i = ys.index(row[names[1]]) if len(names) == 2 else 0
        value = row['median_rms_m']
        image[i, xs.index(row[names[0]])] = np.nan if value is None else 1000.0 * value
    figure, axes = plt.subplots(figsize=(1.2 * len(xs) + 3, 0.9 * len(ys) + 2.5))
    shown = axes.imshow(image, cmap='viridis_r', aspect='auto', origin='lower')
    axes.set_xticks(range(len(xs)), [f'{x:g}' for x in xs])
    axes.set_yticks(range(len(ys)), [f'{y:g}' for y in ys] if len(names) == 2 else [''])
    axes.set_xlabel(names[0])
    if len(names) == 2:
        axes.set_ylabel(names[1])
    middle = np.nanmean(image) if np.isfinite(image).any() else 0.0
    for i in range(len(ys)):
        for j in range(len(xs)):
            text = 'fail' if np.isnan(image[i, j]) else f'{image[i, j]:.2f}'
            light_cell = np.isnan(image[i, j]) or image[i, j] < middle  # yellow end
            axes.text(j, i, text, ha='center', va='center', fontsize=8,
                      color='black' if light_cell else 'white')
    figure.colorbar(shown, label='median RMS tracking error [mm]')
    axes.set_title(title)
    figure.tight_layout()
    picture = os.path.join(folder, 'sweep.png')
    figure.savefig(picture, dpi=110)
    plt.close(figure)
    return [table, picture]

