"""The loop's time base: control periods as whole nanoseconds, as ROS stamps carry them."""

from uwr_msgs_json.errors import ParameterError
from uwr_msgs_json.parameters import require_positive

__all__ = ['period_nanoseconds', 'sample_time']


def period_nanoseconds(control_period: float) -> int:
    """Return the control period as whole nanoseconds (how ROS stamps carry it)."""
    period = require_positive('control_period', control_period)
    nanoseconds = round(period * 1e9)
    if nanoseconds < 1000:
        raise ParameterError(f'control_period must be >= 1 us, got {control_period!r}')
    return nanoseconds


def sample_time(step: int, period_ns: int) -> float:
    """Return the time [s] of control step `step`, exact in integer nanoseconds."""
    return step * period_ns * 1e-9
