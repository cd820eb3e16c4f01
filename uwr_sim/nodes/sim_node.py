"""uwr_sim_node: the simulated UWR on ROS 2, in lockstep or real time (same plant code)."""

import collections
import time
from typing import Optional, Tuple

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import WrenchStamped
from nav_msgs.msg import Odometry
from rosgraph_msgs.msg import Clock as ClockMessage
from sensor_msgs.msg import JointState

from uwr_control.metrics import LatencyTracker
from uwr_msgs_json import cdr, contract
from uwr_msgs_json.codec import CommandSample
from uwr_msgs_json.contract import MODES
from uwr_msgs_json.errors import ContractError
from uwr_msgs_json.ros.support import (
    SerializedNode,
    declare_parameter,
    declare_realtime_priority,
    declare_settings,
    diagnostic_array,
    run_node,
    serialized,
    settings_from_node,
)
from uwr_msgs_json.time_base import period_nanoseconds
from uwr_sim.closed_loop import PlantConfig, make_plant, make_sensor

__all__ = ['SimNode', 'declare_loop_parameters', 'accept_command', 'state_sent',
           'main']



def declare_loop_parameters(node) -> Tuple[str, int, Optional[int]]:
    """Declare what every plant-side node shares (the sim node, the station bridge).

    Returns (mode, control period [ns], lockstep steps to run or None).
    """
    declare_parameter(node, 'mode', 'lockstep', 'lockstep | realtime', read_only=True)
    declare_parameter(node, 'control_period', 0.01, 'control period [s]', 1e-4, 10.0,
                      read_only=True)
    declare_parameter(node, 'duration', 0.0, 'simulated time to run [s]; 0 runs for ever',
                      0.0, 1e9, read_only=True)
    declare_parameter(node, 'min_state_subscribers', 1,
                      'lockstep: matched /uwr/state subscribers needed to start', 0, 100)
    declare_parameter(node, 'min_clock_subscribers', 0,
                      'lockstep: matched /clock subscribers needed to start', 0, 100)
    declare_parameter(node, 'step_timeout', 1.0,
                      'lockstep: wall time [s] before the current step is sent again',
                      1e-3, 3600.0)
    declare_parameter(node, 'command_timeout', 0.25,
                      'realtime: no command for this long [s] of wall time: thrust '
                      'command 0 (the plant-side fail-safe, as on the robot)', 1e-3, 60.0)
    declare_realtime_priority(node)
    mode = node.get_parameter('mode').value
    if mode not in MODES:
        raise ValueError(f'mode must be one of {", ".join(MODES)}, got {mode!r}')
    period_ns = period_nanoseconds(node.get_parameter('control_period').value)
    duration = node.get_parameter('duration').value
    return mode, period_ns, (round(duration * 1e9) // period_ns if duration > 0 else None)


def accept_command(node, data: bytes) -> Optional[Tuple[CommandSample, bool]]:
    """(command, is a watchdog zero) of a valid command's CDR; None (counted) if refused.

    For the plant-side nodes (node.counts, node.latency, node.newest_command_ns): a command
    not newer than the newest one applied (a copy, or one delayed or reordered on the way)
    is refused too; watchdog zeros, stamped with the controller's clock, always pass. The
    round trip of a state sample to its command is recorded.
    """
    try:
        command, frame_id = cdr.decode_command(data)
    except ContractError as error:
        node.counts['rejected_commands'] += 1
        node.warn_throttled('command', f'command refused: {error}')
        return None
    watchdog = frame_id == contract.WATCHDOG_FRAME_ID
    if watchdog:
        node.counts['watchdog_commands'] += 1
        return command, True
    newest = node.newest_command_ns
    if newest is not None and command.stamp_ns <= newest:
        node.counts['duplicate_commands' if command.stamp_ns == newest
                    else 'out_of_order_commands'] += 1
        return None
    node.newest_command_ns = command.stamp_ns
    node.counts['commands'] += 1
    node.latency.answered(command.stamp_ns)
    return command, False


def state_sent(node, stamp_ns: int, wall: float) -> None:
    """Book a state sample just published by a plant-side node (the twin of accept_command):
    its round trip starts at wall; a stamp behind the newest command applied means time went
    back (a restarted station, the wall clock stepped back), so command order starts afresh."""
    if node.newest_command_ns is not None and stamp_ns < node.newest_command_ns:
        node.newest_command_ns = None
    node.latency.sent(stamp_ns, wall)


class SimNode(SerializedNode):
    """Publishes /uwr/state and /uwr/thruster/state from the plant; applies /uwr/thruster/command.

    lockstep: owns time (/clock); publishes step k, waits for the command stamped with it,
    then advances exactly one control period. realtime: integrates against the ROS clock at
    the control rate, holding the newest command (zero before the first).
    """

    def __init__(self, **kwargs) -> None:
        """Declare parameters, build the plant once, create publishers, subscription, timers."""
        super().__init__('uwr_sim_node', **kwargs)
        declare_settings(self, PlantConfig, read_only=True)
        self.mode, self.period_ns, self.total_steps = declare_loop_parameters(self)
        declare_parameter(self, 'time_origin', -1.0,
                          'realtime: ROS time [s] where the scenario time of eq. (29) is 0; '
                          '< 0: the first tick', -1.0, 1e10, read_only=True)
        self.config = settings_from_node(self, PlantConfig)
        self.plant = make_plant(self.config)
        self.sensor = make_sensor(self.config)

        self._state_pub = self.publisher(Odometry, contract.STATE)
        self._thruster_pub = self.publisher(JointState, contract.THRUSTER_STATE)
        self._thrust_pub = self.publisher(WrenchStamped, contract.THRUST)
        self._diagnostics_pub = self.publisher(DiagnosticArray, contract.DIAGNOSTICS)
        self._clock_pub = None
        self._command_sub = self.subscribe(JointState, contract.COMMAND, self._on_command,
                                           raw=True)
        self.step = 0
        self.finished = False
        self.counts = collections.Counter()
        self._command = 0.0
        self._last_command_wall: Optional[float] = None
        self._awaiting_ns: Optional[int] = None
        self.latency = LatencyTracker()
        self.newest_command_ns: Optional[int] = None
        self._last_publish_wall = 0.0
        self._answered_since_tick = True
        self._loop_closed = False
        self._run_started = None
        self._run_wall_s = None
        if self.mode == 'lockstep':
            self._clock_pub = self.publisher(ClockMessage, contract.CLOCK)
            self._start_timer = self.every(0.01, self._try_start, steady=True)
            self.every(self.get_parameter('step_timeout').value, self._resend, steady=True)
        else:
            self._last_tick_ns = None
            self._start_ns = None
            self.every(self.period_ns * 1e-9, self._tick)
        self.every(1.0, self.report, steady=True)

    # lockstep ------------------------------------------------------------------------
    def participants_matched(self) -> bool:
        """True when every lockstep participant is matched on the sim's topics."""
        return (self._state_pub.get_subscription_count()
                >= self.get_parameter('min_state_subscribers').value
                and self._clock_pub.get_subscription_count()
                >= self.get_parameter('min_clock_subscribers').value
                and self._command_sub.get_publisher_count() >= 1)

    @serialized
    def _try_start(self) -> None:
        if self.participants_matched():
            self._start_timer.cancel()
            self.get_logger().info('lockstep: all participants matched, starting')
            self._publish_step()

    def _publish_step(self) -> None:
        if self.step == 0:
            self._run_started = time.monotonic()
        stamp_ns = self.step * self.period_ns
        self._clock_pub.publish(cdr.encode_clock(stamp_ns))
        self._publish_sample(stamp_ns)
        self._awaiting_ns = stamp_ns

    @serialized
    def _resend(self) -> None:
        if self._awaiting_ns is None or self.finished:
            return
        if time.monotonic() - self._last_publish_wall >= self.get_parameter(
                'step_timeout').value:
            self.counts['resent'] += 1
            self._clock_pub.publish(cdr.encode_clock(self._awaiting_ns))
            self._publish_sample(self._awaiting_ns)

    # both modes ----------------------------------------------------------------------
    def _publish_sample(self, stamp_ns: int) -> None:
        state = self.plant.state
        x, xdot = self.sensor.measure(state.x, state.xdot)
        self._last_publish_wall = time.monotonic()
        state_sent(self, stamp_ns, self._last_publish_wall)
        self._state_pub.publish(cdr.encode_state(stamp_ns, x, xdot))
        self._thruster_pub.publish(cdr.encode_thruster_state(stamp_ns, state.omega))
        self._thrust_pub.publish(cdr.encode_thrust(stamp_ns, self.plant.thrust_force()))
        self.counts['states'] += 1

    @serialized
    def _on_command(self, data: bytes) -> None:
        accepted = accept_command(self, data)
        if accepted is None:
            return
        command, watchdog = accepted
        if self.mode == 'realtime':
            self._command = command.omega_ref
            self._last_command_wall = time.monotonic()
            if not watchdog:
                self._answered_since_tick = True
                self._loop_closed = True
            return
        if watchdog or self.finished or command.stamp_ns != self._awaiting_ns:
            if not watchdog:
                self.counts['unexpected_commands'] += 1
            return
        self._awaiting_ns = None
        self.plant.advance(command.omega_ref, self.period_ns * 1e-9)
        self.step += 1
        if self.total_steps is not None and self.step >= self.total_steps:
            self.finished = True
            self._run_wall_s = time.monotonic() - self._run_started
            self.get_logger().info(f'lockstep: {self.step} steps done in '
                                   f'{self._run_wall_s:.3f} s')
            self.report()
            return
        self._publish_step()

    # realtime ------------------------------------------------------------------------
    @serialized
    def _tick(self) -> None:
        now_ns = self.get_clock().now().nanoseconds
        if self._last_tick_ns is None:
            self._start_ns = now_ns
            origin = self.get_parameter('time_origin').value
            origin_ns = now_ns if origin < 0 else round(origin * 1e9)
            self.plant.reset(self.plant.state, (now_ns - origin_ns) * 1e-9)
        else:
            since_last_ns = now_ns - self._last_tick_ns
            if 2 * since_last_ns > 3 * self.period_ns:
                self.counts['late_ticks'] += 1  # this process woke late: the host stalled it
            if self._loop_closed and not self._answered_since_tick:
                self.counts['missed_commands'] += 1  # counted once the loop has closed
                self.warn_throttled('missed', f'no command answered the state of '
                                    f'{self._last_tick_ns * 1e-9:.3f} s before the next tick, '
                                    f'{since_last_ns * 1e-6:.1f} ms later')
            if (self._command != 0.0 and self._last_command_wall is not None
                    and time.monotonic() - self._last_command_wall
                    > self.get_parameter('command_timeout').value):
                self._command = 0.0
                self.counts['command_timeouts'] += 1
                self.get_logger().error('no command for command_timeout: thrust command 0')
            if now_ns > self._last_tick_ns:
                self.plant.advance(self._command, (now_ns - self._last_tick_ns) * 1e-9)
        self._last_tick_ns = now_ns
        if self.finished:
            return
        if (self.total_steps is not None
                and now_ns - self._start_ns >= self.total_steps * self.period_ns):
            self.finished = True
            return
        self._answered_since_tick = False
        self._publish_sample(now_ns)
        self.step += 1

    # diagnostics ---------------------------------------------------------------------
    @serialized
    def report(self) -> None:
        level, message = 'OK', f'{self.mode}: step {self.step}'
        if self.finished:
            message += ' (done)'
        elif self.mode == 'lockstep' and self._awaiting_ns is None and self.step == 0:
            level, message = 'WARN', 'lockstep: waiting for participants'
        if self.counts['rejected_commands']:
            level = 'WARN'
        values = {'step': self.step, 'command_publishers':
                  self._command_sub.get_publisher_count(), **self.counts,
                  **self.latency.percentiles()}
        if self._run_wall_s:
            values['steps_per_s'] = self.step / self._run_wall_s
        self._diagnostics_pub.publish(diagnostic_array(self, 'uwr_sim_node: plant', level,
                                                       message, values))


def main(args=None) -> int:
    """Run uwr_sim_node."""
    return run_node(SimNode, args)

