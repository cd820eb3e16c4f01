"""The simulated plant's settings and the plant and sensor they build (no control law here).

The sim node, the station emulator and the offline loop build their plant from these, so the
plant's processes never load the controllers.
"""

from dataclasses import dataclass

from uwr_msgs_json.errors import ParameterError
from uwr_msgs_json.parameters import (
    MOTOR_SPEED_LIMIT,
    VehicleParameters,
    check_ranges,
    setting,
)
from uwr_sim.plant import (
    SCENARIOS,
    THRUSTER_MODELS,
    PlantState,
    UWRPlant,
    make_scenario,
    make_thruster,
)
from uwr_sim.sensors import SensorNoise

__all__ = ['PlantConfig', 'make_plant', 'make_sensor']


@dataclass(frozen=True)
class PlantConfig:
    """Everything that defines the simulated plant, flat, in SI units."""

    scenario: str = setting('paper', 'plant parameters: nominal | paper (eq. 29) | constant')
    thruster_model: str = setting('velocity', 'thruster: velocity (eq. 3) | torque (eq. 2)')
    thruster_tau: float = setting(0.05, 'T_v of eq. (3a) [s]; 0 is an ideal servo', 0.0, 10.0)
    thruster_alpha: float = setting(0.1, 'alpha of eq. (2a) [1/rad]', 1e-9, 1e3)
    substeps: int = setting(10, 'RK4 steps per control period', 1, 10_000)
    initial_x: float = setting(0.0, 'initial position x [m]', -100.0, 100.0)
    initial_xdot: float = setting(0.0, 'initial velocity xdot [m/s]', -10.0, 10.0)
    initial_omega: float = setting(0.0, 'initial motor speed Omega [rad/s]',
                                   -MOTOR_SPEED_LIMIT, MOTOR_SPEED_LIMIT)
    mass_kg: float = setting(70.0, 'total mass M [kg] (scenario constant)', 1e-3, 1e6)
    drag_coefficient: float = setting(14.0, 'drag C_D [N s^2/m^2] (scenario constant)',
                                      0.0, 1e6)
    thrust_forward: float = setting(0.00167, 'C_T forward [N/(rad/s)^2] (scenario constant)',
                                    1e-9, 1.0)
    thrust_backward: float = setting(0.00293, 'C_T backward [N/(rad/s)^2] '
                                     '(scenario constant)', 1e-9, 1.0)
    noise_std_x: float = setting(0.0, 'std of the position measurement noise [m]', 0.0, 1.0)
    noise_std_xdot: float = setting(0.0, 'std of the velocity measurement noise [m/s]',
                                    0.0, 1.0)
    noise_std_omega: float = setting(0.0, 'std of the motor speed measurement noise (the '
                                     'encoder, on /uwr/thruster/state) [rad/s]', 0.0, 100.0)
    noise_seed: int = setting(0, 'seed of the measurement noise', 0, 2 ** 31 - 1)

    def __post_init__(self) -> None:
        """Reject unknown names and values outside their ranges."""
        check_ranges(self)
        if self.scenario not in SCENARIOS:
            raise ParameterError(f'scenario must be one of {", ".join(SCENARIOS)}, '
                                 f'got {self.scenario!r}')
        if self.thruster_model not in THRUSTER_MODELS:
            raise ParameterError(f'thruster_model must be one of '
                                 f'{", ".join(THRUSTER_MODELS)}, got {self.thruster_model!r}')

    @property
    def vehicle(self) -> VehicleParameters:
        """The constant vehicle parameters (used by scenario constant)."""
        return VehicleParameters(self.mass_kg, self.drag_coefficient, self.thrust_forward,
                                 self.thrust_backward)

    @property
    def initial_state(self) -> PlantState:
        """The initial state."""
        return PlantState(self.initial_x, self.initial_xdot, self.initial_omega)


def make_plant(config: PlantConfig, start_time: float = 0.0) -> UWRPlant:
    """Build the plant a PlantConfig describes."""
    return UWRPlant(make_scenario(config.scenario, config.vehicle),
                    make_thruster(config.thruster_model, config.thruster_tau,
                                  config.thruster_alpha),
                    config.substeps, config.initial_state, start_time)


def make_sensor(config: PlantConfig) -> SensorNoise:
    """Build the measurement model a PlantConfig describes."""
    return SensorNoise(config.noise_std_x, config.noise_std_xdot, config.noise_seed,
                       config.noise_std_omega)
