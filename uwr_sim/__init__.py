"""UWR plant model and offline closed loop (pure Python, no rclpy)."""

from uwr_sim.errors import PlantError, StateError
from uwr_sim.plant import (
    PlantState,
    TorqueThruster,
    UWRPlant,
    VelocityThruster,
    make_scenario,
    make_thruster,
)

__all__ = [
    'PlantError', 'PlantState', 'StateError', 'TorqueThruster', 'UWRPlant', 'VelocityThruster',
    'make_scenario', 'make_thruster',
]
