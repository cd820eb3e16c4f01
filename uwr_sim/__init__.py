"""The simulated UWR: plant model, the plant side of the loop, offline closed loop, sweeps, the
station emulator; its ROS nodes in uwr_sim/nodes, the launcher in uwr_sim/launch.

Only nodes/ and launch/ import rclpy. The names below are loaded on first use.
"""

import importlib

#: Public name -> the module that defines it.
_HOMES = {
    'PlantError': 'errors', 'StateError': 'errors', 'PlantState': 'plant',
    'TorqueThruster': 'plant', 'UWRPlant': 'plant', 'VelocityThruster': 'plant',
    'make_scenario': 'plant', 'make_thruster': 'plant',
}

__all__ = sorted(_HOMES)


def __getattr__(name: str):
    """The public name from its module, imported now."""
    if name not in _HOMES:
        raise AttributeError(f'module {__name__!r} has no attribute {name!r}')
    return getattr(importlib.import_module(f'{__name__}.{_HOMES[name]}'), name)
