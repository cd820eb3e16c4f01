"""What the plant-side nodes (uwr_sim_node, uwr_station_bridge) share on the ROS side: their
loop parameters, their PlantSide built from them, their topics, and the command decode."""

import time
from typing import Callable, Dict, Optional, Tuple

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import WrenchStamped
from nav_msgs.msg import Odometry
from rosgraph_msgs.msg import Clock as ClockMessage
from sensor_msgs.msg import JointState

from uwr_msgs_json import cdr, contract
from uwr_msgs_json.codec import CommandSample
from uwr_msgs_json.errors import ContractError
from uwr_msgs_json.ros.support import (
    declare_realtime_priority,
    declare_settings,
    diagnostic_array,
    settings_from_node,
)
from uwr_sim.plant_side import LoopSettings, PlantSide

__all__ = ['plant_side', 'decode_command', 'PlantTopics']


def plant_side(node, skip=()) -> PlantSide:
    """Declare the loop parameters (LoopSettings but skip, and realtime_priority) on node;
    its PlantSide. A bad value raises ValueError (run_node: one line, exit code 2)."""
    declare_settings(node, LoopSettings, skip=skip)
    declare_realtime_priority(node)
    return PlantSide.of(settings_from_node(node, LoopSettings))


def decode_command(node, data: bytes) -> Optional[Tuple[CommandSample, bool]]:
    """(command, is a watchdog zero) of a command's CDR that node.side takes, else None
    (a refusal counted; one that breaks the contract logged, throttled)."""
    try:
        command, frame_id = cdr.decode_command(data)
    except ContractError as error:
        node.side.refused()
        node.warn_throttled('command', f'command refused: {error}')
        return None
    watchdog = frame_id in contract.ZERO_FRAME_IDS
    if not node.side.accept(command, watchdog, time.monotonic()):
        return None
    return command, watchdog


class PlantTopics:
    """A plant side's topics: state, thruster state and thrust out (/clock too in lockstep),
    diagnostics, and the command subscription."""

    def __init__(self, node, lockstep: bool, on_command: Callable[[bytes], None]) -> None:
        """Create the publishers and the (raw) command subscription on node."""
        self.node = node
        self.state = node.publisher(Odometry, contract.STATE)
        self.thruster = node.publisher(JointState, contract.THRUSTER_STATE)
        self.thrust = node.publisher(WrenchStamped, contract.THRUST)
        self.diagnostics = node.publisher(DiagnosticArray, contract.DIAGNOSTICS)
        self.clock = node.publisher(ClockMessage, contract.CLOCK) if lockstep else None
        self.command = node.subscribe(JointState, contract.COMMAND, on_command, raw=True)

    def participants_matched(self) -> bool:
        """True when every lockstep participant is matched (the parameters say how many)
        and, with a start_gate, that node subscribes to the state (named: an outside
        subscriber, a `ros2 topic echo`, cannot stand in for it)."""
        value = lambda name: self.node.get_parameter(name).value  # noqa: E731
        gate = value('start_gate')
        return (self.state.get_subscription_count() >= value('min_state_subscribers')
                and self.clock.get_subscription_count() >= value('min_clock_subscribers')
                and self.command.get_publisher_count() >= 1
                and (not gate or any(
                    endpoint.node_name == gate for endpoint in
                    self.node.get_subscriptions_info_by_topic(self.state.topic_name))))

    def publish_sample(self, stamp_ns: int, x: float, xdot: float, omega: float,
                       thrust_force: float) -> None:
        """One sample: the state, the thruster state and the thrust, stamped alike."""
        self.state.publish(cdr.encode_state(stamp_ns, x, xdot))
        self.thruster.publish(cdr.encode_thruster_state(stamp_ns, omega))
        self.thrust.publish(cdr.encode_thrust(stamp_ns, thrust_force))

    def publish_clock(self, stamp_ns: int) -> None:
        """/clock at stamp_ns (lockstep)."""
        self.clock.publish(cdr.encode_clock(stamp_ns))

    def publish_report(self, name: str, level: str, message: str,
                       values: Dict[str, object]) -> None:
        """The node's /diagnostics status."""
        self.diagnostics.publish(diagnostic_array(self.node, name, level, message, values))
