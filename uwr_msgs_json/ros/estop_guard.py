"""The e-stop as the nodes that act on it hear it: from a publisher of any QoS, in a thread
of its own, so that no control step, solver or lifecycle transition can hold it up.

Three subscriptions to /uwr/estop: reliable transient-local (a stop published before the node
started, by a latching publisher such as `uwr_estop --hold`), reliable volatile and best-effort
volatile (together they match every publisher's QoS: `ros2 topic pub`'s default, a sensor-data
button). One message can come through more than one of them: a copy (same source timestamp,
same value) is dropped. A stop is always taken; a release only when it is newer (by its source
timestamp) than every stop taken, so a copy or a reordered old release never undoes a newer
stop. Each message taken is acknowledged on /diagnostics (status `<node>: estop`), which is how
`uwr_estop` learns that a node got it.
"""

import collections
import sys
import threading
import time
from typing import Callable, Optional

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import Bool

from uwr_msgs_json import contract

__all__ = ['ESTOP_PROFILES', 'EstopGuard', 'estop_status_name', 'GUARD_SUFFIX']

#: The longest a thread of a guarded process runs Python before another may take the GIL [s].
SWITCH_INTERVAL_S = 0.0005
#: The guard's node is its owner's name with this suffix (`ros2 node list` shows both).
GUARD_SUFFIX = '_estop'

#: The subscriptions' QoS: together they match a publisher of any reliability and durability.
ESTOP_PROFILES = tuple(QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth,
                                  reliability=reliability, durability=durability)
                       for depth, reliability, durability in (
                           (1, ReliabilityPolicy.RELIABLE, DurabilityPolicy.TRANSIENT_LOCAL),
                           (10, ReliabilityPolicy.RELIABLE, DurabilityPolicy.VOLATILE),
                           (10, ReliabilityPolicy.BEST_EFFORT, DurabilityPolicy.VOLATILE)))


def estop_status_name(node_name: str) -> str:
    """The /diagnostics status name a node's e-stop acknowledgements carry."""
    return f'{node_name}: estop'


class EstopGuard:
    """Hears /uwr/estop for owner in a thread of its own and calls on_stop / on_release there.

    on_stop(first) runs for every stop taken (first: it latched now); on_release() when a
    release clears the latch. Both run in the guard's thread: they must take only the small
    locks the owner's command path holds for a publish, never its callback lock.
    """

    def __init__(self, owner: Node, on_stop: Callable[[bool], None],
                 on_release: Callable[[], None],
                 armed: Callable[[], bool] = lambda: False) -> None:
        """Create the guard's node beside owner (same context, namespace and remaps) and start
        its thread."""
        self.owner_name = owner.get_name()
        self.latched = False
        self.stops = 0  # stops that latched it
        self.taken = 0  # messages taken (copies dropped)
        self.refused_releases = 0  # releases older than a stop taken
        self._on_stop, self._on_release, self._armed = on_stop, on_release, armed
        self._newest_stop_ns: Optional[int] = None
        self._seen: collections.deque = collections.deque(maxlen=64)  # (stamp, data) taken
        self._stopping = False
        # The guard waits for the GIL whenever the node's own thread runs Python: at the
        # default 5 ms switch interval a few such waits in one stop can pass a control period.
        sys.setswitchinterval(min(sys.getswitchinterval(), SWITCH_INTERVAL_S))
        # local __node remap (it wins over a global one such as the fault relay's); wall
        # time: with use_sim_time its /clock subscription woke this thread at every step
        self.node = Node(self.owner_name + GUARD_SUFFIX, namespace=owner.get_namespace(),
                         context=owner.context, start_parameter_services=False,
                         parameter_overrides=[Parameter('use_sim_time', value=False)],
                         cli_args=['--ros-args', '-r',
                                   f'__node:={self.owner_name}{GUARD_SUFFIX}'])
        for profile in ESTOP_PROFILES:
            self.node.create_subscription(Bool, contract.ESTOP.endpoint_name, self._on_message,
                                          profile)
        self._acks = self.node.create_publisher(
            DiagnosticArray, contract.DIAGNOSTICS.endpoint_name,
            QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=contract.DIAGNOSTICS.qos.depth,
                       reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.TRANSIENT_LOCAL))
        self._wake = self.node.create_guard_condition(lambda: None)
        self._executor = SingleThreadedExecutor(context=owner.context)
        self._executor.add_node(self.node)
        self._thread = threading.Thread(target=self._spin, daemon=True,
                                        name=f'{self.owner_name} e-stop')
        self._thread.start()

    def _spin(self) -> None:
        try:
            while not self._stopping and self.node.context.ok():
                self._executor.spin_once(timeout_sec=1.0)
        except ExternalShutdownException:
            pass
        except Exception as error:  # noqa: BLE001 (the context was shut down under it)
            if self.node.context.ok() and not self._stopping:
                self.node.get_logger().error(f'e-stop guard stopped: {error!r}')

    def _on_message(self, message: Bool, info: dict) -> None:
        stamp_ns = info.get('source_timestamp') or time.time_ns()
        key = (stamp_ns, bool(message.data))
        if key in self._seen:  # the same message through another subscription
            return
        self._seen.append(key)
        self.taken += 1
        if message.data:
            if self._newest_stop_ns is None or stamp_ns > self._newest_stop_ns:
                self._newest_stop_ns = stamp_ns
            first = not self.latched
            self.latched = True
            if first:
                self.stops += 1
            self._on_stop(first)
        elif self._newest_stop_ns is not None and stamp_ns <= self._newest_stop_ns:
            self.refused_releases += 1
            self.node.get_logger().warning('release refused: it is older than a stop taken '
                                           '(publish it again)')
        elif self.latched:
            self.latched = False
            self._on_release()
        self._acknowledge(stamp_ns, bool(message.data))

    def _acknowledge(self, stamp_ns: int, data: bool) -> None:
        status = DiagnosticStatus(
            level=DiagnosticStatus.ERROR if self.latched else DiagnosticStatus.OK,
            name=estop_status_name(self.owner_name), hardware_id=self.owner_name,
            message='e-stop latched' if self.latched else 'e-stop clear')
        values = {'estop': self.latched, 'armed': self._armed(), 'stops': self.stops,
                  'taken_data': data, 'taken_stamp_ns': stamp_ns,
                  'refused_releases': self.refused_releases}
        status.values = [KeyValue(key=key, value=str(value).lower() if isinstance(value, bool)
                                  else str(value)) for key, value in values.items()]
        array = DiagnosticArray(status=[status])
        array.header.stamp = self.node.get_clock().now().to_msg()
        self._acks.publish(array)

    def stop(self, destroy_node: bool = True) -> None:
        """End the thread; destroy the guard's node, or (destroy_node False, as a process
        that keeps its DDS participant does) only its endpoints."""
        self._stopping = True
        if self.node.context.ok():
            self._wake.trigger()
        self._thread.join(timeout=5.0)
        self._executor.shutdown(timeout_sec=1.0)
        if destroy_node:
            self.node.destroy_node()
            return
        for subscription in list(self.node.subscriptions):
            self.node.destroy_subscription(subscription)
        for publisher in list(self.node.publishers):
            self.node.destroy_publisher(publisher)
