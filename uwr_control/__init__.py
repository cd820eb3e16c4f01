"""UWR controllers (RNPC, NPC, sliding mode, PI) and reference paths (pure Python, no rclpy)."""

from uwr_control.base import ControlOutput
from uwr_control.controllers import CONTROLLERS, ControllerSettings, make_controller
from uwr_control.errors import ConfigError, ControlError, InputError
from uwr_control.model import NominalModel, UncertaintyBounds
from uwr_control.npc import NPC, NPCConfig
from uwr_control.pi import PIConfig, PIController
from uwr_control.rnpc import RNPC, RNPCConfig
from uwr_control.smc import SlidingMode, SMCConfig
from uwr_control.trajectory import CosinePath, Reference

__all__ = [
    'CONTROLLERS', 'ConfigError', 'ControlError', 'ControlOutput', 'ControllerSettings',
    'CosinePath', 'InputError', 'NPC', 'NPCConfig', 'NominalModel', 'PIConfig', 'PIController',
    'RNPC', 'RNPCConfig', 'Reference', 'SMCConfig', 'SlidingMode', 'UncertaintyBounds',
    'make_controller',
]
