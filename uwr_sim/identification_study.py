"""Identification in simulation: a run's measured samples, and a Monte Carlo of the
identification error against the sensor-noise level (the README's table and plot)."""

from dataclasses import dataclass, replace
from typing import Dict, List, Optional, Sequence, Tuple

import numpy as np

from uwr_bag.metadata import QosProfile
from uwr_bag.writer import BagWriter, WriterOptions
from uwr_control.controllers import ControllerSettings, make_controller
from uwr_control.identification import IdentifySettings, LoopSamples, identify
from uwr_control.metrics import tracking_metrics
from uwr_control.model import NominalModel
from uwr_control.trajectory import CosinePath, Path, SweepSettings, make_path
from uwr_msgs_json import cdr, contract
from uwr_msgs_json.time_base import period_nanoseconds
from uwr_sim.closed_loop import PlantConfig, make_plant, run_closed_loop
from uwr_sim.sensors import SensorNoise
from uwr_sim.sweeps import SerialRunner, SweepRunner

__all__ = ['recorded_run', 'plant_ratios', 'simulated_samples', 'write_samples_bag',
           'NOISE_LEVELS', 'draw_plant', 'NoiseRow', 'noise_monte_carlo', 'noise_table',
           'plot_noise']

#: (std of x [m], of xdot [m/s], of Omega [rad/s]) of the Monte Carlo: none to 2 mm, 1 cm/s
#: and 2 rad/s.
NOISE_LEVELS = ((0.0, 0.0, 0.0), (1e-4, 5e-4, 0.2), (5e-4, 2e-3, 0.5), (1e-3, 5e-3, 1.0),
                (2e-3, 1e-2, 2.0))
_TRUTH_NAMES = ('g_forward', 'g_backward', 'drag_per_mass', 'thruster_tau')


class _MeasuringSensor(SensorNoise):
    """SensorNoise that keeps what it measured (the trace keeps the true state)."""

    def __init__(self, std_x: float, std_xdot: float, seed: int, std_omega: float) -> None:
        super().__init__(std_x, std_xdot, seed, std_omega)
        self.measured: List[Tuple[float, float]] = []

    def measure(self, x: float, xdot: float) -> Tuple[float, float]:
        sample = super().measure(x, xdot)
        self.measured.append(sample)
        return sample


def recorded_run(plant: PlantConfig, path: Path, duration: float, controller,
                  control_period: float) -> Tuple[LoopSamples, dict]:
    """An offline run as uwr_closed_loop records it: the samples a bag keeps (measured x,
    xdot and Omega; the command answering each sample) and the metrics of the recorded
    error (measured x against x_d), as the launcher computes them from its bag."""
    sensor = _MeasuringSensor(plant.noise_std_x, plant.noise_std_xdot, plant.noise_seed,
                              plant.noise_std_omega)
    period_ns = period_nanoseconds(control_period)
    result = run_closed_loop(make_plant(plant), sensor, controller, path,
                             round(duration / control_period), period_ns)
    measured = np.array(sensor.measured)
    trace = result.trace
    omega = np.array([sensor.measure_omega(value) for value in trace['omega']])
    samples = LoopSamples(np.array(trace['t']), measured[:, 0], measured[:, 1], omega,
                          np.array(trace['omega_ref']), source='simulated')
    metrics = tracking_metrics((samples.x - np.array(trace['x_d'])).tolist(),
                               trace['omega_ref'], trace['saturated'])
    return samples, metrics


def simulated_samples(plant: PlantConfig, path: Path = CosinePath(), duration: float = 20.0,
                      controller: ControllerSettings = ControllerSettings(),
                      model: NominalModel = NominalModel(),
                      control_period: float = 0.01) -> LoopSamples:
    """The samples a recorder would keep of an offline run (measured x, xdot; Omega; the
    command answering each sample): what uwr_identify reads from a bag."""
    return recorded_run(plant, path, duration, make_controller(controller, model),
                         control_period)[0]


def write_samples_bag(path: str, samples: LoopSamples, edit=None) -> str:
    """Write samples as a recorder would: the states, thruster states and commands, a
    message each per sample (what uwr_identify reads). edit(topic, step, values) returns the
    values to encode, bytes to write as they are, or None to leave the message out (the
    tests' corrupted bags)."""
    encoders = ((contract.STATE, lambda k: (samples.x[k], samples.xdot[k]), cdr.encode_state),
                (contract.THRUSTER_STATE, lambda k: (samples.omega[k],),
                 cdr.encode_thruster_state),
                (contract.COMMAND, lambda k: (samples.omega_ref[k],), cdr.encode_command))
    writer = BagWriter(str(path), WriterOptions())
    for spec, _, _ in encoders:
        writer.add_topic(spec.name, spec.type_name, [QosProfile(depth=spec.qos.depth)])
    log_ns = 1_000_000_000
    for step, t in enumerate(samples.t):
        stamp = round(t * 1e9)
        for spec, values, encode in encoders:
            chosen = values(step) if edit is None else edit(spec.name, step, values(step))
            if chosen is not None:
                log_ns += 1000
                writer.write(spec.name, log_ns, chosen if isinstance(chosen, bytes)
                             else encode(stamp, *chosen))
    writer.close()
    return str(path)


def draw_plant(generator: np.random.Generator) -> PlantConfig:
    """A constant plant drawn around the paper's: M 40-120 kg, C_D 7-35, C_T +-30 %,
    T_v 0.02-0.1 s."""
    return PlantConfig(scenario='constant', mass_kg=float(generator.uniform(40.0, 120.0)),
                       drag_coefficient=float(generator.uniform(7.0, 35.0)),
                       thrust_forward=float(0.00167 * generator.uniform(0.7, 1.3)),
                       thrust_backward=float(0.00293 * generator.uniform(0.7, 1.3)),
                       thruster_tau=float(generator.uniform(0.02, 0.1)))


def plant_ratios(plant: PlantConfig) -> Dict[str, float]:
    """g_f, g_b, d = C_D/M and T_v of a constant plant: what identification estimates."""
    return {'g_forward': plant.thrust_forward / plant.mass_kg,
            'g_backward': plant.thrust_backward / plant.mass_kg,
            'drag_per_mass': plant.drag_coefficient / plant.mass_kg,
            'thruster_tau': plant.thruster_tau}


@dataclass(frozen=True)
class NoiseRow:
    """One noise level's errors: median and p95 of |relative error| [%] and the share of
    95 % intervals holding the truth, per ratio."""

    std_x: float
    std_xdot: float
    std_omega: float
    runs: int
    median_error: Dict[str, float]
    p95_error: Dict[str, float]
    coverage: Dict[str, float]


def _identify_task(plant, std: Tuple[float, float, float], seed: int, index: int, path: Path,
                   duration: float) -> Tuple[Dict[str, float], Dict[str, bool]]:
    """One plant at one noise level: |relative error| [%] and whether the 95 % CI holds it."""
    noisy = replace(plant, noise_std_x=std[0], noise_std_xdot=std[1], noise_std_omega=std[2],
                    noise_seed=seed + index)
    result = identify([simulated_samples(noisy, path, duration)], IdentifySettings(
        window=0.0, seed=index))
    estimates = {**result.ratios, 'thruster_tau': result.thruster_tau}
    errors, covered = {}, {}
    for name, truth in plant_ratios(plant).items():
        estimate = estimates[name]
        errors[name] = abs(estimate.value / truth - 1.0) * 100.0
        low, high = estimate.ci95
        covered[name] = bool(low <= truth <= high)
    return errors, covered


def noise_monte_carlo(levels: Sequence[Tuple[float, float, float]] = NOISE_LEVELS,
                      runs: int = 20,
                      seed: int = 0, path_name: str = 'excitation',
                      duration: float = 20.0,
                      runner: Optional[SweepRunner] = None) -> List[NoiseRow]:
    """Identify `runs` drawn plants per noise level (the same plants at every level), each
    from a duration-long RNPC run on the path; the errors against the truth. A plant at a
    level is a task, run where runner says (serial by default)."""
    generator = np.random.default_rng(seed)
    plants = [draw_plant(generator) for _ in range(runs)]
    path = make_path(CosinePath(), SweepSettings(path_name))
    tasks = [(plant, tuple(level), seed, index, path, duration)
             for level in levels for index, plant in enumerate(plants)]
    answers = iter((runner or SerialRunner()).map(_identify_task, tasks,
                                                  'identification Monte Carlo'))
    rows = []
    for std_x, std_xdot, std_omega in levels:
        level = [next(answers) for _ in plants]
        errors = {name: [errors[name] for errors, _ in level] for name in _TRUTH_NAMES}
        covered = {name: sum(held[name] for _, held in level) for name in _TRUTH_NAMES}
        rows.append(NoiseRow(std_x, std_xdot, std_omega, runs,
                             {n: float(np.median(e)) for n, e in errors.items()},
                             {n: float(np.percentile(e, 95)) for n, e in errors.items()},
                             {n: covered[n] / runs for n in _TRUTH_NAMES}))
    return rows


def noise_table(rows: Sequence[NoiseRow]) -> str:
    """The Monte Carlo as a markdown table."""
    lines = ['| noise x [mm] | xdot [mm/s] | Omega [rad/s] | runs | g_f median / p95 [%] | '
             'g_b [%] | d [%] | T_v [%] | in 95 % CI (g_f, g_b, d, T_v) |',
             '|---:|---:|---:|---:|---:|---:|---:|---:|---|']
    for row in rows:
        cells = [f'{row.median_error[n]:.2g} / {row.p95_error[n]:.2g}' for n in _TRUTH_NAMES]
        coverage = ', '.join(f'{row.coverage[n]:.0%}' for n in _TRUTH_NAMES) \
            if row.std_xdot else '- (exact to the quadrature: intervals of width ~0)'
        lines.append(f'| {row.std_x * 1e3:g} | {row.std_xdot * 1e3:g} | {row.std_omega:g} | '
                     f'{row.runs} | ' + ' | '.join(cells) + f' | {coverage} |')
    return '\n'.join(lines)


def plot_noise(rows: Sequence[NoiseRow], path: str) -> str:
    """Median and p95 identification error against the velocity-noise level."""
    from uwr_msgs_json.dependencies import pyplot
    plt = pyplot()
    figure, axes = plt.subplots(figsize=(7, 4))
    noisy = [row for row in rows if row.std_xdot > 0]
    levels = [row.std_xdot * 1e3 for row in noisy]
    for name, label in zip(_TRUTH_NAMES, ('$g_f$', '$g_b$', '$d = C_D/M$', '$T_v$')):
        line, = axes.loglog(levels, [row.median_error[name] for row in noisy], 'o-',
                            label=f'{label} median')
        axes.loglog(levels, [row.p95_error[name] for row in noisy], 's--',
                    color=line.get_color(), alpha=0.6, label=f'{label} p95')
    axes.set_xlabel('velocity noise std [mm/s] (position and encoder noise: table)')
    axes.set_ylabel('|relative error| [%]')
    axes.set_title(f'uwr_identify on {noisy[0].runs if noisy else 0} drawn plants '
                   '(excitation path, 20 s)')
    axes.grid(True, which='both', alpha=0.3)
    axes.legend(fontsize=8, ncol=2)
    figure.tight_layout()
    figure.savefig(path, dpi=110)
    plt.close(figure)
    return path
