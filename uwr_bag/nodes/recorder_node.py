"""uwr_recorder: every contract topic (or the ones given, or all) into a rosbag2 MCAP bag.

Subscriptions are raw: the serialized CDR goes straight to the bag, with the receive time
as log time and the source time as publish time. Each callback drains everything its
subscription holds, so one executor wake-up writes a burst.
"""

import datetime
import importlib
import os
from typing import Dict, List, Optional, Tuple

from diagnostic_msgs.msg import DiagnosticArray
from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.exceptions import InvalidHandle
from rclpy.qos import QoSProfile

from uwr_bag.errors import BagError
from uwr_bag.recording import RecorderSettings
from uwr_bag.ros.qos import recording_profile, to_record
from uwr_bag.writer import BagWriter, WriterOptions
from uwr_msgs_json import contract
from uwr_msgs_json.ros.support import (
    SerializedNode,
    declare_settings,
    diagnostic_array,
    qos_profile,
    run_node,
    serialized,
    settings_from_node,
)

__all__ = ['RecorderNode', 'message_class', 'main']

DIAGNOSTIC_NAME = contract.DIAGNOSTIC_NAMES['uwr_recorder']


def message_class(type_name: str) -> type:
    """The Python message class of a package/msg/Type."""
    package, _, name = type_name.partition('/msg/')
    try:
        return getattr(importlib.import_module(f'{package}.msg'), name)
    except (ImportError, AttributeError, ValueError):
        raise BagError(f'{type_name}: no Python message class (is {package} installed?)') \
            from None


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
        self._log_ns: Dict[str, int] = {}  # bag topic -> the log time last written
        self.failure: Optional[str] = None
        self.closed_count = 0  # messages in the bag once it is closed
        self._recorded: Dict[str, Tuple[str, object]] = {}  # name -> (bag name, subscription)
        self._bag_names: set = set()  # topics in the bag (resolved names)
        self._matched: Dict[str, int] = {}
        self._diagnostics_pub = self.publisher(DiagnosticArray, contract.DIAGNOSTICS)
        self._discover()
        self.every(settings.discovery_period, self._discover, steady=True)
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
            elif name in graph and len(graph[name]) == 1:
                offered = [info.qos_profile for info in self.get_publishers_info_by_topic(name)]
                if offered:
                    self._record(name, graph[name][0], recording_profile(offered, self.depth),
                                 offered)

    def _record(self, name: str, type_name: str, qos: QoSProfile, offered,
                bag_name: Optional[str] = None) -> None:
        """Subscribe to name (a contract topic: its canonical name, counted under it) and
        write it as bag_name (default: name)."""
        bag_name = bag_name or name
        self._bag_names.add(bag_name)
        qos.depth = max(qos.depth, self.depth)
        self.writer.add_topic(bag_name, type_name, [to_record(profile) for profile in offered])
        holder = {}

        def on_message(data: bytes, info: dict) -> None:
            self._write(bag_name, holder['subscription'], data, info)
        events = SubscriptionEventCallbacks(message_lost=self._on_lost)
        holder['subscription'] = self.create_subscription(
            message_class(type_name), bag_name, on_message, qos, raw=True,
            event_callbacks=events)
        self._recorded[name] = (bag_name, holder['subscription'])

    def publisher_counts(self) -> Dict[str, int]:
        """Publishers matched per recorded topic."""
        return {name: subscription.get_publisher_count()
                for name, (_, subscription) in self._recorded.items()}

    def _on_lost(self, status) -> None:
        self.lost_in_transport += status.total_count_change

    # writing -----------------------------------------------------------------------------
    @serialized
    def _write(self, topic: str, subscription, data: bytes, info: dict) -> None:
        self._store(topic, data, info)
        for data, info in _drain(subscription):
            self._store(topic, data, info)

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
        written = self.writer.message_count if self.writer is not None else self.closed_count
        values = {'bag': os.path.abspath(self.path), 'messages_written': written,
                  'dropped': self.dropped, 'lost_in_transport': self.lost_in_transport}
        if self.writer is not None:
            values.update({f'topic {name}': topic.message_count
                           for name, topic in self.writer.topics.items()})
        values.update({f'publishers {name}': count
                       for name, count in self.publisher_counts().items()})
        if self.failure is not None:
            level, message = 'ERROR', f'not recording: {self.failure}'
        elif self.dropped or self.lost_in_transport:
            level, message = 'WARN', f'{self.dropped + self.lost_in_transport} messages lost'
        else:
            level, message = 'OK', f'recording: {written} messages'
        self._diagnostics_pub.publish(diagnostic_array(self, DIAGNOSTIC_NAME, level, message,
                                                       values))

    def close_bag(self) -> None:
        """Write what the subscriptions still hold, then close the bag (summary, metadata)."""
        with self.callback_lock:
            if self.writer is None:
                return
            for bag_name, subscription in self._recorded.values():
                for data, info in _drain(subscription):
                    self._store(bag_name, data, info)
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
        super().destroy_node()


def _drain(subscription):
    """Take every message the subscription holds (raw bytes and message info)."""
    try:
        with subscription.handle:
            while True:
                taken = subscription.handle.take_message(subscription.msg_type, True)
                if taken is None:
                    return
                yield taken
    except InvalidHandle:
        return


def main(args=None) -> int:
    """Run uwr_recorder."""
    return run_node(RecorderNode, args, executor_choice='single')  # its callbacks take info
