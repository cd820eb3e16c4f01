"""The controllers' view of the plant: nominal model, uncertainty bounds, thrust mapping."""

from dataclasses import dataclass
import math
from typing import Optional

from uwr_control.errors import ConfigError
from uwr_msgs_json.parameters import (
    INPUT_LIMIT,
    NOMINAL_PARAMETERS,
    VehicleParameters,
    require_finite,
    require_positive,
)

__all__ = ['NominalModel', 'UncertaintyBounds']


@dataclass(frozen=True)
class NominalModel:
    """Estimates M_hat, C_D_hat, C_T_hat of eq. (4): f_hat = -(C_D/M) xdot|xdot|, g_hat = C_T/M."""

    parameters: VehicleParameters = NOMINAL_PARAMETERS
    input_limit: float = INPUT_LIMIT  # rad^2/s^2, |Omega|Omega|| <= input_limit

    def __post_init__(self) -> None:
        """Reject a non-positive input limit."""
        require_positive('input_limit', self.input_limit, ConfigError)

    @property
    def g_forward(self) -> float:
        """Input gain for forward thrust [m/s^2 per rad^2/s^2]."""
        return self.parameters.thrust_coefficient_forward / self.parameters.mass_kg

    @property
    def g_backward(self) -> float:
        """Input gain for backward thrust [m/s^2 per rad^2/s^2]."""
        return self.parameters.thrust_coefficient_backward / self.parameters.mass_kg

    @property
    def drag_per_mass(self) -> float:
        """C_D_hat / M_hat [1/m]."""
        return self.parameters.drag_coefficient / self.parameters.mass_kg

    def g_hat(self, acceleration: float) -> float:
        """Input gain of the direction a demanded acceleration [m/s^2] asks for."""
        return self.g_forward if acceleration >= 0.0 else self.g_backward

    def f_hat(self, xdot: float) -> float:
        """Return the estimated drift f_hat(xdot) [m/s^2]."""
        return -self.drag_per_mass * xdot * abs(xdot)


@dataclass(frozen=True)
class UncertaintyBounds:
    """Bounds |f - f_hat| <= F = drift_gain xdot^2 and beta^-1 <= g_hat/g <= beta (eq. 16)."""

    beta: float
    drift_gain: float  # 1/m

    def __post_init__(self) -> None:
        """Reject beta < 1 and a negative drift gain."""
        beta = require_finite('beta', self.beta, ConfigError)
        if beta < 1.0:
            raise ConfigError(f'beta must be >= 1, got {self.beta!r}')
        gain = require_finite('drift_gain', self.drift_gain, ConfigError)
        if gain < 0.0:
            raise ConfigError(f'drift_gain must be >= 0, got {self.drift_gain!r}')

    @classmethod
    def from_ranges(cls, mass_max: float = 120.0, mass_min: float = 50.0,
                    drag_max: float = 40.0,
                    nominal: VehicleParameters = NOMINAL_PARAMETERS,
                    beta: Optional[float] = None) -> 'UncertaintyBounds':
        """The paper's bounds: beta = sqrt(M_max/M_min), F = |beta C_D,max - C_D_hat| xdot^2/M_hat.

        A given beta replaces sqrt(M_max/M_min), in F too.
        """
        mass_max = require_positive('mass_max', mass_max, ConfigError)
        mass_min = require_positive('mass_min', mass_min, ConfigError)
        drag_max = require_finite('drag_max', drag_max, ConfigError)
        if mass_min >= mass_max:
            raise ConfigError(f'mass_min must be < mass_max, got mass_min={mass_min!r} '
                              f'and mass_max={mass_max!r}')
        if drag_max < 0.0:
            raise ConfigError(f'drag_max must be >= 0, got {drag_max!r}')
        if beta is None:
            beta = math.sqrt(mass_max / mass_min)
        gain = abs(beta * drag_max - nominal.drag_coefficient) / nominal.mass_kg
        return cls(beta, gain)

    def drift_bound(self, xdot: float) -> float:
        """Return F(xdot) [m/s^2]."""
        return self.drift_gain * xdot * xdot
