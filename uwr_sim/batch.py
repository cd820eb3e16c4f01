"""Many closed loops at once: the plant and the controllers vectorized with numpy over runs.

Each run has its own VaryingScenario (constant draws are the ones with zero waves); the
arithmetic is that of the scalar code (`UWRPlant.advance`, each controller's batch law beside
its `compute`, `tracking_metrics`) applied to arrays, so a test proves the batch equal to
`run_closed_loop` run by run. Metrics are accumulated step by step: memory stays
O(runs). A run that diverges is marked failed and frozen.
"""

from dataclasses import dataclass, field, replace
import math
from typing import Dict, List, Optional, Sequence

import numpy as np

from uwr_control.controllers import BATCH_CONTROLLERS, ControllerSettings, make_controller
from uwr_control.model import NominalModel
from uwr_control.trajectory import CosinePath, Path
from uwr_msgs_json.parameters import MOTOR_SPEED_LIMIT
from uwr_msgs_json.time_base import sample_time
from uwr_sim.plant import VaryingScenario

__all__ = ['PlantBatch', 'BatchResult', 'RunNoise', 'run_batch', 'run_batches']


#: PlantBatch's per-run arrays, in VaryingScenario's order.
_DRAWN = ('mass', 'drag', 'thrust_forward', 'thrust_backward', 'mass_wave', 'drag_wave',
          'thrust_wave', 'current_force')

#: BatchResult's per-run arrays, in its order.
_METRICS = ('rms_error_m', 'max_abs_error_m', 'control_total_variation', 'saturated_fraction',
            'failed')


@dataclass(frozen=True)
class PlantBatch:
    """Per-run plant parameters (arrays of one length) and the shared plant options."""

    mass: np.ndarray
    drag: np.ndarray
    thrust_forward: np.ndarray
    thrust_backward: np.ndarray
    mass_wave: np.ndarray
    drag_wave: np.ndarray
    thrust_wave: np.ndarray
    current_force: np.ndarray
    thruster_tau: float = 0.05  # s (velocity thruster, eq. 3); 0: ideal
    substeps: int = 10

    @property
    def runs(self) -> int:
        """Number of runs."""
        return len(self.mass)

    def scenario(self, run: int) -> VaryingScenario:
        """The scalar scenario of one run."""
        return VaryingScenario(*(float(getattr(self, name)[run]) for name in _DRAWN))

    def repeated(self, times: int) -> 'PlantBatch':
        """This batch's runs times over, in order (run r of copy c is run c * runs + r)."""
        return replace(self, **{name: np.tile(getattr(self, name), times)
                                for name in _DRAWN})

    def part(self, start: int, stop: int) -> 'PlantBatch':
        """Runs start to stop - 1 of this batch."""
        return replace(self, **{name: getattr(self, name)[start:stop] for name in _DRAWN})

    @classmethod
    def of(cls, scenarios: Sequence[VaryingScenario], **options) -> 'PlantBatch':
        """A batch from scalar scenarios."""
        return cls(**{name: np.array([getattr(s, name) for s in scenarios], dtype=float)
                      for name in _DRAWN}, **options)


@dataclass
class BatchResult:
    """Per-run metrics (arrays over runs) of one controller."""

    controller: str
    rms_error_m: np.ndarray
    max_abs_error_m: np.ndarray
    control_total_variation: np.ndarray
    saturated_fraction: np.ndarray
    failed: np.ndarray
    steps: int
    wall_time_s: float = 0.0
    extra: Dict[str, float] = field(default_factory=dict)

    @classmethod
    def joined(cls, parts: Sequence['BatchResult']) -> 'BatchResult':
        """One result of consecutive parts of a batch run by the same controller."""
        first = parts[0]
        return cls(first.controller, *(np.concatenate([getattr(p, name) for p in parts])
                                       for name in _METRICS), first.steps,
                   sum(p.wall_time_s for p in parts))

    def metrics(self, run: int) -> dict:
        """The metrics dict of one run (the keys of uwr_experiment --json)."""
        return {'rms_error_m': float(self.rms_error_m[run]),
                'max_abs_error_m': float(self.max_abs_error_m[run]),
                'control_total_variation': float(self.control_total_variation[run]),
                'saturated_fraction': float(self.saturated_fraction[run]),
                'steps': self.steps}


class RunNoise:
    """Sensor noise with a stream of its own per run: run i's noise depends on (seed, i) only.

    So a run's noise is the same whichever runs share its batch or its task (runs first_run to
    first_run + runs - 1 here); every controller of a pass sees the same noise on the same
    run. Drawn BLOCK steps at a time: memory stays O(runs).
    """

    BLOCK = 256

    def __init__(self, std_x: float, std_xdot: float, seed: int, first_run: int = 0,
                 runs: int = 0) -> None:
        self.std = np.array([std_x, std_xdot])
        self.generators = [np.random.default_rng([seed, first_run + run])
                           for run in range(runs)]
        self._block = np.empty((0, 2, runs))
        self._first_step = 0

    def at(self, step: int):
        """(x noise, xdot noise) of every run at step (steps are asked for in order)."""
        index = step - self._first_step
        if index >= len(self._block):
            draws = [g.standard_normal((self.BLOCK, 2)) for g in self.generators]
            self._block = (np.stack(draws, axis=-1) if draws
                           else np.empty((self.BLOCK, 2, 0))) * self.std[None, :, None]
            self._first_step, index = step, 0
        return self._block[index, 0], self._block[index, 1]


class _Plant:
    """UWRPlant.advance over arrays."""

    def __init__(self, batch: PlantBatch) -> None:
        self.b = batch
        n = batch.runs
        self.x, self.v, self.w = np.zeros(n), np.zeros(n), np.zeros(n)
        self.t = 0.0
        self._scratch = [np.empty(n) for _ in range(4)]
        self._forward = batch.thrust_forward >= 0.0  # reused as the direction mask

    def _accel(self, t: float, v, w, cos_t: float):
        # In place, in the scalar code's order of operations (so the result is the same):
        # ((ct w |w| + F_c) - ((C_D + C_Dw wave) v) |v|) / (M + Mw wave)
        b = self.b
        speed, wave, drag, thrust_wave = self._scratch
        out = np.empty_like(v)
        np.abs(v, out=speed)
        np.multiply(speed, t, out=wave)
        np.sin(wave, out=wave)
        np.multiply(b.drag_wave, wave, out=drag)
        drag += b.drag
        drag *= v
        drag *= speed
        np.multiply(b.thrust_wave, cos_t, out=thrust_wave)
        np.greater_equal(w, 0.0, out=self._forward)
        np.copyto(out, b.thrust_backward)
        np.copyto(out, b.thrust_forward, where=self._forward)
        out += thrust_wave
        out *= w
        np.abs(w, out=speed)
        out *= speed
        out += b.current_force
        out -= drag
        np.multiply(b.mass_wave, wave, out=wave)
        wave += b.mass
        out /= wave
        return out

    def thrust(self):
        b = self.b
        ct = (np.where(self.w >= 0.0, b.thrust_forward, b.thrust_backward)
              + b.thrust_wave * math.cos(self.t))
        return ct * self.w * np.abs(self.w)

    def advance(self, omega_ref, duration: float) -> None:
        omega_ref = np.clip(omega_ref, -MOTOR_SPEED_LIMIT, MOTOR_SPEED_LIMIT)
        n = self.b.substeps
        dt = duration / n
        half, sixth = 0.5 * dt, dt / 6.0
        tau = self.b.thruster_tau
        x, v, w = self.x, self.v, self.w
        if tau == 0.0:
            w = omega_ref
        for i in range(n):
            t0 = self.t + i * dt
            c0, c1, c2 = math.cos(t0), math.cos(t0 + half), math.cos(t0 + dt)
            if tau == 0.0:
                a1 = self._accel(t0, v, w, c0)
                v2 = v + half * a1
                a2 = self._accel(t0 + half, v2, w, c1)
                v3 = v + half * a2
                a3 = self._accel(t0 + half, v3, w, c1)
                v4 = v + dt * a3
                a4 = self._accel(t0 + dt, v4, w, c2)
            else:
                a1 = self._accel(t0, v, w, c0)
                r1 = (omega_ref - w) / tau
                v2 = v + half * a1
                w2 = w + half * r1
                a2 = self._accel(t0 + half, v2, w2, c1)
                r2 = (omega_ref - w2) / tau
                v3 = v + half * a2
                w3 = w + half * r2
                a3 = self._accel(t0 + half, v3, w3, c1)
                r3 = (omega_ref - w3) / tau
                v4 = v + dt * a3
                w4 = w + dt * r3
                a4 = self._accel(t0 + dt, v4, w4, c2)
                r4 = (omega_ref - w4) / tau
                w = w + sixth * (r1 + 2.0 * (r2 + r3) + r4)
            x = x + sixth * (v + 2.0 * (v2 + v3) + v4)
            v = v + sixth * (a1 + 2.0 * (a2 + a3) + a4)
        self.t += duration
        self.x, self.v, self.w = x, v, w


def run_batch(batch: PlantBatch, settings: ControllerSettings,
              model: NominalModel = NominalModel(), path: Optional[Path] = None,
              steps: int = 2000, period_ns: int = 10_000_000,
              noise: Optional[RunNoise] = None) -> BatchResult:
    """Run every plant of batch against the controller settings name; per-run metrics."""
    return run_batches(batch, [settings], model, path, steps, period_ns, noise)[0]


def run_batches(batch: PlantBatch, settings: Sequence[ControllerSettings],
                model: NominalModel = NominalModel(), path: Optional[Path] = None,
                steps: int = 2000, period_ns: int = 10_000_000,
                noise: Optional[RunNoise] = None) -> List[BatchResult]:
    """run_batch of each settings on the same plants (and the same noise), in one pass.

    The plant is integrated over the runs of every settings at once: numpy's cost per call
    is paid once a step, not once per controller (1.8x faster for 5 x 1000 runs, 4x for
    5 x 60), and each run's arithmetic is unchanged. Each result's wall_time_s is an equal
    share of the pass's (so its runs x steps / wall_time_s is the pass's rate).
    """
    import time
    if not settings:
        return []
    for chosen in settings:
        if chosen.controller not in BATCH_CONTROLLERS:
            raise ValueError(f'the batch path runs {", ".join(BATCH_CONTROLLERS)}, not '
                             f'{chosen.controller!r}')
    if noise is not None and len(noise.generators) != batch.runs:
        raise ValueError(f'{batch.runs} runs need as many noise streams, got '
                         f'{len(noise.generators)}')
    path = path or CosinePath()
    runs = batch.runs
    plant = _Plant(batch.repeated(len(settings)))
    laws = [make_controller(chosen, model).batch_law(runs) for chosen in settings]
    parts = [slice(index * runs, (index + 1) * runs) for index in range(len(settings))]
    totals = _Totals(runs * len(settings))
    started = time.perf_counter()
    with np.errstate(over='ignore', invalid='ignore'):  # divergence is caught below
        _loop(plant, laws, noise, parts, path, steps, period_ns, period_ns * 1e-9, totals)
    share = (time.perf_counter() - started) / len(settings)
    return [totals.result(chosen.controller, part, steps, share)
            for chosen, part in zip(settings, parts)]


class _Totals:
    """The metrics accumulated step by step over every run of a pass."""

    def __init__(self, runs: int) -> None:
        self.square_sum = np.zeros(runs)
        self.max_error = np.zeros(runs)
        self.variation = np.zeros(runs)
        self.saturated_count = np.zeros(runs)
        self.failed = np.zeros(runs, dtype=bool)

    def result(self, controller: str, runs: slice, steps: int, wall: float) -> BatchResult:
        """The BatchResult of the runs of one controller."""
        failed = self.failed[runs].copy()
        nan = np.where(failed, np.nan, 1.0)
        return BatchResult(controller, np.sqrt(self.square_sum[runs] / steps) * nan,
                           self.max_error[runs] * nan, self.variation[runs] * nan,
                           self.saturated_count[runs] / steps * nan, failed, steps, wall)


def _loop(plant, laws, noise, parts, path, steps, period_ns, period, totals) -> None:
    noisy = noise is not None and bool(noise.std.any())
    omega_ref = np.empty(len(totals.failed))
    saturated = np.empty(len(totals.failed))
    previous = None
    for step in range(steps):
        t = sample_time(step, period_ns)
        reference = path.sample(t)
        x_noise, xdot_noise = noise.at(step) if noisy else (0.0, 0.0)
        for law, part in zip(laws, parts):
            x, xdot = plant.x[part], plant.v[part]
            if noisy:
                x, xdot = x + x_noise, xdot + xdot_noise
            _, omega_ref[part], saturated[part] = law.compute(t, x, xdot, reference)
        error = plant.x - reference[0]
        totals.square_sum += error * error
        np.maximum(totals.max_error, np.abs(error), out=totals.max_error)
        if previous is not None:
            totals.variation += np.abs(omega_ref - previous)
        previous = omega_ref.copy()
        totals.saturated_count += saturated
        plant.advance(omega_ref, period)
        bad = ~(np.isfinite(plant.x) & np.isfinite(plant.v) & np.isfinite(plant.w))
        if bad.any():
            totals.failed |= bad
            for array in (plant.x, plant.v, plant.w):
                array[bad] = 0.0


def summary(results: List[BatchResult]) -> List[dict]:
    """Median, p95 and worst of each metric per controller, and the failures."""
    rows = []
    for result in results:
        row = {'controller': result.controller, 'runs': len(result.failed),
               'failures': int(result.failed.sum())}
        for name in ('rms_error_m', 'max_abs_error_m', 'control_total_variation',
                     'saturated_fraction'):
            values = getattr(result, name)[~result.failed]
            row[name] = ({'median': float(np.median(values)),
                          'p95': float(np.percentile(values, 95)), 'worst': float(values.max())}
                         if len(values) else None)
        rows.append(row)
    return rows
