"""UWR control laws (RNPC, NPC, sliding mode, PI, NMPC), their registry and reference paths.

Pure Python: no rclpy here (the ROS wrappers are in uwr_control/nodes). The names below are
loaded on first use, so importing one module of the package (a path, the metrics) does not
load every control law.
"""

import importlib

#: Public name -> the module that defines it.
_HOMES = {
    'ControlOutput': 'base', 'CONTROLLERS': 'controllers', 'ControllerSettings': 'controllers',
    'make_controller': 'controllers', 'ConfigError': 'errors', 'ControlError': 'errors',
    'InputError': 'errors', 'NominalModel': 'model', 'UncertaintyBounds': 'model',
    'NPC': 'npc', 'NPCConfig': 'npc', 'PIConfig': 'pi', 'PIController': 'pi', 'RNPC': 'rnpc',
    'RNPCConfig': 'rnpc', 'SlidingMode': 'smc', 'SMCConfig': 'smc', 'CosinePath': 'trajectory',
    'Reference': 'trajectory',
}

__all__ = sorted(_HOMES)


def __getattr__(name: str):
    """The public name from its module, imported now."""
    if name not in _HOMES:
        raise AttributeError(f'module {__name__!r} has no attribute {name!r}')
    return getattr(importlib.import_module(f'{__name__}.{_HOMES[name]}'), name)
