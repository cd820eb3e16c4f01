"""Sliding mode control (Slotine & Li, Applied Nonlinear Control, ch. 7) for comparison."""

from dataclasses import dataclass, field

import numpy as np

from uwr_control.base import ControlOutput, check_inputs, g_hat_batch, saturate, saturate_batch
from uwr_control.errors import ConfigError
from uwr_control.model import NominalModel, UncertaintyBounds
from uwr_control.trajectory import Reference
from uwr_msgs_json.parameters import require_finite, require_positive

__all__ = ['SMCConfig', 'SlidingMode', 'SlidingModeBatch']


@dataclass(frozen=True)
class SMCConfig:
    """Surface slope lam [1/s], reaching margin eta [m/s^2], boundary layer phi [m/s]."""

    lam: float = 2.0
    eta: float = 0.1
    phi: float = 0.05
    bounds: UncertaintyBounds = field(default_factory=UncertaintyBounds.from_ranges)

    def __post_init__(self) -> None:
        """Reject lam <= 0, eta < 0 and phi <= 0."""
        require_positive('smc_lambda', self.lam, ConfigError)
        if require_finite('eta', self.eta, ConfigError) < 0.0:
            raise ConfigError(f'eta must be >= 0, got {self.eta!r}')
        require_positive('phi', self.phi, ConfigError)


class SlidingMode:
    """s = edot + lam e; u = [u_hat - k sat(s/phi)] / g_hat, k = beta(F+eta) + (beta-1)|u_hat|."""

    name = 'smc'

    def __init__(self, config: SMCConfig = SMCConfig(),
                 model: NominalModel = NominalModel()) -> None:
        """Build the controller from its config and the nominal model."""
        self.config = config
        self.model = model

    def reset(self) -> None:
        """Sliding mode control has no internal state."""

    def compute(self, t: float, x: float, xdot: float, reference: Reference) -> ControlOutput:
        """Return the sliding-mode command for the sample (t, x, xdot) and its reference."""
        check_inputs(t, x, xdot, reference)
        config = self.config
        e = x - reference[0]
        edot = xdot - reference[1]
        s = edot + config.lam * e
        u_hat = -self.model.f_hat(xdot) + reference[2] - config.lam * edot
        beta = config.bounds.beta
        gain = beta * (config.bounds.drift_bound(xdot) + config.eta) + (beta - 1.0) * abs(u_hat)
        ratio = s / config.phi
        sat = 1.0 if ratio > 1.0 else (-1.0 if ratio < -1.0 else ratio)
        switching = -gain * sat
        g_hat = self.model.g_hat(u_hat + switching)
        u_c = u_hat / g_hat
        u_s = switching / g_hat
        u, omega_ref, saturated = saturate(u_c + u_s, self.model.input_limit)
        return ControlOutput(omega_ref, u, u_c, u_s, s, gain / g_hat, saturated)

    def batch_law(self, runs: int) -> 'SlidingModeBatch':
        """This controller over arrays of runs."""
        return SlidingModeBatch(self)


class SlidingModeBatch:
    """SlidingMode.compute over arrays of runs, with its arithmetic."""

    def __init__(self, scalar: SlidingMode) -> None:
        """Take the scalar controller's settings and model."""
        self.config, self.model = scalar.config, scalar.model

    def compute(self, t: float, x, xdot, reference) -> tuple:
        """(u, Omega_ref, saturated) of every run."""
        config, model = self.config, self.model
        x_d, xdot_d, xddot_d = reference
        e, edot = x - x_d, xdot - xdot_d
        f_hat = -model.drag_per_mass * xdot * np.abs(xdot)
        lam = config.lam
        sliding = edot + lam * e
        u_hat = -f_hat + xddot_d - lam * edot
        beta = config.bounds.beta
        gain = beta * (config.bounds.drift_gain * xdot * xdot + config.eta) \
            + (beta - 1.0) * np.abs(u_hat)
        sat = np.clip(sliding / config.phi, -1.0, 1.0)
        switching = -gain * sat
        g = g_hat_batch(model, u_hat + switching)
        return saturate_batch(u_hat / g + switching / g, model.input_limit)
