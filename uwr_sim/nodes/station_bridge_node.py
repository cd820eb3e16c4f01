"""uwr_station_bridge: uwr_sim_node's ROS interface, served by the robot over the station link.

Same topics, QoS and modes as uwr_sim_node — state, thruster state, /clock in lockstep,
diagnostics out; commands in — so swapping the sim for the robot changes nothing else. The
link (uwr_msgs_json.station_link) runs in a thread of its own; states are published as they
arrive, commands forwarded as they come. On link loss nothing is published (no stale state:
the controller's watchdog trips) and the diagnostics say ERROR until the link is back.
Realtime: when no command came for command_timeout (the controller died, the DDS path broke)
the bridge itself sends the station a zero command, as uwr_sim_node zeroes its thrust.

A managed node: configure opens the link (the station's states are published from then on),
activate streams the commands to the station, deactivate sends it zero and keeps the link,
cleanup closes it. True on /uwr/estop sends zero at once and deactivates it.
"""

import functools
import time
from typing import Dict, Optional

from rclpy.lifecycle import TransitionCallbackReturn

from uwr_msgs_json import contract
from uwr_msgs_json.ros.managed_node import ManagedNode
from uwr_msgs_json.ros.parameters import declare_settings, settings_from_node
from uwr_msgs_json.ros.run import run_node
from uwr_msgs_json.ros.serialized_node import serialized
from uwr_msgs_json.station import is_loopback, load_key
from uwr_msgs_json.station_link import LinkConfig, StationLink
from uwr_sim.nodes.loop_support import PlantTopics, decode_command, plant_side, source_values

__all__ = ['StationBridge', 'main', 'DIAGNOSTIC_NAME']

DIAGNOSTIC_NAME = contract.DIAGNOSTIC_NAMES['uwr_station_bridge']


class StationBridge(ManagedNode):
    """Publishes the robot's state reports; forwards thruster commands to it (active only)."""

    def __init__(self, **kwargs) -> None:
        """Declare parameters, read the key, wire topics and timers; the link waits for
        configure, the commands for activate."""
        super().__init__('uwr_station_bridge', **kwargs)
        self.side = plant_side(self, skip=('time_origin',))
        self.mode, self.period_ns = self.side.mode, self.side.period_ns
        self.counts = self.side.counts
        declare_settings(self, LinkConfig, read_only=True)
        value = lambda name: self.get_parameter(name).value  # noqa: E731
        self._key = load_key(value('key_file'))  # a bad key file stops the node at once
        self.link: Optional[StationLink] = None  # open from configure to cleanup
        self.started = False
        self._last_state: Optional[dict] = None
        self._station_stamp: Dict[int, int] = {}  # realtime: ROS stamp -> station stamp
        self._stopping = False

        self.topics = PlantTopics(self, self.mode == 'lockstep', self._on_command)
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
        self.watch_estop()

    # lifecycle ---------------------------------------------------------------------------
    @serialized
    def on_configure(self, state) -> TransitionCallbackReturn:
        """Open the link (it connects, and reconnects, in a thread of its own)."""
        self.link = StationLink(self._key, settings_from_node(self, LinkConfig, mode=self.mode),
                                self._on_frame, self._on_link)
        self.link.start()
        return TransitionCallbackReturn.SUCCESS

    @serialized
    def on_activate(self, state) -> TransitionCallbackReturn:
        """Stream commands to the station, unless the e-stop holds."""
        if not self.arm():
            return TransitionCallbackReturn.FAILURE
        if self.started and not self.side.lockstep.finished:
            self.link.send('sync', {})  # lockstep: the station resends the step it waits on
        return TransitionCallbackReturn.SUCCESS

    @serialized
    def on_deactivate(self, state) -> TransitionCallbackReturn:
        """Send the station zero; keep the link."""
        self.disarm()
        return TransitionCallbackReturn.SUCCESS

    def on_cleanup(self, state) -> TransitionCallbackReturn:
        """Close the link."""
        self._close_link()
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state) -> TransitionCallbackReturn:
        """Zero to the station, then close the link."""
        with self.callback_lock:
            self.disarm()
        self._close_link()
        return TransitionCallbackReturn.SUCCESS

    def on_error(self, state) -> TransitionCallbackReturn:
        """A transition raised: zero to the station, close the link, back to unconfigured."""
        return self.on_shutdown(state)

    def on_disarmed(self) -> None:
        """Realtime: zero to the station, which holds what it got last."""
        if self.mode == 'realtime' and self.link is not None:
            self._forward(None, 0.0)

    def _close_link(self) -> None:
        """Detach the link under the lock, join its thread outside it (the thread may be
        waiting for the lock to report a change)."""
        with self.callback_lock:
            link, self.link = self.link, None
        if link is not None:
            link.stop()

    # the link (its own thread) -----------------------------------------------------------
    def _on_link(self, up: bool, reason: str) -> None:
        if self._stopping:
            return
        with self.callback_lock:
            if self.link is None:
                return  # closed by cleanup meanwhile
            if up:
                self.get_logger().info(f'link up: {reason}')
                if self.armed and self.started and not self.side.lockstep.finished:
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

    @property
    def done(self) -> bool:
        """True once the lockstep run is done and exit_when_done: run_node then ends the
        process (the station gets zero as on any stop)."""
        return self.side.lockstep.finished and self.get_parameter('exit_when_done').value

    @serialized
    def _on_state(self, body: dict) -> None:
        if self.side.lockstep.finished:
            return
        if self.mode == 'lockstep':
            stamp_ns = body['stamp_ns']
            self.topics.publish_clock(stamp_ns)
            self.side.lockstep.sent(stamp_ns, time.monotonic())
        else:
            stamp_ns = max(0, self.get_clock().now().nanoseconds)
            self._station_stamp[stamp_ns] = body['stamp_ns']
            if len(self._station_stamp) > 1000:
                self._station_stamp.pop(next(iter(self._station_stamp)))
        self._last_state = body
        self.side.state_sent(stamp_ns, time.monotonic())
        self.topics.publish_sample(stamp_ns, body['x'], body['xdot'], body['omega'],
                                   body['thrust_force'])

    # ROS side ----------------------------------------------------------------------------
    @serialized
    def _try_start(self) -> None:
        if self.armed and self.link.up and self.topics.participants_matched() \
                and self.link.send('sync', {}):
            self._start_timer.cancel()
            self.started = True
            self.side.lockstep.start(time.monotonic())
            self.get_logger().info('lockstep: all participants matched, starting')

    @serialized
    def _resend(self) -> None:
        if self.armed and self.side.lockstep.resend_due(time.monotonic()) is not None \
                and self.link.send('sync', {}):
            self.counts['resent'] += 1

    @serialized
    def _on_command(self, data: bytes) -> None:
        if not self.armed:  # the station was sent zero; nothing else goes out
            self.counts['commands_while_disarmed'] += 1
            return
        accepted = decode_command(self, data)
        if accepted is None:
            if (self.mode == 'realtime' and self.side.hold.value != 0.0
                    and not self.topics.source.trusted()):
                self._forward(None, 0.0)  # a foreign publisher: the station holds zero
            return
        command, watchdog = accepted
        if self.mode == 'realtime':  # the station holds it; watchdog zeros go through too
            if not self.send_if_armed(functools.partial(
                    self._forward, self._station_stamp.get(command.stamp_ns, None),
                    command.omega_ref)):
                self.counts['commands_while_disarmed'] += 1
            return
        if not self.side.answers_step(command, watchdog):
            return
        lockstep = self.side.lockstep
        with self.command_gate:  # an e-stop in between: nothing but zero goes out
            sent = self.armed and self.link.send('command', {'stamp_ns': command.stamp_ns,
                                                             'omega_ref': command.omega_ref})
        if not sent:
            return  # link down: the step is asked for again once it is back
        if lockstep.advance(time.monotonic()):
            self.get_logger().info(f'lockstep: {lockstep.step} steps done in '
                                   f'{lockstep.run_wall_s:.3f} s')
            self.report()

    def _forward(self, station_stamp: Optional[int], omega_ref: float) -> bool:
        """Send a realtime command (stamped with the station's stamp of its state); what the
        station was sent last is what it holds (the fail-safe watches that)."""
        if station_stamp is None:
            station_stamp = (self._last_state or {}).get('stamp_ns', 0)
        sent = self.link.send('command', {'stamp_ns': station_stamp, 'omega_ref': omega_ref})
        if sent:
            self.side.hold.received(omega_ref, time.monotonic())
        return sent

    @serialized
    def _check_commands(self) -> None:
        """Realtime fail-safe: no command for command_timeout -> zero to the station."""
        expired = self.side.hold.check(time.monotonic())
        if self.armed and expired and self._forward(None, 0.0):
            self.side.hold.trip()
            self.get_logger().error('no command for command_timeout: zero thrust sent to the '
                                    'station')

    # diagnostics -------------------------------------------------------------------------
    @serialized
    def report(self) -> None:
        """Publish link state, counts, rejections, heartbeat round trip and latency."""
        link = self.link
        if self._stopping:
            level, message = 'OK', f'{self.mode}: stopped at step {self.side.step}'
        elif self.estop:
            level, message = 'ERROR', 'e-stop latched: zero sent, commands held back'
        elif self.topics.source.foreign:
            level, message = 'ERROR', (f'commands refused: publishers other than '
                                       f'{self.topics.source.expected} on the command topic')
        elif link is None:
            level, message = 'OK', f'{self.lifecycle_state}: no link (configure opens it)'
        elif not link.up:
            level, message = 'ERROR', f'link down: {link.last_reason}'
        else:
            level, message = 'OK', f'{self.mode}: step {self.side.step}'
            if self.side.lockstep.finished:
                message += ' (done)'
            elif not self.armed:
                message += f' ({self.lifecycle_state}: commands held back)'
            elif self.mode == 'lockstep' and not self.started:
                level, message = 'WARN', 'lockstep: waiting for participants'
        link_counts = link.counts if link is not None else {}
        rejected = {key: count for key, count in link_counts.items()
                    if key.startswith('rejected')}
        if rejected and level == 'OK':
            level = 'WARN'
        values = {'link': 'up' if link is not None and link.up else 'down',
                  **self.side.values(), **link_counts, **self.arming_values(),
                  **source_values(self.topics.source)}
        if link is not None and link.round_trips:
            ordered = sorted(link.round_trips)
            values['heartbeat_rtt_p50_s'] = ordered[len(ordered) // 2]
        self.topics.publish_report(DIAGNOSTIC_NAME, level, message, values)

    def destroy_node(self) -> None:
        """Stop the link, then the node."""
        self._stopping = True
        self._close_link()
        super().destroy_node()


def main(args=None) -> int:
    """Run uwr_station_bridge."""
    return run_node(StationBridge, args)
