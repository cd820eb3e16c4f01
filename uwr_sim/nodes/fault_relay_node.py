"""uwr_fault_relay: passes one contract topic on with drops, duplicates, reordering and delays.

Wiring: remap the publisher of `topic` to `<topic>/pre_fault`
(`-r /uwr/state:=/uwr/state/pre_fault`); the relay subscribes there and publishes `topic`
with the contract's QoS, so every consumer sees the faulted stream. The bytes go on
untouched (raw CDR): only their timing and number change. Diagnostics count every fault
injected.
"""

import time
from typing import Optional

from diagnostic_msgs.msg import DiagnosticArray
from rcl_interfaces.msg import SetParametersResult

from uwr_msgs_json import contract
from uwr_msgs_json.ros.diagnostics import diagnostic_array
from uwr_msgs_json.ros.messages import message_class
from uwr_msgs_json.ros.parameters import declare_settings, settings_from_node
from uwr_msgs_json.ros.qos import qos_profile
from uwr_msgs_json.ros.run import run_node
from uwr_msgs_json.ros.serialized_node import SerializedNode, serialized
from uwr_sim.faults import COUNTED, FAULTS, FaultInjector, FaultRates, RelaySettings

__all__ = ['FaultRelay', 'PRE_FAULT_SUFFIX', 'main']

#: The relay's input is the faulted topic's name with this suffix.
PRE_FAULT_SUFFIX = '/pre_fault'
#: How long the relay waits after its output matched the consumer's subscription [s].
CONSUMER_SETTLE_S = 0.5


class FaultRelay(SerializedNode):
    """Relays `topic` from `topic`/pre_fault through a FaultInjector."""

    def __init__(self, **kwargs) -> None:
        """Declare parameters, check the topic is the contract's, wire input and output."""
        super().__init__('uwr_fault_relay', **kwargs)
        declare_settings(self, RelaySettings)
        declare_settings(self, FaultRates)
        relay = settings_from_node(self, RelaySettings)
        self.spec = spec = contract.TOPICS[relay.topic]
        self._consumer = relay.consumer  # '' once it listens (or none is waited for)
        self._matched_at: Optional[float] = None
        self.injector = FaultInjector(settings_from_node(self, FaultRates))
        self.add_on_set_parameters_callback(self._on_set_parameters)
        message_type = message_class(spec.type_name)
        self._output = self.publisher(message_type, spec)
        self._diagnostics_pub = self.publisher(DiagnosticArray, contract.DIAGNOSTICS)
        live = qos_profile(spec, 'consumer')  # volatile: a (re)started relay sends no history
        live.depth = spec.qos.depth
        self.create_subscription(message_type, spec.endpoint_name + PRE_FAULT_SUFFIX,
                                 self._on_message,
                                 live, raw=True)
        self.every(0.001, self._release, steady=True)
        self.every(1.0, self.report, steady=True)

    def _on_set_parameters(self, changes) -> SetParametersResult:
        try:
            rates = settings_from_node(self, FaultRates, changes=changes)
        except ValueError as error:
            return SetParametersResult(successful=False, reason=str(error))
        self.injector.rates = rates  # the draws go on from the same generator
        return SetParametersResult(successful=True)

    @serialized
    def _on_message(self, data: bytes) -> None:
        if self._consumer and not self._consumer_listens():
            self.injector.counts['before_consumer'] += 1
            return
        for out in self.injector.offer(time.monotonic_ns(), data):
            self._output.publish(out)

    def _consumer_listens(self) -> bool:
        """Whether the consumer has listened for CONSUMER_SETTLE_S: its subscription in the
        graph and every subscription seen matched by the output; then a while more, for the
        consumer's side of the match (a volatile reader drops what came before it)."""
        seen = self.get_subscriptions_info_by_topic(self._output.topic_name)
        now = time.monotonic()
        if not any(info.node_name == self._consumer for info in seen) or \
                self._output.get_subscription_count() < len(seen):
            self._matched_at = None
            return False
        if self._matched_at is None:
            self._matched_at = now
        if now - self._matched_at < CONSUMER_SETTLE_S:
            return False
        self._consumer = ''
        return True

    @serialized
    def _release(self) -> None:
        for out in self.injector.due(time.monotonic_ns()):
            self._output.publish(out)

    @serialized
    def report(self) -> None:
        counts = self.injector.counts
        faults = sum(counts[COUNTED[fault]] for fault in FAULTS)
        self._diagnostics_pub.publish(diagnostic_array(
            self, f'uwr_fault_relay: {self.spec.name}', 'WARN' if faults else 'OK',
            f'{faults} faults injected into {counts["received"]} messages', dict(counts)))


def main(args=None) -> int:
    """Run uwr_fault_relay."""
    return run_node(FaultRelay, args)
