"""What every controller shares: its output record, its interface and its input checks."""

import math
from typing import NamedTuple, Protocol, Tuple

import numpy as np

from uwr_control.errors import InputError
from uwr_control.trajectory import Reference

__all__ = ['ControlOutput', 'Controller', 'BatchLaw', 'check_inputs', 'saturate',
           'saturate_batch', 'g_hat_batch']


class ControlOutput(NamedTuple):
    """A controller's command and the internals behind it (u in rad^2/s^2, s as defined)."""

    omega_ref: float  # thruster angular-velocity command [rad/s]
    u: float  # Omega_ref |Omega_ref| after saturation [rad^2/s^2]
    u_c: float  # model-based (or linear) part before saturation [rad^2/s^2]
    u_s: float  # robust (supervisory or switching) part before saturation [rad^2/s^2]
    s: float  # the controller's switching variable (0 where it has none)
    bound: float  # bound on the model-mismatch control [rad^2/s^2] (0 where none)
    saturated: bool  # True when u was clipped to the input limit


class Controller(Protocol):
    """Maps a state sample and its reference to a thruster angular-velocity command."""

    name: str

    def reset(self) -> None:
        """Forget all internal state (integrators, previous sample time)."""

    def compute(self, t: float, x: float, xdot: float, reference: Reference) -> ControlOutput:
        """Return the command for position x [m] and velocity xdot [m/s] sampled at t [s]."""


class BatchLaw(Protocol):
    """A controller's law over arrays of runs (numpy), with its scalar arithmetic."""

    def compute(self, t: float, x: np.ndarray, xdot: np.ndarray,
                reference: Reference) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(u, Omega_ref, saturated) of every run for the samples (t, x, xdot)."""


def check_inputs(t: float, x: float, xdot: float, reference: Reference) -> None:
    """Raise InputError naming the first non-finite value among the inputs."""
    if math.isfinite(t + x + xdot + reference[0] + reference[1] + reference[2]):
        return
    named = (('t', t), ('x', x), ('xdot', xdot), ('x_d', reference[0]),
             ('xdot_d', reference[1]), ('xddot_d', reference[2]))
    for name, value in named:
        if not math.isfinite(value):
            raise InputError(f'{name} must be finite, got {value!r}')
    raise InputError('inputs must be finite')  # an overflow of the sum alone


def saturate(u: float, limit: float) -> tuple:
    """Return (u clipped to +-limit, Omega_ref = sign(u) sqrt|u|, whether it was clipped)."""
    saturated = abs(u) > limit
    if saturated:
        u = math.copysign(limit, u)
    return u, math.copysign(math.sqrt(abs(u)), u), saturated


def saturate_batch(u: np.ndarray, limit: float) -> tuple:
    """saturate over arrays: (u clipped, Omega_ref, saturated mask)."""
    saturated = np.abs(u) > limit
    u = np.where(saturated, np.copysign(limit, u), u)
    return u, np.copysign(np.sqrt(np.abs(u)), u), saturated


def g_hat_batch(model, acceleration: np.ndarray) -> np.ndarray:
    """The model's g_hat of each run: forward where the demanded acceleration is >= 0."""
    return np.where(acceleration >= 0.0, model.g_forward, model.g_backward)
