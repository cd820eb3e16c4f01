"""Physical parameters of the UWR and its main thruster (SI units, REP 103), and the
validators and settings fields every package's parameters are built from."""

from dataclasses import dataclass, field, fields
import math

from uwr_msgs_json.errors import ParameterError

__all__ = [
    'MOTOR_SPEED_LIMIT',
    'INPUT_LIMIT',
    'VehicleParameters',
    'NOMINAL_PARAMETERS',
    'require_finite',
    'require_positive',
    'setting',
    'check_ranges',
]

#: Motor angular-velocity limit [rad/s]: 70 rad/s at the propeller through a 3:1 gear.
MOTOR_SPEED_LIMIT = 210.0
#: Control-input limit |u| = |Omega|Omega|| [rad^2/s^2].
INPUT_LIMIT = MOTOR_SPEED_LIMIT ** 2


def require_finite(name: str, value: float, error: type = ParameterError) -> float:
    """Return value as float, or raise error naming it when it is not a finite number."""
    if isinstance(value, bool):
        raise error(f'{name} must be a number, got {value!r}')
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise error(f'{name} must be a number, got {value!r}') from None
    if not math.isfinite(number):
        raise error(f'{name} must be finite, got {value!r}')
    return number


def require_positive(name: str, value: float, error: type = ParameterError) -> float:
    """Return value as float, or raise error naming it when it is not > 0."""
    number = require_finite(name, value, error)
    if number <= 0.0:
        raise error(f'{name} must be positive, got {value!r}')
    return number


def setting(default, description: str, low=None, high=None, read_only: bool = False):
    """A dataclass field carrying its description, inclusive range and, for a node's
    parameter, whether it is fixed at start (read_only): one schema for CLIs and nodes."""
    return field(default=default, metadata={'description': description, 'range': (low, high),
                                            'read_only': read_only})


def check_ranges(instance, error: type = ParameterError) -> None:
    """Raise error naming the first field of a settings dataclass outside its range."""
    for spec in fields(instance):
        low, high = spec.metadata.get('range', (None, None))
        if low is None and high is None:
            continue
        value = getattr(instance, spec.name)
        if spec.type in (int, 'int'):
            if isinstance(value, bool) or not isinstance(value, int):
                raise error(f'{spec.name} must be an integer, got {value!r}')
            number = value
        else:
            number = require_finite(spec.name, value, error)
        if (low is not None and number < low) or (high is not None and number > high):
            raise error(f'{spec.name} must be within [{low}, {high}], got {value!r}')


@dataclass(frozen=True)
class VehicleParameters:
    """Mass, drag and thrust coefficients of eq. (1) and (3b)."""

    mass_kg: float = 70.0
    drag_coefficient: float = 14.0  # N*s^2/m^2
    thrust_coefficient_forward: float = 0.00167  # N/(rad/s)^2, Omega >= 0
    thrust_coefficient_backward: float = 0.00293  # N/(rad/s)^2, Omega < 0

    def __post_init__(self) -> None:
        """Reject non-physical values."""
        require_positive('mass_kg', self.mass_kg)
        drag = require_finite('drag_coefficient', self.drag_coefficient)
        if drag < 0.0:
            raise ParameterError(f'drag_coefficient must be >= 0, got {drag!r}')
        require_positive('thrust_coefficient_forward', self.thrust_coefficient_forward)
        require_positive('thrust_coefficient_backward', self.thrust_coefficient_backward)


#: The paper's estimated values: M = 70 kg, C_D = 14 N*s^2/m^2, C_T = 0.00167 / 0.00293.
NOMINAL_PARAMETERS = VehicleParameters()
