"""The launcher's node: the controller's status and the diagnostics into a LoopLog, the lockstep
start gate, the parameter changes of the run."""

import collections
import threading
import time
from typing import Dict, List

from diagnostic_msgs.msg import DiagnosticArray
from nav_msgs.msg import Odometry
from rcl_interfaces.msg import ParameterEvent
from rclpy.context import Context
from rclpy.parameter import parameter_value_to_python
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message
from std_msgs.msg import String

from uwr_control.loop_log import LoopLog
from uwr_msgs_json import cdr, contract, early_signals
from uwr_msgs_json.codec import CommandSample, StateSample
from uwr_msgs_json.errors import ContractError
from uwr_msgs_json.ros.lifecycle import LifecycleClient
from uwr_msgs_json.ros.qos import qos_profile
from uwr_msgs_json.ros.serialized_node import SerializedNode
from uwr_msgs_json.status import decode_status
from uwr_sim.launch.plan import MONITOR, NODES, SIM_DIAGNOSTIC
from uwr_sim.launch.processes import ros_arguments
from uwr_sim.node_set import MANAGED, RECORDER

__all__ = ['RECORDER_DIAGNOSTIC', 'RECORDED_PUBLISHERS', 'Monitor']


RECORDER_DIAGNOSTIC = contract.DIAGNOSTIC_NAMES[RECORDER]
#: Publishers the recorder must be matched with before the loop starts (one node each;
#: /diagnostics from the three nodes and the recorder itself).
RECORDED_PUBLISHERS = {**{topic.name: 1 for topic in contract.TOPICS.values()},
                       contract.DIAGNOSTICS.name: len(NODES) + 1}


class Monitor(SerializedNode):
    """Listens to the controller's status (it carries the state answered and the command)
    and to the diagnostics, and fills a LoopLog.

    Its callbacks only keep the serialized bytes, so it keeps up with the fastest loop;
    drain() decodes them in the caller's thread. It does not listen to the state and command
    themselves, so each has one reader fewer (a step costs one DDS delivery per reader).
    """

    def __init__(self, log: LoopLog, context: Context, wait_for_recorder: bool = False,
                 plant_diagnostic: str = SIM_DIAGNOSTIC, namespace: str = '') -> None:
        """Subscribe (raw) with the contract's QoS in the loop's namespace; start the loop
        once the managed nodes are brought up (brought_up) and the recorder is ready."""
        super().__init__(MONITOR, context=context,
                         namespace='/' + namespace, cli_args=ros_arguments(namespace))
        self.lifecycle = LifecycleClient(self, MANAGED, interrupted=early_signals.STOP.is_set)
        self.brought_up = threading.Event()
        self.log = log
        self.wait_for_recorder = wait_for_recorder
        self.plant_diagnostic = plant_diagnostic
        self.diagnostics: Dict[str, dict] = {}
        self.refused = 0
        self.received = collections.Counter()
        self._raw = {topic.name: collections.deque() for topic in self.TOPICS}
        self._topic_subscriptions = {}
        for topic in (contract.CONTROLLER_STATUS, contract.DIAGNOSTICS):
            self._subscribe(topic)
        self._gate = None
        self._arm_timer = self.every(0.01, self._arm)
        #: Parameters set during the run (`ros2 param set`, a Foxglove client's tuning):
        #: {stamp_ns, node, name, value} each, in order.
        self.parameter_changes: List[dict] = []
        self.create_subscription(ParameterEvent, '/parameter_events', self._on_parameters,
                                 QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE))

    def _on_parameters(self, event: ParameterEvent) -> None:
        if event.node.rsplit('/', 1)[-1] not in contract.NODE_NAMES:
            return
        for parameter in event.changed_parameters:
            self.parameter_changes.append({
                'stamp_ns': event.stamp.sec * 1_000_000_000 + event.stamp.nanosec,
                'node': event.node, 'name': parameter.name,
                'value': parameter_value_to_python(parameter.value)})

    def _subscribe(self, topic) -> None:
        keep = self._raw[topic.name].append
        self._topic_subscriptions[topic] = self.create_subscription(
            self.TOPICS[topic], topic.endpoint_name, lambda data, keep=keep: keep(data),
            qos_profile(topic, 'observer'), raw=True)

    def _arm(self) -> None:
        # In lockstep the sim starts once this node subscribes to the state (its
        # start_gate, waited for by name): do so (the gate) only when the controller is
        # active (its first answer is to the first state); with a recorder, also wait until
        # it is matched with every publisher of the loop. Once statuses flow, the gate has
        # done its work: drop it.
        if self._gate is None:
            if self.brought_up.is_set() and (not self.wait_for_recorder
                                             or self.recorder_ready()):
                self._gate = self.create_subscription(
                    Odometry, contract.STATE.endpoint_name, lambda data: None,
                    qos_profile(contract.STATE, 'observer'), raw=True)
        elif self._raw[contract.CONTROLLER_STATUS.name] or self.log.answered_count:
            self._arm_timer.cancel()
            self.destroy_subscription(self._gate)

    TOPICS = {contract.CONTROLLER_STATUS: String, contract.DIAGNOSTICS: DiagnosticArray}

    def drain(self) -> None:
        """Decode every message received so far into the log."""
        for topic, message_type in self.TOPICS.items():
            queue = self._raw[topic.name]
            while queue:
                self.received[topic.name] += 1
                try:
                    self._decode(topic, message_type, queue.popleft())
                except ContractError:
                    self.refused += 1

    def _decode(self, topic, message_type: type, data: bytes) -> None:
        if topic is contract.CONTROLLER_STATUS:
            status = decode_status(cdr.decode_string(data))
            if status['x'] is None:
                raise ContractError('controller status: version 2 carries no state')
            stamp = status['stamp_ns']
            self.log.add_state(StateSample(stamp, status['x'], status['xdot']))
            self.log.add_command(CommandSample(stamp, status['omega_ref']))
            self.log.add_saturated(stamp, status['saturated'])
        else:
            for status in deserialize_message(data, message_type).status:
                self.diagnostics[status.name] = {
                    'level': int.from_bytes(status.level, 'little'),
                    'message': status.message,
                    **{pair.key: pair.value for pair in status.values}}

    def recorder_ready(self, clock: bool = True) -> bool:
        """True once the recorder reports a match with every publisher of the loop (clock
        False: /clock aside, as realtime has none)."""
        values = self.diagnostics.get(RECORDER_DIAGNOSTIC, {})
        return all(int(values.get(f'publishers {topic}', 0)) >= count
                   for topic, count in RECORDED_PUBLISHERS.items()
                   if clock or topic != contract.CLOCK.name)

    def sim_done(self) -> bool:
        """True once the sim's diagnostics say its lockstep run is done."""
        self.drain()
        return '(done)' in self.diagnostics.get(self.plant_diagnostic, {}).get('message', '')

    def answered_past_end(self, grace_ns: int = 1_000_000_000) -> bool:
        """Realtime: True once a state stamped at or past the run's end is answered (the
        commands come in order, so every earlier answer is in), or grace_ns after the end."""
        self.drain()
        latest = self.log.latest_answered_ns
        return ((latest is not None and latest >= self.log.end_ns)
                or time.time_ns() > self.log.end_ns + grace_ns)

    def count_answered(self) -> int:
        """Drain, then count the samples answered so far (kept up as they come: O(1))."""
        self.drain()
        return self.log.answered_count
