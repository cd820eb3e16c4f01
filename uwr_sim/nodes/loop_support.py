"""What the plant-side nodes (uwr_sim_node, uwr_station_bridge) share on the ROS side: their
loop parameters, their PlantSide built from them, their topics, and the command decode."""

import time
from typing import Callable, Dict, Optional, Set, Tuple

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import WrenchStamped
from nav_msgs.msg import Odometry
from rosgraph_msgs.msg import Clock as ClockMessage
from sensor_msgs.msg import JointState

from uwr_msgs_json import cdr, contract
from uwr_msgs_json.codec import CommandSample
from uwr_msgs_json.errors import ContractError
from uwr_msgs_json.ros.diagnostics import diagnostic_array
from uwr_msgs_json.ros.parameters import declare_settings, settings_from_node
from uwr_msgs_json.ros.scheduling import declare_realtime_priority
from uwr_sim.plant_side import LoopSettings, PlantSide

__all__ = ['plant_side', 'decode_command', 'CommandSource', 'PlantTopics', 'source_values']


def plant_side(node, skip=()) -> PlantSide:
    """Declare the loop parameters (LoopSettings but skip, and realtime_priority) on node;
    its PlantSide. A bad value raises ValueError (run_node: one line, exit code 2)."""
    declare_settings(node, LoopSettings, skip=skip)
    declare_realtime_priority(node)
    return PlantSide.of(settings_from_node(node, LoopSettings))


def decode_command(node, data: bytes) -> Optional[Tuple[CommandSample, bool]]:
    """(command, is a watchdog zero) of a command's CDR that node.side takes, else None
    (a refusal counted and logged, throttled): one that breaks the contract, one labelled a
    zero that is not zero (the label skips the order checks), one from an untrusted source
    (node.topics.source: a publisher other than the expected controller), one not zero
    while the e-stop holds."""
    try:
        command, frame_id = cdr.decode_command(data)
    except ContractError as error:
        node.side.refused()
        node.warn_throttled('command', f'command refused: {error}')
        return None
    watchdog = frame_id in contract.ZERO_FRAME_IDS
    if watchdog and command.omega_ref != 0.0:
        node.side.refused()
        node.warn_throttled('command', f'command refused: labelled {frame_id!r} (a zero) but '
                            f'{command.omega_ref!r} rad/s')
        return None
    if not node.topics.source.trusted():
        if not node.topics.source.foreign:  # matched before the graph shows who: wait
            node.counts['unidentified_commands'] += 1
            return None
        node.counts['untrusted_commands'] += 1
        node.warn_throttled('untrusted', 'command refused: the command topic has publishers '
                            f'other than {node.topics.source.expected!r}: '
                            f'{", ".join(node.topics.source.foreign)}')
        return None
    if node.estop and command.omega_ref != 0.0:
        node.counts['commands_while_estopped'] += 1
        return None
    if not node.side.accept(command, watchdog, time.monotonic()):
        return None
    return command, watchdog


class CommandSource:
    """Which node may command the plant: commands are taken only while every publisher on
    the command topic is the expected node (its name, in the plant's namespace).

    Graph introspection, checked on each command at the cost of one matched-publisher count
    (the graph is read again when that count changes, and every recheck_period). A DDS peer
    that names itself after the controller passes: SROS2 is what keeps it off the domain
    (docs/ros.md, the trust boundary).
    """

    def __init__(self, node, subscription, expected: str) -> None:
        """Watch subscription (node's command subscription) for publishers but expected."""
        self.node, self.subscription, self.expected = node, subscription, expected
        self.foreign: Tuple[str, ...] = ()  # 'namespace/name gid' of the others seen last
        self.refused_publishers: Set[str] = set()  # every foreign publisher seen
        self._count: Optional[int] = None  # the matched count the last graph read held for
        self._trusted = False

    def trusted(self) -> bool:
        """True while the expected node is the only publisher (and at least one matched)."""
        count = self.subscription.get_publisher_count()
        if count != self._count:
            self.refresh(count)
        return self._trusted

    def refresh(self, count: Optional[int] = None) -> None:
        """Read the graph: who publishes on the command topic."""
        if count is None:
            count = self.subscription.get_publisher_count()
        namespace = self.node.get_namespace()
        publishers = self.node.get_publishers_info_by_topic(self.subscription.topic_name)
        foreign = tuple(sorted(
            f'{info.node_namespace.rstrip("/")}/{info.node_name} '
            f'{bytes(info.endpoint_gid).hex()[:32]}' for info in publishers
            if info.node_name != self.expected or info.node_namespace != namespace))
        for name in foreign:
            if name not in self.refused_publishers:
                self.refused_publishers.add(name)
                self.node.get_logger().error(f'command publisher refused: {name} (only '
                                             f'{self.expected} may command)')
        self.foreign = foreign
        # the graph can lag behind matching: trusted only once it shows every matched one
        self._trusted = count >= 1 and not foreign and len(publishers) >= count
        self._count = count if len(publishers) >= count else None


def source_values(source: CommandSource) -> Dict[str, object]:
    """The diagnostics values of a plant side's command source."""
    values: Dict[str, object] = {'command_source': source.expected}
    if source.foreign:
        values['foreign_command_publishers'] = ', '.join(source.foreign)
    if source.refused_publishers:
        values['refused_command_publishers'] = len(source.refused_publishers)
    return values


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
        self.source = CommandSource(node, self.command,
                                    node.get_parameter('command_source').value)
        node.every(0.5, self.source.refresh, steady=True)

    def participants_matched(self) -> bool:
        """True when every lockstep participant is matched (the parameters say how many)
        and identified (the command source trusted: the graph can show a publisher later
        than it matches, and a step answered by a refused command would wait for a resend)
        and, with a start_gate, that node subscribes to the state (named: an outside
        subscriber, a `ros2 topic echo`, cannot stand in for it)."""
        value = lambda name: self.node.get_parameter(name).value  # noqa: E731
        gate = value('start_gate')
        return (self.state.get_subscription_count() >= value('min_state_subscribers')
                and self.clock.get_subscription_count() >= value('min_clock_subscribers')
                and self.source.trusted()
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
