"""The node base of every uwr node: callbacks serialized under one lock, contract publishers
that count what they send, subscriptions and timers in groups of their own."""

import collections
import functools
import threading
import time
from typing import Callable, Dict, Optional

from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.clock import Clock, ClockType
from rclpy.duration import Duration
from rclpy.node import Node

from uwr_msgs_json.contract import TopicSpec
from uwr_msgs_json.ros.estop_guard import EstopGuard
from uwr_msgs_json.ros.middleware import destroy_endpoints_only
from uwr_msgs_json.ros.qos import qos_profile

__all__ = ['ACK_TIMEOUT_S', 'serialized', 'SerializedNode', 'CountedPublisher']


#: How long a stopping node waits in all for its subscribers to acknowledge its messages [s].
ACK_TIMEOUT_S = 5.0  # a recorder behind a 1 kHz lockstep loop needs more than 1 s



def serialized(method):
    """Run a SerializedNode callback under the node's callback lock."""
    @functools.wraps(method)
    def wrapper(self, *args):
        with self.callback_lock:
            return method(self, *args)
    return wrapper



class SerializedNode(Node):
    """A Node whose @serialized callbacks never run at the same time, whatever the executor.

    Each callback gets a callback group of its own, so a multi-threaded executor never finds
    a ready entity behind a busy group (rclpy then skips it until the next wake-up); the
    node's lock keeps its state consistent instead.
    """

    def __init__(self, *args, **kwargs) -> None:
        """Create the node and its callback lock."""
        self.callback_lock = threading.RLock()
        self.published: Dict[str, int] = collections.Counter()
        self._counted: list = []
        self._warned: Dict[str, list] = {}  # site -> [next time to log, held back since]
        #: destroy_node leaves the DDS participant alone (run_node ends the process next)
        self.keep_participant = False
        #: held for a publish that only an armed node may make, and by what disarms it
        self.command_gate = threading.RLock()
        self.estop_guard: Optional[EstopGuard] = None  # a node that acts on the e-stop
        super().__init__(*args, **kwargs)

    def warn_throttled(self, site: str, text: str, period_s: float = 1.0) -> None:
        """Log a warning at most once per period_s for site, saying how many were held back.

        rclpy's throttle_duration_sec inspects the caller's frame and source file on every
        call, ~0.3 ms here even when it prints nothing: too slow for a flood of bad messages.
        """
        now = time.monotonic()
        entry = self._warned.setdefault(site, [now, 0])
        if now < entry[0]:
            entry[1] += 1
            return
        held = f' ({entry[1]} more like it in the last {period_s:g} s)' if entry[1] else ''
        self.get_logger().warning(text + held)
        entry[0], entry[1] = now + period_s, 0

    def publisher(self, message_type: type, topic: TopicSpec) -> 'CountedPublisher':
        """A publisher on a contract topic, with its QoS, counting what it publishes."""
        publisher = CountedPublisher(
            self.create_publisher(message_type, topic.endpoint_name, qos_profile(topic)),
            topic.name, self.published)
        self._counted.append(publisher)
        return publisher

    def report(self) -> None:
        """Publish this node's diagnostics (nodes override it); also called at shutdown."""

    def destroy_node(self) -> None:
        """Publish a last report, let subscribers acknowledge what is out, then destroy;
        with keep_participant (run_node ends the node's own process next) only the endpoints
        (middleware.FASTDDS_DELETE_DEADLOCK)."""
        with self.callback_lock:
            if self.context.ok():
                self.report()
                deadline = time.monotonic() + ACK_TIMEOUT_S
                for publisher in self._counted:
                    left = max(0.0, deadline - time.monotonic())
                    publisher.wait_for_all_acked(Duration(nanoseconds=int(left * 1e9)))
        if self.estop_guard is not None:
            self.estop_guard.stop(destroy_node=not self.keep_participant)
        if self.keep_participant:
            destroy_endpoints_only(self)
        else:
            super().destroy_node()

    def subscribe(self, message_type: type, topic: TopicSpec, callback: Callable,
                  raw: bool = False):
        """A consumer's subscription to a contract topic, in a callback group of its own.

        raw: the callback gets the CDR bytes (decode them with uwr_msgs_json.cdr).
        """
        return self.create_subscription(message_type, topic.endpoint_name, callback,
                                        qos_profile(topic, 'consumer'),
                                        callback_group=MutuallyExclusiveCallbackGroup(),
                                        raw=raw)

    def every(self, period: float, callback: Callable, steady: bool = False):
        """A timer of its own callback group, on the ROS clock or (steady) on wall time."""
        return self.create_timer(period, callback, callback_group=MutuallyExclusiveCallbackGroup(),
                                 clock=Clock(clock_type=ClockType.STEADY_TIME) if steady else None)



class CountedPublisher:
    """An rclpy publisher that counts its messages in a node-wide Counter by topic."""

    def __init__(self, publisher, topic: str, counter: Dict[str, int]) -> None:
        """Wrap publisher."""
        self.inner = publisher
        self._topic = topic
        self._counter = counter

    def publish(self, message) -> None:
        """Publish and count."""
        self.inner.publish(message)
        self._counter[self._topic] += 1

    def __getattr__(self, name: str):
        """Everything else is the rclpy publisher's."""
        return getattr(self.inner, name)
