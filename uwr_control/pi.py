"""PI comparison controller: a position P loop around a velocity PI loop, no plant model.

Structure (a cascade common on thruster-driven vehicles):

    v_cmd = xdot_d - k_x e                       (outer P loop with velocity feed-forward)
    u     = -k_p (xdot - v_cmd) - k_i I,  dI/dt = xdot - v_cmd   (inner PI loop)

u = Omega|Omega| is linear in the errors: no inversion of f or g, no acceleration
feed-forward. The default gains are tuned on the nominal model only, as the paper asks,
to the same closed-loop dynamics as the NPC at h = 1 s, so that the comparison measures
how each controller copes with uncertainty rather than how hard it is tuned. Linearised as
dv/dt = g u with the forward g = C_T,fwd / M_hat, the error obeys
(s + k_x)(s^2 + g k_p s + g k_i) = 0; k_p = k_i = 2/g gives the NPC's s^2 + 2s + 2
(natural frequency sqrt(2) rad/s, damping 0.707) and k_x = sqrt(2) 1/s puts the third pole
at the same frequency. The integrator stops while the input is saturated in the direction
of the error (anti-windup).
"""

from dataclasses import dataclass

import numpy as np

from uwr_control.base import ControlOutput, check_inputs, saturate, saturate_batch
from uwr_control.errors import ConfigError, InputError
from uwr_control.model import NominalModel
from uwr_control.trajectory import Reference
from uwr_msgs_json.parameters import require_finite

__all__ = ['PIConfig', 'PIController', 'PIBatch']


@dataclass(frozen=True)
class PIConfig:
    """Gains of the cascade: k_x [1/s], k_p [rad^2/s^2 per m/s], k_i [rad^2/s^2 per m]."""

    position_gain: float = 1.4142
    velocity_gain: float = 83_832.0
    integral_gain: float = 83_832.0

    def __post_init__(self) -> None:
        """Reject negative or non-finite gains."""
        for name in ('position_gain', 'velocity_gain', 'integral_gain'):
            if require_finite(name, getattr(self, name), ConfigError) < 0.0:
                raise ConfigError(f'{name} must be >= 0, got {getattr(self, name)!r}')


class PIController:
    """The cascaded P-PI controller; keeps its integrator between calls."""

    name = 'pi'

    def __init__(self, config: PIConfig = PIConfig(),
                 model: NominalModel = NominalModel()) -> None:
        """Build the controller; only the model's input limit is used."""
        self.config = config
        self.model = model
        self.reset()

    def reset(self) -> None:
        """Zero the integrator and forget the previous sample time."""
        self._integral = 0.0
        self._last_time = None
        self._last_velocity_error = 0.0
        self._last_saturated_sign = 0.0

    def compute(self, t: float, x: float, xdot: float, reference: Reference) -> ControlOutput:
        """Return the PI command; the integrator advances by the time since the last sample."""
        check_inputs(t, x, xdot, reference)
        if self._last_time is not None:
            dt = t - self._last_time
            if dt < 0.0:
                raise InputError(f't must not go backwards: {t!r} after {self._last_time!r}; '
                                 'reset the controller after a clock jump')
            # Conditional integration: skip while saturated and the error would push further.
            if self._last_saturated_sign * self._last_velocity_error <= 0.0:
                self._integral += dt * self._last_velocity_error
        self._last_time = t
        config = self.config
        e = x - reference[0]
        velocity_error = xdot - (reference[1] - config.position_gain * e)
        u_p = -config.velocity_gain * velocity_error
        u_i = -config.integral_gain * self._integral
        u, omega_ref, saturated = saturate(u_p + u_i, self.model.input_limit)
        self._last_velocity_error = velocity_error
        self._last_saturated_sign = (1.0 if u < 0.0 else -1.0) if saturated else 0.0
        return ControlOutput(omega_ref, u, u_p + u_i, 0.0, velocity_error, 0.0, saturated)

    def batch_law(self, runs: int) -> 'PIBatch':
        """This controller over arrays of runs, its integrators at zero."""
        return PIBatch(self, runs)


class PIBatch:
    """PIController.compute over arrays of runs, with its arithmetic and integrators."""

    def __init__(self, scalar: PIController, runs: int) -> None:
        """Take the scalar controller's gains; one integrator per run."""
        self.config, self.model = scalar.config, scalar.model
        self.integral = np.zeros(runs)
        self.last_error = np.zeros(runs)
        self.last_sign = np.zeros(runs)
        self.last_t = None

    def compute(self, t: float, x, xdot, reference) -> tuple:
        """(u, Omega_ref, saturated) of every run; conditional integration as the scalar."""
        config = self.config
        if self.last_t is not None:
            hold = self.last_sign * self.last_error <= 0.0
            self.integral = np.where(hold, self.integral + (t - self.last_t) * self.last_error,
                                     self.integral)
        self.last_t = t
        velocity_error = xdot - (reference[1] - config.position_gain * (x - reference[0]))
        u_p = -config.velocity_gain * velocity_error
        u_i = -config.integral_gain * self.integral
        u, omega_ref, saturated = saturate_batch(u_p + u_i, self.model.input_limit)
        self.last_error = velocity_error
        self.last_sign = np.where(saturated, np.where(u < 0.0, 1.0, -1.0), 0.0)
        return u, omega_ref, saturated
