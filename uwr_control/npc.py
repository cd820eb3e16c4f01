"""Nonlinear predictive control (NPC), eq. (4)-(13): Taylor prediction over interval h."""

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from uwr_control.base import ControlOutput, check_inputs, g_hat_batch, saturate, saturate_batch
from uwr_control.errors import ConfigError
from uwr_control.model import NominalModel
from uwr_control.trajectory import Reference
from uwr_msgs_json.parameters import require_finite, require_positive

__all__ = ['NPCConfig', 'PredictiveCommand', 'predictive_command', 'predictive_command_batch',
           'NPC', 'NPCBatch']


@dataclass(frozen=True)
class NPCConfig:
    """Prediction interval h [s] and control weight lam of the cost J of eq. (8)."""

    h: float = 1.0
    lam: float = 0.0  # (rad^2/s^2)^-2 * m^2; 0 gives eq. (13)

    def __post_init__(self) -> None:
        """Reject h <= 0 and lam < 0."""
        require_positive('h', self.h, ConfigError)
        if require_finite('lam', self.lam, ConfigError) < 0.0:
            raise ConfigError(f'lam must be >= 0, got {self.lam!r}')


class PredictiveCommand(NamedTuple):
    """The NPC part u_c and the supervisory part u_s of a command, before saturation."""

    u_c: float
    u_s: float
    g_hat: float


def predictive_command(bracket: float, supervisory_acceleration: float, h: float, lam: float,
                       model: NominalModel) -> PredictiveCommand:
    """Turn the NPC bracket e + h edot + h^2/2 (f_hat - xddot_d) and a supervisory term into u.

    The direction of thrust (hence g_hat) is that of the total demanded acceleration with
    lam = 0; with lam > 0 the NPC gain of eq. (10) replaces 2 / (h^2 g_hat).
    """
    half_h2 = 0.5 * h * h
    acceleration = supervisory_acceleration - bracket / half_h2
    g_hat = model.g_hat(acceleration)
    if lam == 0.0:
        u_c = -bracket / (half_h2 * g_hat)
    else:
        scaled = half_h2 * g_hat
        u_c = -scaled / (scaled * scaled + lam) * bracket
    return PredictiveCommand(u_c, supervisory_acceleration / g_hat, g_hat)


def predictive_command_batch(bracket: np.ndarray, supervisory_acceleration, h: float,
                             lam: float, model: NominalModel) -> tuple:
    """predictive_command over arrays of runs: (u_c, u_s)."""
    half_h2 = 0.5 * h * h
    acceleration = supervisory_acceleration - bracket / half_h2
    g = g_hat_batch(model, acceleration)
    if lam == 0.0:
        u_c = -bracket / (half_h2 * g)
    else:
        scaled = half_h2 * g
        u_c = -scaled / (scaled * scaled + lam) * bracket
    return u_c, supervisory_acceleration / g


class NPC:
    """Eq. (13): u = -(1/g_hat) [(2/h^2) e + (2/h) edot + f_hat - xddot_d], saturated."""

    name = 'npc'

    def __init__(self, config: NPCConfig = NPCConfig(),
                 model: NominalModel = NominalModel()) -> None:
        """Build the controller from its config and the nominal model."""
        self.config = config
        self.model = model
        self._h = config.h
        self._half_h2 = 0.5 * config.h ** 2

    def reset(self) -> None:
        """NPC has no internal state."""

    def compute(self, t: float, x: float, xdot: float, reference: Reference) -> ControlOutput:
        """Return the NPC command for the sample (t, x, xdot) and its reference."""
        check_inputs(t, x, xdot, reference)
        e = x - reference[0]
        edot = xdot - reference[1]
        bracket = e + self._h * edot + self._half_h2 * (self.model.f_hat(xdot) - reference[2])
        part = predictive_command(bracket, 0.0, self._h, self.config.lam, self.model)
        u, omega_ref, saturated = saturate(part.u_c, self.model.input_limit)
        return ControlOutput(omega_ref, u, part.u_c, 0.0, 0.0, 0.0, saturated)

    def batch_law(self, runs: int) -> 'NPCBatch':
        """This controller over arrays of runs."""
        return NPCBatch(self)


class NPCBatch:
    """NPC.compute over arrays of runs, with its arithmetic."""

    def __init__(self, scalar: NPC) -> None:
        """Take the scalar controller's settings and model."""
        self.h, self.lam, self.model = scalar.config.h, scalar.config.lam, scalar.model

    def compute(self, t: float, x, xdot, reference) -> tuple:
        """(u, Omega_ref, saturated) of every run."""
        x_d, xdot_d, xddot_d = reference
        e, edot = x - x_d, xdot - xdot_d
        f_hat = -self.model.drag_per_mass * xdot * np.abs(xdot)
        h = self.h
        bracket = e + h * edot + 0.5 * h ** 2 * (f_hat - xddot_d)
        u_c, _ = predictive_command_batch(bracket, 0.0, h, self.lam, self.model)
        return saturate_batch(u_c, self.model.input_limit)
