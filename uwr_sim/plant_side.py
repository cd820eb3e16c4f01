"""The plant side of the loop once, without ROS or sockets.

What uwr_sim_node, uwr_station_bridge and uwr_station_emulator share: which commands are
taken (order, copies, watchdog zeros), the lockstep schedule (the step awaited, its resend,
the end of the run), the realtime clock (the scenario's time origin, the time to advance,
late ticks), the fail-safe that zeroes a held command when commands stop (commands only: a
heartbeat is no command), and the state-to-command latency. Each caller keeps its own I/O.
"""

import collections
from dataclasses import dataclass
import re
from typing import Dict, List, Optional, Tuple

from uwr_control.metrics import LatencyTracker
from uwr_msgs_json.codec import CommandSample
from uwr_msgs_json.contract import MODES
from uwr_msgs_json.errors import ParameterError
from uwr_msgs_json.parameters import check_ranges, setting
from uwr_msgs_json.time_base import check_origin_move, period_nanoseconds

#: A ROS node name, as rcl checks it: ASCII letters, digits and _, not starting with a digit.
_NODE_NAME = re.compile(r'[A-Za-z_][A-Za-z0-9_]*')

__all__ = ['LoopSettings', 'CommandHold', 'Lockstep', 'RealtimeClock', 'PlantSide',
           'advance_in_periods']


@dataclass(frozen=True)
class LoopSettings:
    """The loop parameters of every plant-side node (the sim node, the station bridge)."""

    mode: str = setting('lockstep', 'lockstep | realtime', read_only=True)
    control_period: float = setting(0.01, 'control period [s]', 1e-4, 10.0, read_only=True)
    duration: float = setting(0.0, 'simulated time to run [s]; 0 runs for ever', 0.0, 1e9,
                              read_only=True)
    exit_when_done: bool = setting(
        True, 'with a duration: end the node (exit code 0, its subscribers '
        'acknowledged) once the run is done, so that `ros2 launch` ends the run; false: stay '
        'until stopped (uwr_closed_loop stops the nodes itself, the recorder last)',
        read_only=True)
    time_origin: float = setting(-1.0, 'realtime: ROS time [s] where the scenario time of '
                                 'eq. (29) is 0; < 0: the first tick (the sim node); may move '
                                 'while it has not come, to a time still to come', -1.0, 1e10)
    min_state_subscribers: int = setting(
        1, 'lockstep: matched /uwr/state subscribers needed to start', 0, 100)
    min_clock_subscribers: int = setting(
        0, 'lockstep: matched /clock subscribers needed to start', 0, 100)
    start_gate: str = setting('', "lockstep: also wait for a /uwr/state subscription of the "
                              "node of this name (uwr_closed_loop's start gate); '': the "
                              'matched counts alone', read_only=True)
    step_timeout: float = setting(1.0, 'lockstep: wall time [s] before the current step is '
                                  'sent again', 1e-3, 3600.0)
    command_source: str = setting(
        'uwr_controller_node', 'the one node (in this namespace) whose commands are taken: '
        'while any other publishes on the command topic every command is refused and the '
        'thrust held at 0', read_only=True)
    command_timeout: float = setting(0.25, 'realtime: no command for this long [s] of wall '
                                     'time: thrust command 0 (the plant-side fail-safe, as '
                                     'on the robot)', 1e-3, 60.0)

    def __post_init__(self) -> None:
        """Refuse an unknown mode and values outside their ranges."""
        check_ranges(self)
        if self.mode not in MODES:
            raise ParameterError(f'mode must be one of {", ".join(MODES)}, got {self.mode!r}')
        if not _NODE_NAME.fullmatch(self.command_source):
            raise ParameterError(f'command_source must be a node name (letters, digits, _; '
                                 f'not starting with a digit), got {self.command_source!r}')
        if self.start_gate and not _NODE_NAME.fullmatch(self.start_gate):
            raise ParameterError(f'start_gate must be a node name (letters, digits, _; not '
                                 f'starting with a digit) or empty, got {self.start_gate!r}')

    @property
    def period_ns(self) -> int:
        """The control period [ns]."""
        return period_nanoseconds(self.control_period)

    @property
    def total_steps(self) -> Optional[int]:
        """Lockstep steps (realtime: periods) to run; None: for ever."""
        return round(self.duration * 1e9) // self.period_ns if self.duration > 0 else None

    @property
    def origin_ns(self) -> Optional[int]:
        """time_origin [ns], or None (the first tick)."""
        return None if self.time_origin < 0 else round(self.time_origin * 1e9)


class CommandHold:
    """The command the plant holds, and the fail-safe that zeroes it when commands stop."""

    def __init__(self, timeout_s: float) -> None:
        """timeout_s: no command for longer than this [s] and a non-zero hold becomes 0."""
        self.timeout_s = timeout_s
        self.value = 0.0
        self.last_command_wall: Optional[float] = None
        self.trips = 0
        #: per trip (the newest 100): the check before it, the check that tripped and the
        #: last command [s, the caller's wall clock]: the timeout is met on the node's own clock
        self.trip_checks: List[Tuple[Optional[float], float, float]] = []
        self._last_check: Optional[float] = None
        self._expired_at: Optional[Tuple[Optional[float], float, float]] = None

    def received(self, omega_ref: float, wall: float) -> bool:
        """Hold a command received at wall [s]; True when the held value changed."""
        self.last_command_wall = wall
        changed = omega_ref != self.value
        self.value = omega_ref
        return changed

    def expired(self, wall: float) -> bool:
        """True when a non-zero command is held and no command came for timeout_s."""
        return (self.value != 0.0 and self.last_command_wall is not None
                and wall - self.last_command_wall > self.timeout_s)

    def check(self, wall: float) -> bool:
        """The fail-safe's check at wall [s]: True when the hold expired (trip it now)."""
        before, self._last_check = self._last_check, wall
        expired = self.expired(wall)
        self._expired_at = (before, wall, self.last_command_wall) if expired else None
        return expired

    def trip(self) -> None:
        """Zero the held command (the fail-safe acted at its last check), counted."""
        if self._expired_at is not None:  # (sending the zero may count as a command)
            self.trip_checks.append(self._expired_at)
            del self.trip_checks[:-100]
            self._expired_at = None
        self.value = 0.0
        self.trips += 1


class Lockstep:
    """The lockstep schedule: the step awaited, when to send it again, the end of the run."""

    def __init__(self, period_ns: int, total_steps: Optional[int],
                 step_timeout_s: float) -> None:
        """total_steps None: run for ever; step_timeout_s: resend a step unanswered this long."""
        self.period_ns = period_ns
        self.total_steps = total_steps
        self.step_timeout_s = step_timeout_s
        self.step = 0
        self.awaiting_ns: Optional[int] = None
        self.finished = False
        self.started_wall: Optional[float] = None
        self.run_wall_s: Optional[float] = None
        self.last_sent_wall = 0.0

    def start(self, wall: float) -> None:
        """The run starts now (every participant matched)."""
        self.started_wall = wall

    def sent(self, stamp_ns: int, wall: float) -> None:
        """The sample of stamp_ns went out at wall: its command is awaited."""
        if self.started_wall is None:
            self.started_wall = wall
        self.awaiting_ns = stamp_ns
        self.last_sent_wall = wall

    def answers(self, stamp_ns: int) -> bool:
        """True when a command of stamp_ns answers the step awaited."""
        return not self.finished and stamp_ns == self.awaiting_ns

    def advance(self, wall: float) -> bool:
        """The step awaited was applied: on to the next; True when that ended the run."""
        self.awaiting_ns = None
        self.step += 1
        if self.total_steps is not None and self.step >= self.total_steps:
            self.finished = True
            self.run_wall_s = wall - self.started_wall
        return self.finished

    def resend_due(self, wall: float) -> Optional[int]:
        """The stamp to send again when its command is overdue, else None."""
        if (self.awaiting_ns is None or self.finished
                or wall - self.last_sent_wall < self.step_timeout_s):
            return None
        return self.awaiting_ns

    def next_stamp_ns(self) -> int:
        """The stamp of the current step."""
        return self.step * self.period_ns


class RealtimeClock:
    """The realtime plant's ticks: the scenario time at the first, then how long to advance."""

    def __init__(self, period_ns: int, origin_ns: Optional[int] = None) -> None:
        """origin_ns: the clock time where the scenario's time (eq. 29) is 0; None: the first
        tick."""
        self.period_ns = period_ns
        self.origin_ns = origin_ns
        self.first_ns: Optional[int] = None
        self.last_ns: Optional[int] = None
        self.late_ticks = 0
        self.late_periods = 0  # the periods late ticks went without a sample

    def scenario_time(self, now_ns: int) -> float:
        """The first tick, at now_ns: the scenario time [s] the plant starts at."""
        self.first_ns = self.last_ns = now_ns
        return (now_ns - (now_ns if self.origin_ns is None else self.origin_ns)) * 1e-9

    def move_origin(self, origin_ns: int, now_ns: int) -> Optional[float]:
        """Move the scenario's time 0 to origin_ns at now_ns, only before it came and only to
        a time still to come (ParameterError otherwise); the scenario time [s] of the last
        tick under the new origin, None before the first tick."""
        check_origin_move(self.origin_ns, origin_ns, now_ns)
        self.origin_ns = origin_ns
        return None if self.last_ns is None else (self.last_ns - origin_ns) * 1e-9

    def advance(self, now_ns: int) -> float:
        """A later tick at now_ns: the time [s] to advance the plant by (0 if the clock did not
        move on); a gap over 1.5 periods is a late tick (the host stalled this process)."""
        since_ns = now_ns - self.last_ns
        if 2 * since_ns > 3 * self.period_ns:
            self.late_ticks += 1
            self.late_periods += round(since_ns / self.period_ns) - 1
        self.last_ns = now_ns
        return since_ns * 1e-9 if since_ns > 0 else 0.0

    def elapsed_steps(self, now_ns: int) -> int:
        """Whole control periods since the first tick."""
        return (now_ns - self.first_ns) // self.period_ns


def advance_in_periods(plant, omega_ref: float, duration_s: float, period_s: float) -> None:
    """Advance plant by duration_s holding omega_ref, in equal pieces of about one control
    period (an ordinary tick is one piece; none is over 1.5 periods).

    A realtime tick that comes late (a stalled host) must not be integrated in one piece:
    with its fixed RK4 sub-steps, a gap over about 1.4 s leaves RK4's stability region for
    the thruster lag T_v = 0.05 s, and the plant diverges (seen: a sim node dead of
    ``math domain error`` after a stall).
    """
    if duration_s <= 0.0:
        return
    pieces = max(1, round(duration_s / period_s))
    for _ in range(pieces):
        plant.advance(omega_ref, duration_s / pieces)


class PlantSide:
    """One plant side's bookkeeping: counts, command order, latency, fail-safe, schedule."""

    def __init__(self, mode: str, period_ns: int, total_steps: Optional[int] = None,
                 step_timeout_s: float = 1.0, command_timeout_s: float = 0.25,
                 origin_ns: Optional[int] = None) -> None:
        """mode lockstep | realtime (contract.MODES); the rest as the loop parameters say."""
        self.mode = mode
        self.period_ns = period_ns
        self.total_steps = total_steps
        self.counts: Dict[str, int] = collections.Counter()
        self.latency = LatencyTracker()
        self.newest_command_ns: Optional[int] = None
        self.hold = CommandHold(command_timeout_s)
        self.lockstep = Lockstep(period_ns, total_steps, step_timeout_s)
        self.clock = RealtimeClock(period_ns, origin_ns)

    @classmethod
    def of(cls, settings: LoopSettings) -> 'PlantSide':
        """The plant side the loop settings describe."""
        return cls(settings.mode, settings.period_ns, settings.total_steps,
                   settings.step_timeout, settings.command_timeout, settings.origin_ns)

    @property
    def step(self) -> int:
        """The lockstep step, or the realtime samples sent."""
        return self.lockstep.step

    def refused(self) -> None:
        """A command that broke the contract (its reason is the caller's to log)."""
        self.counts['rejected_commands'] += 1

    def accept(self, command: CommandSample, watchdog: bool, wall: float) -> bool:
        """Whether to take a valid command; counted either way.

        A command not newer than the newest one taken (a copy, or one delayed or reordered
        on the way) is refused; watchdog zeros, stamped with the controller's clock, always
        pass. The round trip of the state it answers is recorded.
        """
        if watchdog:
            self.counts['watchdog_commands'] += 1
            return True
        newest = self.newest_command_ns
        if newest is not None and command.stamp_ns <= newest:
            self.counts['duplicate_commands' if command.stamp_ns == newest
                        else 'out_of_order_commands'] += 1
            return False
        self.newest_command_ns = command.stamp_ns
        self.counts['commands'] += 1
        self.latency.answered(command.stamp_ns, wall)
        return True

    def answers_step(self, command: CommandSample, watchdog: bool) -> bool:
        """Lockstep: True when a taken command answers the step awaited; one that answers
        another is counted unexpected (watchdog zeros answer no step)."""
        if watchdog:
            return False
        if not self.lockstep.answers(command.stamp_ns):
            self.counts['unexpected_commands'] += 1
            return False
        return True

    def state_sent(self, stamp_ns: int, wall: float) -> None:
        """A state sample went out at wall; a stamp behind the newest command taken means time
        went back (a restarted station, the wall clock stepped back): order starts afresh."""
        if self.newest_command_ns is not None and stamp_ns < self.newest_command_ns:
            self.newest_command_ns = None
        self.latency.sent(stamp_ns, wall)
        self.counts['states'] += 1

    def values(self) -> Dict[str, object]:
        """The diagnostics every plant side reports: step, counts, latency, pace."""
        values = {'step': self.step, **self.counts, **self.latency.percentiles()}
        if self.hold.trips:
            values['command_timeouts'] = self.hold.trips
        if self.hold.trip_checks:  # the last trip: each check's time since the last command
            before, tripped, command = self.hold.trip_checks[-1]
            if before is not None:
                values['last_trip_check_before_s'] = before - command
            values['last_trip_after_s'] = tripped - command
        if self.clock.late_ticks:
            values['late_ticks'] = self.clock.late_ticks
            values['late_periods'] = self.clock.late_periods
        if self.lockstep.run_wall_s:
            values['steps_per_s'] = self.step / self.lockstep.run_wall_s
        return values
