"""uwr_recorder: every contract topic (or the ones given, or all) into a rosbag2 MCAP bag.

Subscriptions are raw: the serialized CDR goes straight to the bag, with the receive time
as log time and the source time as publish time. No executor waits on them: a timer takes
what they all hold every TAKE_PERIOD_S and writes it in receive order. rclpy's executors
rebuild their wait set on every wake-up: woken once or twice per message, the recorder of a
100 Hz loop used more CPU than the loop's three nodes together.
Their QoS events (messages lost, incompatible QoS) are taken on the report timer, not
waited on either: with rmw_fastrtps an event in a wait set wakes it on every message.
"""

import datetime
import functools
import os
import time
from typing import Dict, List, NamedTuple, Optional

from diagnostic_msgs.msg import DiagnosticArray
from rclpy.callback_groups import CallbackGroup
from rclpy.event_handler import QoSSubscriptionEventType, SubscriptionEventCallbacks
from rclpy.exceptions import InvalidHandle
from rclpy.impl.implementation_singleton import rclpy_implementation
from rclpy.qos import QoSProfile, qos_policy_name_from_kind
from rclpy.subscription import Subscription

from uwr_bag.errors import BagError
from uwr_bag.recording import RecorderSettings
from uwr_bag.ros.qos import recording_profile, to_record
from uwr_bag.writer import BagWriter, WriterOptions
from uwr_msgs_json import contract
from uwr_msgs_json.errors import ContractError
from uwr_msgs_json.ros.diagnostics import diagnostic_array
from uwr_msgs_json.ros.messages import message_class
from uwr_msgs_json.ros.middleware import EXECUTOR_WITH_MESSAGE_INFO
from uwr_msgs_json.ros.parameters import declare_settings, settings_from_node
from uwr_msgs_json.ros.qos import qos_profile
from uwr_msgs_json.ros.run import run_node
from uwr_msgs_json.ros.serialized_node import SerializedNode, serialized

__all__ = ['RecorderNode', 'main']

DIAGNOSTIC_NAME = contract.DIAGNOSTIC_NAMES['uwr_recorder']
#: How often the recorder takes what its subscriptions hold [s]: the default history
#: (queue_depth 1000) holds one period of 100 000 messages a second on a topic, more than the
#: recorder writes (30 000 a second measured: benchmarks/bench_bag.py).
TAKE_PERIOD_S = 0.01


class _TakenOnATimer(CallbackGroup):
    """A group whose subscriptions no executor waits on: their node takes their messages."""

    def can_execute(self, entity) -> bool:
        """Anything but a subscription."""
        return not isinstance(entity, Subscription)

    def beginning_execution(self, entity) -> bool:
        """Anything but a subscription."""
        return not isinstance(entity, Subscription)

    def ending_execution(self, entity) -> None:
        """Nothing to release."""


class _Recorded(NamedTuple):
    """A recorded topic: its name in the bag, its subscription and the QoS events polled."""

    bag_name: str
    subscription: Subscription
    lost: object  # rcl events, taken by the recorder (never in a wait set)
    incompatible: object


class RecorderNode(SerializedNode):
    """Records topics as they are published; closes the bag when destroyed."""

    def __init__(self, **kwargs) -> None:
        """Declare parameters, open the bag, subscribe to what is known, watch the graph."""
        super().__init__('uwr_recorder', **kwargs)
        declare_settings(self, RecorderSettings)
        declare_settings(self, WriterOptions)
        settings = settings_from_node(self, RecorderSettings)
        self.path = settings.output or datetime.datetime.now(
            datetime.timezone.utc).strftime('uwr_bag_%Y%m%d-%H%M%S')
        self.writer: Optional[BagWriter] = BagWriter(self.path,
                                                     settings_from_node(self, WriterOptions))
        self.depth = settings.queue_depth
        self.wanted: List[str] = list(settings.topics)
        self.all_topics = settings.all_topics
        self.dropped = 0
        self.lost_in_transport = 0
        self.incompatible_qos = 0  # publishers refused for their QoS (none of theirs recorded)
        self._log_ns: Dict[str, int] = {}  # bag topic -> the log time last written
        self.failure: Optional[str] = None
        self.closed_count = 0  # messages in the bag once it is closed
        self._recorded: Dict[str, _Recorded] = {}  # by name (the contract's, if one of it)
        self._taken_on_a_timer = _TakenOnATimer()
        self._bag_names: set = set()  # topics in the bag (resolved names)
        self._skipped: set = set()  # graph topics of a type with no Python class here
        self._matched: Dict[str, int] = {}
        self._diagnostics_pub = self.publisher(DiagnosticArray, contract.DIAGNOSTICS)
        self._discover()
        self.every(settings.discovery_period, self._discover, steady=True)
        self.every(TAKE_PERIOD_S, self._take, steady=True)
        self.every(0.1, self._flush, steady=True)
        self.every(1.0, self.report, steady=True)
        self.get_logger().info(f'recording into {os.path.abspath(self.path)}')

    # subscriptions -----------------------------------------------------------------------
    @serialized
    def _discover(self) -> None:
        matched = self.publisher_counts()
        if matched != self._matched:  # tell at once (a launcher may be waiting for it)
            self._matched = matched
            self.report()
        graph = dict(self.get_topic_names_and_types())
        names = set(graph) if self.all_topics else set(self.wanted)
        for name in sorted(names - set(self._recorded) - self._bag_names):
            spec = contract.ALL_TOPICS.get(name)
            if spec is not None:  # in the bag as resolved here (a namespace, a remap)
                self._record(name, spec.type_name, qos_profile(spec, 'observer'),
                             [qos_profile(spec)], self.resolve_topic_name(spec.endpoint_name))
            elif name in graph and len(graph[name]) == 1 and name not in self._skipped:
                offered = [info.qos_profile for info in self.get_publishers_info_by_topic(name)]
                if not offered:
                    continue
                try:
                    self._record(name, graph[name][0], recording_profile(offered, self.depth),
                                 offered)
                except ContractError as error:  # another machine's type: the rest goes on
                    self._skipped.add(name)
                    self.get_logger().warning(f'{name}: not recorded: {error}')

    def _record(self, name: str, type_name: str, qos: QoSProfile, offered,
                bag_name: Optional[str] = None) -> None:
        """Subscribe to name (a contract topic: its canonical name, counted under it) and
        write it as bag_name (default: name)."""
        bag_name = bag_name or name
        message_type = message_class(type_name)  # before the bag names the topic
        self._bag_names.add(bag_name)
        qos.depth = max(qos.depth, self.depth)
        self.writer.add_topic(bag_name, type_name, [to_record(profile) for profile in offered])
        subscription = self.create_subscription(
            message_type, bag_name, functools.partial(self._untimed, bag_name), qos,
            raw=True, callback_group=self._taken_on_a_timer,
            event_callbacks=SubscriptionEventCallbacks(use_default_callbacks=False))
        # rclpy's EventHandler would put these in the wait set; rclpy has no public way to
        # take an event without one, so this is the handle its EventHandler itself wraps
        with subscription.handle:
            self._recorded[name] = _Recorded(bag_name, subscription, *(
                rclpy_implementation.EventHandle(subscription.handle, kind) for kind in (
                    QoSSubscriptionEventType.RCL_SUBSCRIPTION_MESSAGE_LOST,
                    QoSSubscriptionEventType.RCL_SUBSCRIPTION_REQUESTED_INCOMPATIBLE_QOS)))

    @serialized
    def _untimed(self, bag_name: str, data: bytes) -> None:
        # Only an executor that ignores callback groups (the EventsExecutor) calls this, and
        # it passes no message info: the time it came is the best there is.
        now = time.time_ns()
        self._store(bag_name, data, {'received_timestamp': now, 'source_timestamp': now})

    def publisher_counts(self) -> Dict[str, int]:
        """Publishers matched per recorded topic."""
        return {name: recorded.subscription.get_publisher_count()
                for name, recorded in self._recorded.items()}

    def _take_events(self) -> None:
        """Count messages DDS reports lost; warn of publishers with incompatible QoS."""
        for recorded in self._recorded.values():
            try:
                with recorded.lost:
                    lost = recorded.lost.take_event()
                with recorded.incompatible:
                    status = recorded.incompatible.take_event()
            except InvalidHandle:
                continue
            self.lost_in_transport += lost.total_count_change if lost is not None else 0
            if status is not None and status.total_count_change:
                self.incompatible_qos += status.total_count_change
                self.get_logger().warning(
                    f"a publisher on {recorded.bag_name} offers QoS incompatible with the "
                    f"recorder's: none of its messages are recorded (last incompatible "
                    f"policy: {qos_policy_name_from_kind(status.last_policy_kind)})")

    # writing -----------------------------------------------------------------------------
    @serialized
    def _take(self) -> None:
        """Write what every subscription holds, in the order it was received."""
        taken = [(info['received_timestamp'], index, recorded.bag_name, data, info)
                 for index, recorded in enumerate(self._recorded.values())
                 for data, info in _drain(recorded.subscription)]
        taken.sort(key=lambda item: item[:2])  # stable: a topic's own order kept on a tie
        for _, _, bag_name, data, info in taken:
            self._store(bag_name, data, info)

    def _store(self, topic: str, data: bytes, info: dict) -> None:
        if self.writer is None or self.failure is not None:
            self.dropped += 1
            return
        # Log time is the receive time, never going back on a topic: the samples of two
        # writers (four nodes' /diagnostics) are stamped in two transport threads, and the
        # reader may queue them a few microseconds out of that order (measured: 23 us).
        log_ns = max(info['received_timestamp'], self._log_ns.get(topic, 0))
        self._log_ns[topic] = log_ns
        try:
            self.writer.write(topic, log_ns, data, info['source_timestamp'],
                              info.get('publication_sequence_number') or 0)
        except (OSError, BagError) as error:
            self.dropped += 1
            self.failure = f'{error.__class__.__name__}: {error}'
            self.get_logger().error(f'writing {self.path} failed: {self.failure}')

    @serialized
    def _flush(self) -> None:
        if self.writer is not None and self.failure is None:
            if not os.path.isdir(self.path):  # someone removed it: say so, write no more
                self.failure = f'the bag folder {self.path} was removed'
                self.get_logger().error(f'writing {self.path} failed: {self.failure}')
                return
            try:
                self.writer.flush_if_due()
            except OSError as error:
                self.failure = f'{error.__class__.__name__}: {error}'
                self.get_logger().error(f'flushing {self.path} failed: {self.failure}')

    @serialized
    def report(self) -> None:
        """Publish messages written, per topic, and what was dropped or lost."""
        self._take_events()
        written = self.writer.message_count if self.writer is not None else self.closed_count
        values = {'bag': os.path.abspath(self.path), 'messages_written': written,
                  'dropped': self.dropped, 'lost_in_transport': self.lost_in_transport,
                  'incompatible_qos': self.incompatible_qos}
        if self.writer is not None:
            values.update({f'topic {name}': topic.message_count
                           for name, topic in self.writer.topics.items()})
        values.update({f'publishers {name}': count
                       for name, count in self.publisher_counts().items()})
        if self.failure is not None:
            level, message = 'ERROR', f'not recording: {self.failure}'
        elif self.dropped or self.lost_in_transport:
            level, message = 'WARN', f'{self.dropped + self.lost_in_transport} messages lost'
        elif self.incompatible_qos:
            level, message = 'WARN', (f'{self.incompatible_qos} publishers with incompatible '
                                      'QoS not recorded')
        else:
            level, message = 'OK', f'recording: {written} messages'
        self._diagnostics_pub.publish(diagnostic_array(self, DIAGNOSTIC_NAME, level, message,
                                                       values))

    def close_bag(self) -> None:
        """Write what the subscriptions still hold, then close the bag (summary, metadata)."""
        with self.callback_lock:
            if self.writer is None:
                return
            self._take()
            self._take_events()
            try:
                info = self.writer.close()
            except OSError as error:
                self.failure = f'{error.__class__.__name__}: {error}'
                self.get_logger().error(f'closing {self.path} failed: {self.failure}')
                return
            finally:
                self.closed_count = self.writer.message_count
                self.writer = None
            self.get_logger().info(
                f'bag {os.path.abspath(self.path)} closed: {info.message_count} messages on '
                f'{len(info.topics)} topics, {self.dropped} dropped, '
                f'{self.lost_in_transport} lost in transport')

    def destroy_node(self) -> None:
        """Close the bag first: SIGINT and SIGTERM always leave a finished bag."""
        self.close_bag()
        for recorded in self._recorded.values():
            recorded.lost.destroy_when_not_in_use()
            recorded.incompatible.destroy_when_not_in_use()
        super().destroy_node()


def _drain(subscription):
    """Take the messages the subscription holds (raw bytes and message info), at most twice
    its history depth: the most it can hold, and what came meanwhile. A take's work stays
    bounded, so a main thread found in take_message for seconds is blocked in it."""
    try:
        with subscription.handle:
            for _ in range(2 * subscription.qos_profile.depth):
                taken = subscription.handle.take_message(subscription.msg_type, True)
                if taken is None:
                    return
                yield taken
    except InvalidHandle:
        return


def main(args=None) -> int:
    """Run uwr_recorder."""
    return run_node(RecorderNode, args, executor_choice=EXECUTOR_WITH_MESSAGE_INFO)
