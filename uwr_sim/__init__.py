"""UWR plant model and offline closed loop (pure Python, no rclpy)."""

from uwr_sim.errors import ParameterError, PlantError, StateError
from uwr_sim.parameters import (
    INPUT_LIMIT,
    MOTOR_SPEED_LIMIT,
    NOMINAL_PARAMETERS,
    VehicleParameters,
)
from uwr_sim.plant import (
    PlantState,
    TorqueThruster,
    UWRPlant,
    VelocityThruster,
    make_scenario,
    make_thruster,
)

__all__ = [
    'INPUT_LIMIT', 'MOTOR_SPEED_LIMIT', 'NOMINAL_PARAMETERS', 'ParameterError', 'PlantError',
    'PlantState', 'StateError', 'TorqueThruster', 'UWRPlant', 'VehicleParameters',
    'VelocityThruster', 'make_scenario', 'make_thruster',
]
