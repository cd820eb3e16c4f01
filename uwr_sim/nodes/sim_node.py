"""uwr_sim_node: the simulated UWR on ROS 2, in lockstep or real time (same plant code)."""

import time

from uwr_msgs_json import contract
from uwr_msgs_json.errors import ParameterError
from uwr_msgs_json.ros.estop_guard import EstopGuard
from uwr_msgs_json.ros.parameters import declare_settings, settings_from_node, time_origin_callback
from uwr_msgs_json.ros.run import run_node
from uwr_msgs_json.ros.serialized_node import SerializedNode, serialized
from uwr_sim.nodes.loop_support import PlantTopics, decode_command, plant_side, source_values
from uwr_sim.plant_config import PlantConfig, make_plant, make_sensor
from uwr_sim.plant_side import advance_in_periods

__all__ = ['SimNode', 'main']


class SimNode(SerializedNode):
    """Publishes /uwr/state and /uwr/thruster/state from the plant; applies /uwr/thruster/command.

    lockstep: owns time (/clock); publishes step k, waits for the command stamped with it,
    then advances exactly one control period. realtime: integrates against the ROS clock at
    the control rate, holding the newest command (zero before the first). It takes the
    e-stop itself, as the robot's station does: while it holds, the thrust command is 0 and
    only zero commands are taken (in lockstep no step advances).
    """

    def __init__(self, **kwargs) -> None:
        """Declare parameters, build the plant once, create publishers, subscription, timers."""
        super().__init__('uwr_sim_node', **kwargs)
        declare_settings(self, PlantConfig, read_only=True)
        self.side = plant_side(self)
        self.mode, self.period_ns = self.side.mode, self.side.period_ns
        self.counts = self.side.counts
        self.config = settings_from_node(self, PlantConfig)
        self.plant = make_plant(self.config)
        self.sensor = make_sensor(self.config)

        self.topics = PlantTopics(self, self.mode == 'lockstep', self._on_command)
        self._answered_since_tick = True
        self._loop_closed = False
        self._realtime_done = False
        if self.mode == 'lockstep':
            self._start_timer = self.every(0.01, self._try_start, steady=True)
            self.every(self.get_parameter('step_timeout').value, self._resend, steady=True)
        else:
            self.every(self.period_ns * 1e-9, self._tick)
        self.every(1.0, self.report, steady=True)
        self.add_on_set_parameters_callback(time_origin_callback(self, self._move_origin))
        self.estop = False
        self.estop_guard = EstopGuard(self, self._on_estop, self._on_estop_release)

    def _on_estop(self, first: bool) -> None:
        """The guard's thread: hold zero thrust now."""
        with self.command_gate:
            self.estop = True
            self.side.hold.received(0.0, time.monotonic())
        if first:
            self.get_logger().error('e-stop: thrust command 0 until it is released')

    def _on_estop_release(self) -> None:
        with self.command_gate:
            self.estop = False
        self.get_logger().warning('e-stop released: commands are taken again')

    @property
    def finished(self) -> bool:
        """True once the run's duration is done."""
        return self.side.lockstep.finished or self._realtime_done

    @property
    def done(self) -> bool:
        """True once the run is done and exit_when_done: run_node then ends the process."""
        return self.finished and self.get_parameter('exit_when_done').value

    @serialized
    def _move_origin(self, origin_ns: int) -> None:
        """Realtime: eq. (29)'s time 0 moves to origin_ns (the path has not started)."""
        if self.mode != 'realtime':
            raise ParameterError('time_origin: lockstep runs start at time 0')
        scenario_s = self.side.clock.move_origin(origin_ns, self.get_clock().now().nanoseconds)
        if scenario_s is not None:
            self.plant.reset(self.plant.state, scenario_s)

    # lockstep ------------------------------------------------------------------------
    @serialized
    def _try_start(self) -> None:
        if self.topics.participants_matched():
            self._start_timer.cancel()
            self.get_logger().info('lockstep: all participants matched, starting')
            self.side.lockstep.start(time.monotonic())
            self._publish_step(self.side.lockstep.next_stamp_ns())

    def _publish_step(self, stamp_ns: int) -> None:
        self.topics.publish_clock(stamp_ns)
        self._publish_sample(stamp_ns)
        self.side.lockstep.sent(stamp_ns, time.monotonic())

    @serialized
    def _resend(self) -> None:
        stamp_ns = self.side.lockstep.resend_due(time.monotonic())
        if stamp_ns is not None:
            self.counts['resent'] += 1
            self._publish_step(stamp_ns)

    # both modes ----------------------------------------------------------------------
    def _publish_sample(self, stamp_ns: int) -> None:
        state = self.plant.state
        x, xdot = self.sensor.measure(state.x, state.xdot)
        self.side.state_sent(stamp_ns, time.monotonic())
        self.topics.publish_sample(stamp_ns, x, xdot, self.sensor.measure_omega(state.omega),
                                   self.plant.thrust_force())

    @serialized
    def _on_command(self, data: bytes) -> None:
        with self.command_gate:  # the e-stop's zero is never overtaken by what it came after
            self._apply_command(data)

    def _apply_command(self, data: bytes) -> None:
        accepted = decode_command(self, data)
        if accepted is None:
            if self.mode == 'realtime' and not self.topics.source.trusted():
                self.side.hold.received(0.0, time.monotonic())  # a foreign publisher: hold 0
            return
        command, watchdog = accepted
        if self.mode == 'realtime':
            self.side.hold.received(command.omega_ref, time.monotonic())
            if not watchdog:
                self._answered_since_tick = True
                self._loop_closed = True
            return
        if not self.side.answers_step(command, watchdog):
            return
        lockstep = self.side.lockstep
        self.plant.advance(command.omega_ref, self.period_ns * 1e-9)
        if lockstep.advance(time.monotonic()):
            self.get_logger().info(f'lockstep: {lockstep.step} steps done in '
                                   f'{lockstep.run_wall_s:.3f} s')
            self.report()
            return
        self._publish_step(lockstep.next_stamp_ns())

    # realtime ------------------------------------------------------------------------
    @serialized
    def _tick(self) -> None:
        now_ns = self.get_clock().now().nanoseconds
        clock, hold = self.side.clock, self.side.hold
        if clock.last_ns is None:
            self.plant.reset(self.plant.state, clock.scenario_time(now_ns))
        else:
            last_ns = clock.last_ns
            if self._loop_closed and not self._answered_since_tick:
                self.counts['missed_commands'] += 1  # counted once the loop has closed
                self.warn_throttled('missed', f'no command answered the state of '
                                    f'{last_ns * 1e-9:.3f} s before the next tick, '
                                    f'{(now_ns - last_ns) * 1e-6:.1f} ms later')
            if hold.check(time.monotonic()):
                hold.trip()
                self.get_logger().error('no command for command_timeout: thrust command 0')
            advance_in_periods(self.plant, hold.value, clock.advance(now_ns),
                               self.period_ns * 1e-9)
        if self.finished:
            return
        total = self.side.total_steps
        if total is not None and clock.elapsed_steps(now_ns) >= total:
            self._realtime_done = True
            return
        self._answered_since_tick = False
        self._publish_sample(now_ns)
        self.side.lockstep.step += 1  # realtime: the samples sent

    # diagnostics ---------------------------------------------------------------------
    @serialized
    def report(self) -> None:
        level, message = 'OK', f'{self.mode}: step {self.side.step}'
        if self.finished:
            message += ' (done)'
        elif (self.mode == 'lockstep' and self.side.lockstep.awaiting_ns is None
              and self.side.step == 0):
            level, message = 'WARN', 'lockstep: waiting for participants'
        if self.counts['rejected_commands']:
            level = 'WARN'
        if self.topics.source.foreign:
            level, message = 'ERROR', (f'commands refused: publishers other than '
                                       f'{self.topics.source.expected} on the command topic')
        elif self.estop:
            level, message = 'ERROR', 'e-stop latched: thrust command 0'
        values = {'command_publishers': self.topics.command.get_publisher_count(),
                  'estop': str(self.estop).lower(), 'estops': self.estop_guard.stops,
                  **source_values(self.topics.source), **self.side.values()}
        self.topics.publish_report(contract.DIAGNOSTIC_NAMES['uwr_sim_node'], level, message,
                                   values)


def main(args=None) -> int:
    """Run uwr_sim_node."""
    return run_node(SimNode, args)
