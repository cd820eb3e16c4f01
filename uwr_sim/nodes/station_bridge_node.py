"""uwr_station_bridge: uwr_sim_node's ROS interface, served by the robot over the station link.

Same topics, QoS and modes as uwr_sim_node — state, thruster state, /clock in lockstep,
diagnostics out; commands in — so swapping the sim for the robot changes nothing else. The
link (uwr_msgs_json.station_link) runs in a thread of its own; states are published as they
arrive, commands forwarded as they come. On link loss nothing is published (no stale state:
the controller's watchdog trips) and the diagnostics say ERROR until the link is back.
Realtime: when no command came for command_timeout (the controller died, the DDS path broke)
the bridge itself sends the station a zero command, as uwr_sim_node zeroes its thrust.
"""

import collections
import time
from typing import Dict, Optional

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import WrenchStamped
from nav_msgs.msg import Odometry
from rosgraph_msgs.msg import Clock as ClockMessage
from sensor_msgs.msg import JointState

from uwr_control.metrics import LatencyTracker
from uwr_msgs_json import cdr, contract
from uwr_msgs_json.ros.support import (
    SerializedNode,
    declare_parameter,
    declare_settings,
    diagnostic_array,
    run_node,
    serialized,
    settings_from_node,
)
from uwr_msgs_json.station import is_loopback, load_key
from uwr_msgs_json.station_link import LinkConfig, StationLink
from uwr_sim.nodes.sim_node import accept_command, declare_loop_parameters, state_sent

__all__ = ['StationBridge', 'main', 'DIAGNOSTIC_NAME']

DIAGNOSTIC_NAME = 'uwr_station_bridge: link'


class StationBridge(SerializedNode):
    """Publishes the robot's state reports; forwards thruster commands to it."""

    def __init__(self, **kwargs) -> None:
        """Declare parameters, read the key, start the link, wire topics and timers."""
        super().__init__('uwr_station_bridge', **kwargs)
        self.mode, self.period_ns, self.total_steps = declare_loop_parameters(self)
        declare_settings(self, LinkConfig, skip=('mode', 'frame_timeout'), read_only=True)
        declare_parameter(self, 'key_file', '', 'pre-shared key file (64 to 256 hex digits, '
                          'owned by this user, mode 600); required, there is no default key',
                          read_only=True)
        value = lambda name: self.get_parameter(name).value  # noqa: E731
        key = load_key(value('key_file'))
        self.counts = collections.Counter()
        self.step = 0
        self.started = False
        self.finished = False
        self._awaiting_ns: Optional[int] = None
        self._last_state: Optional[dict] = None
        self._last_publish_wall = 0.0
        self._station_stamp: Dict[int, int] = {}  # realtime: ROS stamp -> station stamp
        self.latency = LatencyTracker()
        self.newest_command_ns: Optional[int] = None
        self._run_started: Optional[float] = None
        self._run_wall_s: Optional[float] = None
        self._stopping = False

        self._state_pub = self.publisher(Odometry, contract.STATE)
        self._thruster_pub = self.publisher(JointState, contract.THRUSTER_STATE)
        self._thrust_pub = self.publisher(WrenchStamped, contract.THRUST)
        self._diagnostics_pub = self.publisher(DiagnosticArray, contract.DIAGNOSTICS)
        self._clock_pub = (self.publisher(ClockMessage, contract.CLOCK)
                           if self.mode == 'lockstep' else None)
        self._command_sub = self.subscribe(JointState, contract.COMMAND, self._on_command,
                                           raw=True)
        self.link = StationLink(key, settings_from_node(self, LinkConfig, mode=self.mode),
                                self._on_frame, self._on_link)
        self._last_command_wall: Optional[float] = None
        self._held_command = 0.0  # the last omega_ref sent to the station (realtime)
        if self.mode == 'lockstep':
            self._start_timer = self.every(0.01, self._try_start, steady=True)
            self.every(value('step_timeout'), self._resend, steady=True)
        else:
            self.every(min(0.01, value('command_timeout') / 4), self._check_commands,
                       steady=True)
        self.every(1.0, self.report, steady=True)
        if not is_loopback(value('station_host')):
            self.get_logger().info(f'station at {value("station_host")}:'
                                   f'{value("station_port")} (not loopback)')
        self.link.start()

    # the link (its own thread) -----------------------------------------------------------
    def _on_link(self, up: bool, reason: str) -> None:
        if self._stopping:
            return
        with self.callback_lock:
            if up:
                self.get_logger().info(f'link up: {reason}')
                if self.started and not self.finished:
                    self.link.send('sync', {})  # resume where the station is
            else:
                self.counts['link_losses'] += 1
                self.get_logger().error(f'link down: {reason}')
        self.report()

    def _on_frame(self, frame_type: str, body: dict) -> None:
        if frame_type == 'state':
            self._on_state(body)
        elif frame_type == 'error':
            self.counts['station_errors'] += 1
            # repr: the station's text is not ours to print as it is (control characters)
            self.get_logger().error(f'station error {body["code"]!r}: {body["message"]!r}')

    @serialized
    def _on_state(self, body: dict) -> None:
        if self.finished:
            return
        if self.mode == 'lockstep':
            stamp_ns = body['stamp_ns']
            self._clock_pub.publish(cdr.encode_clock(stamp_ns))
            self._awaiting_ns = stamp_ns
        else:
            stamp_ns = max(0, self.get_clock().now().nanoseconds)
            self._station_stamp[stamp_ns] = body['stamp_ns']
            if len(self._station_stamp) > 1000:
                self._station_stamp.pop(next(iter(self._station_stamp)))
        self._last_state = body
        self._last_publish_wall = time.monotonic()
        state_sent(self, stamp_ns, self._last_publish_wall)
        self._state_pub.publish(cdr.encode_state(stamp_ns, body['x'], body['xdot']))
        self._thruster_pub.publish(cdr.encode_thruster_state(stamp_ns, body['omega']))
        self._thrust_pub.publish(cdr.encode_thrust(stamp_ns, body['thrust_force']))
        self.counts['states'] += 1

    # ROS side ----------------------------------------------------------------------------
    def participants_matched(self) -> bool:
        """True when every lockstep participant is matched and the link is up."""
        return (self.link.up
                and self._state_pub.get_subscription_count()
                >= self.get_parameter('min_state_subscribers').value
                and self._clock_pub.get_subscription_count()
                >= self.get_parameter('min_clock_subscribers').value
                and self._command_sub.get_publisher_count() >= 1)

    @serialized
    def _try_start(self) -> None:
        if self.participants_matched() and self.link.send('sync', {}):
            self._start_timer.cancel()
            self.started = True
            self._run_started = time.monotonic()
            self.get_logger().info('lockstep: all participants matched, starting')

    @serialized
    def _resend(self) -> None:
        if (self._awaiting_ns is not None and not self.finished and time.monotonic()
                - self._last_publish_wall >= self.get_parameter('step_timeout').value):
            if self.link.send('sync', {}):
                self.counts['resent'] += 1

    @serialized
    def _on_command(self, data: bytes) -> None:
        accepted = accept_command(self, data)
        if accepted is None:
            return
        command, watchdog = accepted
        if self.mode == 'realtime':  # the station holds it; watchdog zeros go through too
            self._last_command_wall = time.monotonic()
            self._forward(self._station_stamp.get(command.stamp_ns, None), command.omega_ref)
            return
        if watchdog or self.finished or command.stamp_ns != self._awaiting_ns:
            if not watchdog:
                self.counts['unexpected_commands'] += 1
            return
        if not self.link.send('command', {'stamp_ns': command.stamp_ns,
                                          'omega_ref': command.omega_ref}):
            return  # link down: the step is asked for again once it is back
        self._awaiting_ns = None
        self.step += 1
        if self.total_steps is not None and self.step >= self.total_steps:
            self.finished = True
            self._run_wall_s = time.monotonic() - self._run_started
            self.get_logger().info(f'lockstep: {self.step} steps done in '
                                   f'{self._run_wall_s:.3f} s')
            self.report()

    def _forward(self, station_stamp: Optional[int], omega_ref: float) -> None:
        """Send a realtime command (stamped with the station's stamp of its state)."""
        if station_stamp is None:
            station_stamp = (self._last_state or {}).get('stamp_ns', 0)
        if self.link.send('command', {'stamp_ns': station_stamp, 'omega_ref': omega_ref}):
            self._held_command = omega_ref

    @serialized
    def _check_commands(self) -> None:
        """Realtime fail-safe: no command for command_timeout -> zero to the station."""
        if (self._held_command != 0.0 and self._last_command_wall is not None
                and time.monotonic() - self._last_command_wall
                > self.get_parameter('command_timeout').value):
            self._forward(None, 0.0)
            if self._held_command == 0.0:
                self.counts['command_timeouts'] += 1
                self.get_logger().error('no command for command_timeout: zero thrust sent to '
                                        'the station')

    # diagnostics -------------------------------------------------------------------------
    @serialized
    def report(self) -> None:
        """Publish link state, counts, rejections, heartbeat round trip and latency."""
        link = self.link
        if self._stopping:
            level, message = 'OK', f'{self.mode}: stopped at step {self.step}'
        elif not link.up:
            level, message = 'ERROR', f'link down: {link.last_reason}'
        else:
            level, message = 'OK', f'{self.mode}: step {self.step}'
            if self.finished:
                message += ' (done)'
            elif self.mode == 'lockstep' and not self.started:
                level, message = 'WARN', 'lockstep: waiting for participants'
        rejected = {key: count for key, count in link.counts.items()
                    if key.startswith('rejected')}
        if rejected and level == 'OK':
            level = 'WARN'
        values = {'link': 'up' if link.up else 'down', 'step': self.step, **self.counts,
                  **link.counts, **self.latency.percentiles()}
        if link.round_trips:
            ordered = sorted(link.round_trips)
            values['heartbeat_rtt_p50_s'] = ordered[len(ordered) // 2]
        if self._run_wall_s:
            values['steps_per_s'] = self.step / self._run_wall_s
        self._diagnostics_pub.publish(diagnostic_array(self, DIAGNOSTIC_NAME, level, message,
                                                       values))

    def destroy_node(self) -> None:
        """Stop the link, then the node."""
        self._stopping = True
        self.link.stop()
        super().destroy_node()


def main(args=None) -> int:
    """Run uwr_station_bridge."""
    return run_node(StationBridge, args)
