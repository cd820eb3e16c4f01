"""uwr_controller_node: RNPC (or NPC, SMC, PI) from /uwr/state and /uwr/reference to commands.

A managed node: it starts unconfigured; configure builds the controller from its parameters,
activate arms it, deactivate disarms it. Not active (or e-stopped) it commands only zero
(frame_id 'disarmed') every watchdog_period, so nothing moves because a process started.
"""

import collections
import functools
import time
from typing import Optional

from diagnostic_msgs.msg import DiagnosticArray
from nav_msgs.msg import Odometry
from rcl_interfaces.msg import SetParametersResult
from rclpy.clock import JumpThreshold
from rclpy.duration import Duration
from rclpy.lifecycle import TransitionCallbackReturn
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from trajectory_msgs.msg import JointTrajectory

from uwr_control.control_loop import (
    CONTROLLER_PARAMETERS,
    Answer,
    ControlLoop,
    ModelSettings,
    TimingSettings,
    controller_from_values,
)
from uwr_control.controllers import ControllerSettings
from uwr_control.reference_buffer import DUPLICATE, LATE, NEW
from uwr_msgs_json import cdr, contract
from uwr_msgs_json.errors import ContractError
from uwr_msgs_json.ros.diagnostics import diagnostic_array
from uwr_msgs_json.ros.managed_node import ManagedNode
from uwr_msgs_json.ros.parameters import declare_settings, parameter_values
from uwr_msgs_json.ros.run import run_node
from uwr_msgs_json.ros.scheduling import declare_realtime_priority
from uwr_msgs_json.ros.serialized_node import serialized
from uwr_msgs_json.status import encode_status

__all__ = ['ControllerNode', 'main']


class ControllerNode(ManagedNode):
    """Armed (active): one command per state sample, with the reference for its stamp.

    A state with no reference yet waits for it; a state older than state_timeout is dropped;
    no state answered for state_timeout of wall time (no state, or no reference for them)
    gives zero commands (frame_id 'watchdog') and ERROR. Time going backwards (a restarted
    sim, a bag replayed in a loop) drops the references and resets the controller. True on
    /uwr/estop disarms it at once and deactivates it; activation is refused while it holds.
    """

    def __init__(self, **kwargs) -> None:
        """Declare parameters, wire topics and the watchdog; unconfigured and disarmed."""
        super().__init__('uwr_controller_node', **kwargs)
        for settings_type in (ControllerSettings, ModelSettings, TimingSettings):
            declare_settings(self, settings_type)
        declare_realtime_priority(self)
        self.loop: Optional[ControlLoop] = None  # built by configure
        # References that came before configure, kept as the reader keeps them (the newest
        # consumer_depth) for the loop configure builds: the trajectory publishes a lockstep
        # step's reference once, and a sim that starts before configure (ros2 launch may
        # start it so) resends only the state, which then waited for it for ever.
        self._early_references: collections.deque = collections.deque(
            maxlen=contract.REFERENCE.qos.consumer_depth)
        self.configure_error = ''
        self.add_on_set_parameters_callback(self._on_set_parameters)

        self.counts = collections.Counter()
        self._last_command: Optional[bytes] = None  # CDR, sent again for a resent state
        self._last_state_wall: Optional[float] = None
        self._last_answer_wall: Optional[float] = None
        self.tripped = False
        self.trip_reason = ''
        self.trip_checks: list = []  # per trip: (check before it, check that tripped, answer)
        self._last_check: Optional[float] = None
        # a bag replayed in a loop or a restarted sim sends time back: start afresh
        self._jump_handle = self.get_clock().create_jump_callback(
            JumpThreshold(min_forward=None, min_backward=Duration(nanoseconds=-1),
                          on_clock_change=False), post_callback=self._on_time_jump)
        self._command_pub = self.publisher(JointState, contract.COMMAND)
        self._status_pub = self.publisher(String, contract.CONTROLLER_STATUS)
        self._diagnostics_pub = self.publisher(DiagnosticArray, contract.DIAGNOSTICS)
        self.subscribe(Odometry, contract.STATE, self._on_state, raw=True)
        self.subscribe(JointTrajectory, contract.REFERENCE, self._on_reference, raw=True)
        self.every(self.get_parameter('watchdog_period').value, self._watchdog, steady=True)
        self.every(1.0, self.report, steady=True)
        self.watch_estop(leave_active_timer=False)  # the watchdog leaves active

    # configuration -------------------------------------------------------------------
    def _build(self, changes=()):
        return controller_from_values(parameter_values(
            self, CONTROLLER_PARAMETERS, changes))

    def _on_set_parameters(self, changes) -> SetParametersResult:
        if self.loop is None:  # unconfigured: ranges checked now, the rest by configure
            return SetParametersResult(successful=True)
        try:
            candidate = self._build(changes)
        except ValueError as error:
            return SetParametersResult(successful=False, reason=str(error))
        self.loop.replace_controller(candidate)
        for change in changes:
            if change.name == 'state_timeout':
                self.loop.state_timeout = change.value
            if change.name == 'rejoin_time':
                self.loop.rejoin.rejoin_time = change.value
        return SetParametersResult(successful=True)

    # lifecycle -----------------------------------------------------------------------
    @serialized
    def on_configure(self, state) -> TransitionCallbackReturn:
        """Build the controller from the parameters; a bad value fails with the reason."""
        try:
            controller = self._build()
        except ValueError as error:
            self.configure_error = str(error)
            self.get_logger().error(f'configure failed: {error}')
            return TransitionCallbackReturn.FAILURE
        self.configure_error = ''
        self.loop = ControlLoop(controller, self.get_parameter('state_timeout').value,
                                self.get_parameter('rejoin_time').value)
        while self._early_references:
            self.loop.add_reference(self._early_references.popleft())
        self.get_logger().info(f'configured: {controller.name}')
        return TransitionCallbackReturn.SUCCESS

    @serialized
    def on_activate(self, state) -> TransitionCallbackReturn:
        """Arm, unless the e-stop holds."""
        if not self.arm():
            return TransitionCallbackReturn.FAILURE
        if self.counts['activations'] or self.estops:  # armed again: back to the path
            self.loop.rearm()
            self.counts['rejoins'] += 1
        self.counts['activations'] += 1
        self.get_logger().info('active: armed')
        return TransitionCallbackReturn.SUCCESS

    @serialized
    def on_deactivate(self, state) -> TransitionCallbackReturn:
        """Disarm: a zero command now, then zeros every watchdog_period."""
        self.disarm()
        self.get_logger().info('inactive: disarmed')
        return TransitionCallbackReturn.SUCCESS

    @serialized
    def on_cleanup(self, state) -> TransitionCallbackReturn:
        """Drop the controller (back to unconfigured)."""
        self.loop = None
        self._last_command = None
        return TransitionCallbackReturn.SUCCESS

    @serialized
    def on_shutdown(self, state) -> TransitionCallbackReturn:
        """Disarm for good."""
        self.disarm()
        return TransitionCallbackReturn.SUCCESS

    @serialized
    def on_error(self, state) -> TransitionCallbackReturn:
        """A transition raised: disarm, back to unconfigured."""
        self.disarm()
        self.loop = None
        return TransitionCallbackReturn.SUCCESS

    def on_disarmed(self) -> None:
        """A zero command at once (then one every watchdog_period)."""
        self._send_zero(contract.DISARMED_FRAME_ID)

    # inputs --------------------------------------------------------------------------
    @serialized
    def _on_state(self, data: bytes) -> None:
        self.counts['states_received'] += 1
        try:
            sample = cdr.decode_state(data)
        except ContractError as error:
            self._refuse('rejected_states', f'state refused: {error}')
            return
        if not self.armed:
            self.counts['states_while_disarmed'] += 1
            return
        order = self.loop.admit(sample.stamp_ns)
        if order == DUPLICATE:
            self.counts['duplicate_states'] += 1
            if sample.stamp_ns == self.loop.last_stamp_ns and self._last_command is not None \
                    and self.send_if_armed(functools.partial(  # a lockstep resend: again
                        self._command_pub.publish, self._last_command)):
                self._last_answer_wall = time.monotonic()
            return
        if order == LATE:
            self._refuse('out_of_order_states', 'state older than the newest one: dropped')
            return
        age = self.get_clock().now().nanoseconds - sample.stamp_ns
        if age > self.get_parameter('state_timeout').value * 1e9:
            self._refuse('stale_states', f'state {age * 1e-9:.3f} s old: dropped')
            return
        self._last_state_wall = time.monotonic()
        self._publish(self.loop.offer(sample))

    @serialized
    def _on_reference(self, data: bytes) -> None:
        self.counts['references_received'] += 1
        try:
            window = cdr.decode_reference(data)
        except ContractError as error:
            self._refuse('rejected_references', f'reference refused: {error}')
            return
        if self.loop is None:
            self._early_references.append(window)
            return
        kind, answer = self.loop.add_reference(window)  # kept while disarmed: armed, at once
        if kind != NEW:  # a copy, or older than one already here (delayed, reordered)
            self.counts[f'{kind}_references'] += 1
        if self.armed:
            self._publish(answer)

    def _refuse(self, counter: str, text: str) -> None:
        self.counts[counter] += 1
        self.warn_throttled(counter, text)

    # control -------------------------------------------------------------------------
    def _publish(self, answer: Optional[Answer]) -> None:
        if answer is None:
            if self.loop.pending is not None:
                self.counts['waits_for_reference'] += 1
            return
        sample, reference, output, elapsed = answer
        command = cdr.encode_command(sample.stamp_ns, output.omega_ref)
        if not self.send_if_armed(functools.partial(self._command_pub.publish, command)):
            self.counts['answers_after_disarm'] += 1  # an e-stop came during the step
            return
        self._last_command = command
        self._last_answer_wall = time.monotonic()
        self.counts['commands'] += 1
        if self.tripped:
            self.tripped = False
            self.get_logger().info('states and references are back: control resumed')
        self._status_pub.publish(cdr.encode_string(encode_status(
            stamp_ns=sample.stamp_ns, x=sample.x, xdot=sample.xdot,
            controller=self.loop.controller.name, e=sample.x - reference.x_d,
            edot=sample.xdot - reference.xdot_d,
            omega_ref=output.omega_ref, u=output.u, u_c=output.u_c, u_s=output.u_s,
            s=output.s, bound=output.bound, saturated=output.saturated, x_d=reference.x_d,
            xdot_d=reference.xdot_d, xddot_d=reference.xddot_d, compute_time_s=elapsed,
            solver_status=getattr(self.loop.controller, 'solver_status', ''),
            solver_failures=getattr(self.loop.controller, 'solver_failures', 0))))

    def _send_zero(self, frame_id: str) -> None:
        self._command_pub.publish(cdr.encode_command(max(0, self.get_clock().now().nanoseconds),
                                                     0.0, frame_id))
        self.counts['watchdog_commands' if frame_id == contract.WATCHDOG_FRAME_ID
                    else 'disarmed_commands'] += 1

    @serialized
    def _watchdog(self) -> None:
        if not self.armed:  # the plant holds zero thrust while nothing may move it
            self._send_zero(contract.DISARMED_FRAME_ID)
            self.leave_active_if_stopped()  # activated as the e-stop came: leave active too
            return
        # Command 0 unless a state was answered within state_timeout: no state at all, only
        # stale ones, or fresh states without a reference to track (trajectory lost).
        timeout = self.get_parameter('state_timeout').value
        now = time.monotonic()
        previous, self._last_check = self._last_check, now
        if self._last_answer_wall is not None and now - self._last_answer_wall <= timeout:
            return
        fresh = self._last_state_wall is not None and now - self._last_state_wall <= timeout
        reason = ('states but no reference for them: commanding 0' if fresh
                  else 'no fresh state: commanding 0')
        if not self.tripped or reason != self.trip_reason:
            if self._last_state_wall is None and self._last_answer_wall is None:
                self.get_logger().info('no state yet: commanding 0 until the first comes')
            else:  # states stopped, or go unanswered: an error of the loop
                self.get_logger().error(reason)
        if not self.tripped:
            self.trip_checks.append((previous, now, self._last_answer_wall))
            del self.trip_checks[:-100]
        self.tripped, self.trip_reason = True, reason
        self._send_zero(contract.WATCHDOG_FRAME_ID)

    @serialized
    def _on_time_jump(self, jump) -> None:
        self.counts['clock_jumps_back'] += 1
        if self.loop is not None:
            self.loop.reset()
        self._early_references.clear()
        self._last_command = None
        self.get_logger().warning(f'time went back {-jump.delta.nanoseconds * 1e-9:.3f} s: '
                                  'references dropped, controller reset')

    @serialized
    def report(self) -> None:
        rejected = sum(value for key, value in self.counts.items()
                       if key.startswith(('rejected', 'stale', 'out_of_order')))
        name = self.loop.controller.name if self.loop is not None else 'no controller'
        if self.estop:
            level, message = 'ERROR', 'e-stop latched: disarmed'
        elif self.configure_error:
            level, message = 'ERROR', f'configure failed: {self.configure_error}'
        elif not self.armed:
            level, message = 'OK', f'{name}: {self.lifecycle_state}, disarmed'
        elif self.tripped:
            level, message = 'ERROR', self.trip_reason
        elif rejected:
            level, message = 'WARN', f'{name}: {rejected} inputs refused'
        else:
            level, message = 'OK', f'{name}: running'
        values = {**self.counts, **self.arming_values(),
                  'gap_resets': self.loop.gap_resets if self.loop is not None else 0}
        if self.trip_checks and self.trip_checks[-1][2] is not None:
            before, tripped_at, answered = self.trip_checks[-1]  # on this node's clock
            values.update(trips=len(self.trip_checks), last_trip_after_s=tripped_at - answered,
                          last_trip_check_before_s=(before - answered) if before else 0.0)
        self._diagnostics_pub.publish(diagnostic_array(
            self, contract.DIAGNOSTIC_NAMES['uwr_controller_node'], level, message, values))


def main(args=None) -> int:
    """Run uwr_controller_node."""
    return run_node(ControllerNode, args)
