"""Reference paths: the paper's cosine path x_d(t) = A (1 - cos(2 pi t / T))."""

from dataclasses import dataclass
import math
from typing import NamedTuple

from uwr_control.errors import ConfigError
from uwr_msgs_json.parameters import check_ranges, setting

__all__ = ['Reference', 'CosinePath', 'PreviewSettings']


class Reference(NamedTuple):
    """Desired position x_d [m], velocity xdot_d [m/s] and acceleration xddot_d [m/s^2]."""

    x_d: float = 0.0
    xdot_d: float = 0.0
    xddot_d: float = 0.0


@dataclass(frozen=True)
class CosinePath:
    """x_d = A (1 - cos(2 pi (t - start) / T)), at rest at 0 before start and after periods."""

    amplitude: float = setting(0.25, 'path amplitude A [m]', -10.0, 10.0)
    period: float = setting(10.0, 'path period T [s]', 1e-3, 1e6)
    start_time: float = setting(0.0, 'time the path starts [s]; at rest at 0 before',
                                -1e9, 1e9)
    periods: int = setting(0, 'number of periods, then at rest at 0; 0 runs for ever',
                           0, 1_000_000)

    def __post_init__(self) -> None:
        """Reject a value outside its range."""
        check_ranges(self, ConfigError)

    @property
    def end_time(self) -> float:
        """Time [s] after which the path holds at rest (inf when periods is 0)."""
        if self.periods == 0:
            return math.inf
        return self.start_time + self.periods * self.period

    def sample(self, t: float) -> Reference:
        """Return x_d, xdot_d, xddot_d at time t [s]."""
        if t < self.start_time or t > self.end_time:
            return Reference()
        omega = 2.0 * math.pi / self.period
        phase = omega * (t - self.start_time)
        a = self.amplitude
        return Reference(a * (1.0 - math.cos(phase)), a * omega * math.sin(phase),
                         a * omega * omega * math.cos(phase))


@dataclass(frozen=True)
class PreviewSettings:
    """How uwr_trajectory_node publishes the path: points per message and their spacing."""

    rate_hz: float = setting(100.0, 'publishing rate without sim time [Hz]', 0.1, 10_000.0,
                             read_only=True)
    preview_points: int = setting(10, 'points per message (the first at the stamp)', 1,
                                  10_000, read_only=True)
    preview_step: float = setting(0.01, 'time between points [s]', 1e-4, 10.0, read_only=True)
    time_origin: float = setting(-1.0, 'ROS time [s] where path time is 0; < 0: the node '
                                 'start time', -1.0, 1e10, read_only=True)

    def __post_init__(self) -> None:
        """Refuse values outside their ranges."""
        check_ranges(self, ConfigError)
