"""The offline closed loop: plant, reference path and controller stepped at the control period.

The ROS nodes run the same pieces (`make_plant`, `CosinePath`, `make_controller`) and the same
timing (`sample_time`), so a lockstep ROS run reproduces this loop step for step.
"""

from dataclasses import dataclass, field
import time as _time
from typing import Dict, List, Optional

from uwr_control.controllers import ControllerSettings, make_controller
from uwr_control.metrics import tracking_metrics
from uwr_control.model import NominalModel
from uwr_control.trajectory import CosinePath, Path
from uwr_msgs_json.contract import TRACE_COLUMNS
from uwr_msgs_json.time_base import period_nanoseconds, sample_time, whole_steps
from uwr_sim.plant import UWRPlant
from uwr_sim.plant_config import PlantConfig, make_plant, make_sensor
from uwr_sim.sensors import SensorNoise

__all__ = ['PlantConfig', 'ExperimentConfig', 'ExperimentResult', 'make_plant', 'make_sensor',
           'run_experiment', 'run_closed_loop']


@dataclass(frozen=True)
class ExperimentConfig:
    """A complete offline run: plant, path (cosine or excitation), controller, duration and
    control period."""

    plant: PlantConfig = PlantConfig()
    path: Path = CosinePath()
    controller: ControllerSettings = ControllerSettings()
    model: NominalModel = NominalModel()
    duration: float = 20.0  # s
    control_period: float = 0.01  # s

    @property
    def steps(self) -> int:
        """Number of control steps: duration / control_period, which must be whole."""
        return whole_steps(self.duration, self.control_period)


@dataclass
class ExperimentResult:
    """The trace (one row a control step, TRACE_COLUMNS) and the metrics of a run."""

    config: Optional[ExperimentConfig]
    trace: Dict[str, List[float]] = field(default_factory=dict)
    metrics: dict = field(default_factory=dict)
    wall_time: float = 0.0

    def rows(self):
        """Yield the trace row by row, in TRACE_COLUMNS order."""
        return zip(*(self.trace[name] for name in TRACE_COLUMNS))


def run_experiment(config: ExperimentConfig) -> ExperimentResult:
    """Run the closed loop offline and return its trace and metrics."""
    plant = make_plant(config.plant)
    sensor = make_sensor(config.plant)
    controller = make_controller(config.controller, config.model)
    result = run_closed_loop(plant, sensor, controller, config.path, config.steps,
                             period_nanoseconds(config.control_period))
    result.config = config
    return result


def run_closed_loop(plant: UWRPlant, sensor: SensorNoise, controller, path: Path,
                    steps: int, period_ns: int) -> ExperimentResult:
    """The closed loop on given plant, sensor and controller objects (result.config None)."""
    period = period_ns * 1e-9
    columns = {name: [] for name in TRACE_COLUMNS}
    append = [columns[name].append for name in TRACE_COLUMNS]
    errors = []
    started = _time.perf_counter()
    for step in range(steps):
        t = sample_time(step, period_ns)
        true_x, true_xdot, omega = plant.state
        x, xdot = sensor.measure(true_x, true_xdot)
        reference = path.sample(t)
        output = controller.compute(t, x, xdot, reference)
        row = (t, true_x, true_xdot, omega, plant.thrust_force(), reference[0], reference[1],
               reference[2], output.omega_ref, output.u, output.u_c, output.u_s, output.s,
               output.bound, output.saturated)
        for add, value in zip(append, row):
            add(value)
        errors.append(true_x - reference[0])
        plant.advance(output.omega_ref, period)
    wall_time = _time.perf_counter() - started
    metrics = tracking_metrics(errors, columns['omega_ref'], columns['saturated'])
    return ExperimentResult(None, columns, metrics, wall_time)
