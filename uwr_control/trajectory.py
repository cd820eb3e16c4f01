"""Reference paths: the paper's cosine path x_d(t) = A (1 - cos(2 pi t / T)), and the
excitation path of identification runs (cosine cycles ever faster)."""

import bisect
from dataclasses import dataclass
from functools import cached_property
import math
from typing import NamedTuple, Tuple, Union

from uwr_control.errors import ConfigError
from uwr_msgs_json.parameters import check_ranges, setting

__all__ = ['Reference', 'CosinePath', 'PATHS', 'SweepSettings', 'ExcitationPath', 'Path',
           'make_path', 'PreviewSettings']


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
        return _cosine(self.amplitude, self.period, t - self.start_time)


def _cosine(amplitude: float, period: float, elapsed: float) -> Reference:
    """One cosine cycle's x_d, xdot_d, xddot_d, elapsed [s] after it started."""
    omega = 2.0 * math.pi / period
    phase = omega * elapsed
    return Reference(amplitude * (1.0 - math.cos(phase)), amplitude * omega * math.sin(phase),
                     amplitude * omega * omega * math.cos(phase))


#: The reference paths uwr_trajectory_node can publish.
PATHS = ('cosine', 'excitation')


@dataclass(frozen=True)
class SweepSettings:
    """Which path the trajectory node follows, and the excitation path's cycles."""

    path: str = setting('cosine', 'reference path: cosine (the paper) | excitation (cosine '
                        'cycles from period down to fastest_period: identification runs)',
                        read_only=True)
    fastest_period: float = setting(4.0, 'excitation: period of the last, fastest cycle [s]',
                                    1e-3, 1e6, read_only=True)
    sweep_cycles: int = setting(3, 'excitation: cycles per sweep, periods spaced '
                                'geometrically', 1, 1000, read_only=True)

    def __post_init__(self) -> None:
        """Reject an unknown path and any value outside its range."""
        check_ranges(self, ConfigError)
        if self.path not in PATHS:
            raise ConfigError(f'path must be one of {", ".join(PATHS)}, got {self.path!r}')


@dataclass(frozen=True)
class ExcitationPath:
    """Cosine cycles x_d = A (1 - cos(2 pi tau / T_i)) back to back, T_i from the base path's
    period down to fastest_period (geometric), repeated for `periods` sweeps (0: for ever).

    Every cycle drives out and back over [0, 2A] (the base path's wall segment) at a peak speed
    pi A / T_i, so one sweep excites both thrust directions over a range of speeds and drags:
    what the identification of eq. (1) needs. It starts and ends each cycle at rest at 0.
    """

    base: CosinePath = CosinePath()
    fastest_period: float = 4.0
    cycles: int = 3

    def __post_init__(self) -> None:
        """Reject a fastest period longer than the base period, or no cycles."""
        if not 0.0 < self.fastest_period <= self.base.period:
            raise ConfigError(f'fastest_period must be within (0, period = '
                              f'{self.base.period!r}], got {self.fastest_period!r}')
        if isinstance(self.cycles, bool) or not isinstance(self.cycles, int) or self.cycles < 1:
            raise ConfigError(f'cycles must be an integer >= 1, got {self.cycles!r}')

    @cached_property
    def cycle_periods(self) -> Tuple[float, ...]:
        """T_i of one sweep [s], slowest first."""
        if self.cycles == 1:
            return (self.base.period,)
        ratio = self.fastest_period / self.base.period
        return tuple(self.base.period * ratio ** (i / (self.cycles - 1))
                     for i in range(self.cycles))

    @cached_property
    def sweep_time(self) -> float:
        """Duration of one sweep [s]."""
        return sum(self.cycle_periods)

    @cached_property
    def _cycle_starts(self) -> Tuple[float, ...]:
        starts = [0.0]
        for period in self.cycle_periods[:-1]:
            starts.append(starts[-1] + period)
        return tuple(starts)

    @property
    def end_time(self) -> float:
        """Time [s] after which the path holds at rest (inf when periods is 0)."""
        if self.base.periods == 0:
            return math.inf
        return self.base.start_time + self.base.periods * self.sweep_time

    def sample(self, t: float) -> Reference:
        """Return x_d, xdot_d, xddot_d at time t [s]."""
        if t < self.base.start_time or t > self.end_time:
            return Reference()
        starts = self._cycle_starts
        in_sweep = math.fmod(t - self.base.start_time, self.sweep_time)
        index = bisect.bisect_right(starts, in_sweep) - 1
        return _cosine(self.base.amplitude, self.cycle_periods[index], in_sweep - starts[index])


Path = Union[CosinePath, ExcitationPath]


def make_path(base: CosinePath, sweep: SweepSettings = SweepSettings()) -> Path:
    """The path the settings name: the base cosine path, or the excitation sweep built on it."""
    if sweep.path == 'cosine':
        return base
    return ExcitationPath(base, sweep.fastest_period, sweep.sweep_cycles)


@dataclass(frozen=True)
class PreviewSettings:
    """How uwr_trajectory_node publishes the path: points per message and their spacing."""

    rate_hz: float = setting(100.0, 'publishing rate without sim time [Hz]', 0.1, 10_000.0,
                             read_only=True)
    preview_points: int = setting(10, 'points per message (the first at the stamp)', 1,
                                  10_000, read_only=True)
    preview_step: float = setting(0.01, 'time between points [s]', 1e-4, 10.0, read_only=True)
    time_origin: float = setting(-1.0, 'ROS time [s] where path time is 0; < 0: the node '
                                 'start time; may move while it has not come, to a time still '
                                 'to come', -1.0, 1e10)

    def __post_init__(self) -> None:
        """Refuse values outside their ranges."""
        check_ranges(self, ConfigError)
