"""Robust nonlinear predictive control (RNPC): NPC plus supervisory control, eq. (16)-(28)."""

from dataclasses import dataclass, field

import numpy as np

from uwr_control.base import ControlOutput, check_inputs, saturate, saturate_batch
from uwr_control.errors import ConfigError
from uwr_control.lyapunov import npc_lyapunov_matrix
from uwr_control.model import NominalModel, UncertaintyBounds
from uwr_control.npc import NPCConfig, predictive_command, predictive_command_batch
from uwr_control.trajectory import Reference
from uwr_msgs_json.parameters import require_positive

__all__ = ['BOUND_VARIANTS', 'RNPCConfig', 'RNPC', 'RNPCBatch']

#: paper: (1 - 1/beta) as eq. (24) prints it; rigorous: (beta - 1), the true bound on
#: |1 - g_hat/g| for 1/beta <= g_hat/g <= beta, under which the Lyapunov argument holds.
BOUND_VARIANTS = ('paper', 'rigorous')


@dataclass(frozen=True)
class RNPCConfig:
    """RNPC settings: NPC part, boundary layer s_lim, Lyapunov weight Q, bounds and variant."""

    npc: NPCConfig = NPCConfig()
    s_lim: float = 1e-4  # boundary layer of s = e^T P b, b = [0, 1]^T (units of P*m/s)
    q: tuple = ((1.0, 0.0), (0.0, 1.0))
    bounds: UncertaintyBounds = field(default_factory=UncertaintyBounds.from_ranges)
    bound: str = 'paper'

    def __post_init__(self) -> None:
        """Reject s_lim <= 0 and an unknown bound variant (Q is checked when P is solved)."""
        require_positive('s_lim', self.s_lim, ConfigError)
        if self.bound not in BOUND_VARIANTS:
            raise ConfigError(f'bound must be one of {", ".join(BOUND_VARIANTS)}, '
                              f'got {self.bound!r}')


class RNPC:
    """u = u_c + u_s with u_s = -sat(s / s_lim) |u~_c|_lim (eq. 28), s = P12 e + P22 edot."""

    def __init__(self, config: RNPCConfig = RNPCConfig(),
                 model: NominalModel = NominalModel(), name: str = 'rnpc') -> None:
        """Build the controller; P comes from h and Q through the Lyapunov equation (20b).

        name: how it reports itself (rnpc_ct: RNPC built with the C_T-covering bounds)."""
        self.name = name
        self.config = config
        self.model = model
        self.lyapunov_matrix = npc_lyapunov_matrix(config.npc.h, config.q)
        h = config.npc.h
        self._h = h
        self._half_h2 = 0.5 * h * h
        self._two_over_h2 = 2.0 / (h * h)
        self._p12 = float(self.lyapunov_matrix[0, 1])
        self._p22 = float(self.lyapunov_matrix[1, 1])
        beta = config.bounds.beta
        self._gain_factor = (beta - 1.0) if config.bound == 'rigorous' else (1.0 - 1.0 / beta)
        self._beta = beta
        self._drift_gain = config.bounds.drift_gain
        self._drag_per_mass = model.drag_per_mass
        self._inv_s_lim = 1.0 / config.s_lim

    def reset(self) -> None:
        """RNPC has no internal state."""

    def compute(self, t: float, x: float, xdot: float, reference: Reference) -> ControlOutput:
        """Return the RNPC command for the sample (t, x, xdot) and its reference."""
        check_inputs(t, x, xdot, reference)
        x_d, xdot_d, xddot_d = reference
        e = x - x_d
        edot = xdot - xdot_d
        f_hat = -self._drag_per_mass * xdot * abs(xdot)
        bracket = e + self._h * edot + self._half_h2 * (f_hat - xddot_d)
        s = self._p12 * e + self._p22 * edot
        # g_hat |u~_c|_lim of eq. (24): an acceleration, independent of the thrust direction.
        mismatch = (self._gain_factor * (abs(self._two_over_h2 * (e + self._h * edot) - xddot_d)
                                         + abs(f_hat))
                    + self._beta * self._drift_gain * xdot * xdot)
        ratio = s * self._inv_s_lim
        sat = 1.0 if ratio > 1.0 else (-1.0 if ratio < -1.0 else ratio)
        part = predictive_command(bracket, -sat * mismatch, self._h, self.config.npc.lam,
                                  self.model)
        u, omega_ref, saturated = saturate(part.u_c + part.u_s, self.model.input_limit)
        return ControlOutput(omega_ref, u, part.u_c, part.u_s, s, mismatch / part.g_hat,
                             saturated)

    def batch_law(self, runs: int) -> 'RNPCBatch':
        """This controller over arrays of runs."""
        return RNPCBatch(self)


class RNPCBatch:
    """RNPC.compute over arrays of runs, with its arithmetic (and its P, beta, F)."""

    def __init__(self, scalar: RNPC) -> None:
        """Take the scalar controller's constants."""
        self.scalar = scalar

    def compute(self, t: float, x, xdot, reference) -> tuple:
        """(u, Omega_ref, saturated) of every run."""
        c = self.scalar
        x_d, xdot_d, xddot_d = reference
        e, edot = x - x_d, xdot - xdot_d
        f_hat = -c.model.drag_per_mass * xdot * np.abs(xdot)
        h = c.config.npc.h
        half_h2 = 0.5 * h * h
        bracket = e + h * edot + half_h2 * (f_hat - xddot_d)
        sliding = c._p12 * e + c._p22 * edot
        mismatch = (c._gain_factor * (np.abs((2.0 / (h * h)) * (e + h * edot) - xddot_d)
                                      + np.abs(f_hat))
                    + c._beta * c._drift_gain * xdot * xdot)
        sat = np.clip(sliding * (1.0 / c.config.s_lim), -1.0, 1.0)
        u_c, u_s = predictive_command_batch(bracket, -sat * mismatch, h, c.config.npc.lam,
                                            c.model)
        return saturate_batch(u_c + u_s, c.model.input_limit)
