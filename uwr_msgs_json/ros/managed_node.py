"""The managed (lifecycle) node base: armed only while active and not e-stopped."""

import functools
import time
from typing import Callable, Dict, Optional

from rclpy.impl.implementation_singleton import rclpy_implementation
from rclpy.lifecycle import LifecycleNodeMixin

from uwr_msgs_json import contract
from uwr_msgs_json.ros.estop_guard import EstopGuard
from uwr_msgs_json.ros.middleware import destroy_lifecycle_state_machine
from uwr_msgs_json.ros.serialized_node import SerializedNode, serialized

__all__ = ['LEAVE_ACTIVE_PERIOD_S', 'ManagedNode']


#: How often an e-stopped managed node checks that it has left active [s] (its zero went out
#: when the stop came, from the e-stop guard's thread).
LEAVE_ACTIVE_PERIOD_S = 0.05


RCLError = rclpy_implementation.RCLError



class ManagedNode(LifecycleNodeMixin, SerializedNode):
    """A SerializedNode that is a managed (lifecycle) node: it starts unconfigured and serves
    change_state, get_state, get_available_states, get_available_transitions and
    get_transition_graph under ~/, and publishes ~/transition_event, as rclcpp's do.

    It is armed only while active and not e-stopped: arm() from on_activate, disarm() from
    on_deactivate; true on /uwr/estop (watch_estop: any QoS, in a thread of its own) disarms it
    at once, deactivates it and refuses activation until false comes. Subclasses override
    on_configure, ... (run under the callback lock) and on_disarmed (what zero means for
    them), and publish what only an armed node may send through send_if_armed.
    """

    def __init__(self, node_name: str, **kwargs) -> None:
        """Create the node, then its state machine and lifecycle services; disarmed."""
        SerializedNode.__init__(self, node_name, **kwargs)
        LifecycleNodeMixin.__init__(self, enable_communication_interface=True)
        service = self._service_change_state
        service.callback = functools.partial(self._refusing_invalid, service.callback)
        self._destroyed = False
        self.armed = False  # active and not e-stopped: only then does it command
        self.estop = False  # latched by true on /uwr/estop, cleared by false
        # disarmed by a stop while active: leave active even if a release comes first
        self._stopped_while_armed = False
        self._disarmed_s = 0.0  # [s] since first armed, up to the last re-arm
        self._disarmed_at: Optional[float] = None  # [monotonic s] disarmed after being armed

    def destroy_node(self) -> None:
        """Destroy the node (SerializedNode.destroy_node), its lifecycle state machine too."""
        super().destroy_node()
        destroy_lifecycle_state_machine(self)
        self._destroyed = True

    def disarmed_seconds(self) -> float:
        """Time [s] disarmed since the node was first armed (deactivated, e-stopped)."""
        now = time.monotonic()
        return self._disarmed_s + (now - self._disarmed_at if self._disarmed_at else 0.0)

    @property
    def estops(self) -> int:
        """E-stops taken (each that latched it)."""
        return self.estop_guard.stops if self.estop_guard is not None else 0

    def watch_estop(self, leave_active_timer: bool = True) -> None:
        """Hear /uwr/estop from any publisher, in the guard's thread (call it last in
        __init__: a stop published earlier is taken at once). The node leaves active on its
        own executor: every LEAVE_ACTIVE_PERIOD_S, or (leave_active_timer False) from a timer
        of the subclass's that calls leave_active_if_stopped (rclpy's EventsExecutor has no
        guard conditions)."""
        if leave_active_timer:
            self.every(LEAVE_ACTIVE_PERIOD_S, self._leave_active_now, steady=True)
        self.estop_guard = EstopGuard(self, self._on_estop, self._on_estop_release,
                                      lambda: self.armed)

    def send_if_armed(self, send: Callable[[], object]) -> bool:
        """Call send() only while armed, under the command gate: once an e-stop or a disarm
        has sent its zero, nothing this node sends after it is anything but zero."""
        with self.command_gate:
            if not self.armed:
                return False
            send()
            return True

    def arm(self) -> bool:
        """Arm (from on_activate); False, logged, while the e-stop is latched."""
        with self.command_gate:
            if self.estop:
                self.get_logger().error('activate refused: the e-stop is latched (publish '
                                        f'false on {contract.ESTOP.name} first)')
                return False
            self.armed = True
            self._stopped_while_armed = False
            if self._disarmed_at is not None:
                self._disarmed_s += time.monotonic() - self._disarmed_at
                self._disarmed_at = None
            return True

    def disarm(self) -> None:
        """Disarm; on_disarmed() when it was armed."""
        with self.command_gate:
            was_armed, self.armed = self.armed, False
            if was_armed:
                self._disarmed_at = time.monotonic()
                self.on_disarmed()

    def on_disarmed(self) -> None:
        """What the node does the moment it is disarmed (send zero)."""

    def _on_estop(self, first: bool) -> None:
        """The guard's thread: latch, disarm (its zero goes out now), then leave active on
        the node's own executor."""
        with self.command_gate:
            self.estop = True
            if self.armed:
                self._stopped_while_armed = True
            self.disarm()
        if first:
            self.get_logger().error('e-stop: disarmed')

    def _on_estop_release(self) -> None:
        with self.command_gate:
            self.estop = False
        self.get_logger().warning('e-stop released: activate to arm again')

    @serialized
    def _leave_active_now(self) -> None:
        self.leave_active_if_stopped()

    def leave_active_if_stopped(self) -> None:
        """Deactivate while the e-stop holds (also when it came while activating), or once
        a stop disarmed it, even when the release came before this ran (a busy executor):
        never active and disarmed, which a later activate would take for armed."""
        if (self.estop or self._stopped_while_armed) and self.lifecycle_state == 'active':
            self.trigger_deactivate()
        if self.lifecycle_state != 'active':
            self._stopped_while_armed = False

    def arming_values(self) -> Dict[str, object]:
        """The diagnostics values of the lifecycle and the e-stop."""
        return {'lifecycle': self.lifecycle_state, 'armed': str(self.armed).lower(),
                'estop': str(self.estop).lower(), 'estops': self.estops,
                'disarmed_s': round(self.disarmed_seconds(), 3)}

    def _refusing_invalid(self, change_state, request, response):
        """rclpy's change_state raises on a transition the current state has not (cleanup
        while active): the executor then ends the process. Refuse it, as rclcpp does."""
        try:
            return change_state(request, response)
        except (RCLError, RuntimeError) as error:
            self.get_logger().warning(f'transition {request.transition.id} '
                                      f'{request.transition.label!r} refused in state '
                                      f'{self.lifecycle_state}: {error}')
            response.success = False
            return response

    @property
    def lifecycle_state(self) -> str:
        """The label of the current lifecycle state (unconfigured, inactive, active, ...;
        'destroyed' once destroy_node has run: its state machine is gone)."""
        if self._destroyed:
            return 'destroyed'
        return self._state_machine.current_state[1]
