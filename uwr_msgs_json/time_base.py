"""The loop's time base: control periods as whole nanoseconds, as ROS stamps carry them."""

from uwr_msgs_json.errors import ParameterError
from uwr_msgs_json.parameters import require_positive

__all__ = ['period_nanoseconds', 'whole_steps', 'sample_time', 'check_origin_move']


def period_nanoseconds(control_period: float) -> int:
    """Return the control period as whole nanoseconds (how ROS stamps carry it)."""
    period = require_positive('control_period', control_period)
    nanoseconds = round(period * 1e9)
    if nanoseconds < 1000:
        raise ParameterError(f'control_period must be >= 1 us, got {control_period!r}')
    return nanoseconds


def whole_steps(duration: float, control_period: float, name: str = 'duration') -> int:
    """The control steps in duration [s]: it must be positive and a whole number of periods
    (ParameterError naming it otherwise): the one rule of every program that runs a loop."""
    require_positive(name, duration)
    period_ns = period_nanoseconds(control_period)
    duration_ns = round(duration * 1e9)
    if duration_ns % period_ns:
        raise ParameterError(f'{name} must be a whole number of control periods, got '
                             f'{duration!r} s for {control_period!r} s')
    return duration_ns // period_ns


def sample_time(step: int, period_ns: int) -> float:
    """Return the time [s] of control step `step`, exact in integer nanoseconds."""
    return step * period_ns * 1e-9


def check_origin_move(current_ns, new_ns: int, now_ns: int) -> None:
    """Refuse (ParameterError) to move a path's time origin from current_ns to new_ns [ns]
    at now_ns unless the path has not started (now before current_ns; None: it started at
    the node's start) and new_ns is still to come: a path that started never jumps. The
    origin it has already is always accepted (a request asked again moves nothing)."""
    if new_ns == current_ns:
        return
    if current_ns is None or now_ns >= current_ns:
        raise ParameterError('time_origin: the path has started already (its origin has '
                             'come); it can move only before that')
    if new_ns <= now_ns:
        raise ParameterError(f'time_origin: {new_ns * 1e-9:.3f} s has passed already (now '
                             f'{now_ns * 1e-9:.3f} s); the new origin must be still to come')
