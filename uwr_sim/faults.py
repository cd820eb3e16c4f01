"""Message faults for the reliability suite: drop, duplicate, reorder and delay at given rates.

Pure (no rclpy): uwr_fault_relay feeds it the bytes of one topic and sends on what it
returns. Each message gets at most one fault, drawn from a seeded generator, so a run's
fault counts are exactly what the consumers must report.
"""

import collections
import dataclasses
import heapq
import random
from typing import List, Optional, Tuple

from uwr_msgs_json import contract
from uwr_msgs_json.errors import ParameterError
from uwr_msgs_json.parameters import setting

__all__ = ['RelaySettings', 'FaultRates', 'FaultInjector', 'FAULTS', 'COUNTED']

#: The faults, in the order the draw tries them.
FAULTS = ('drop', 'duplicate', 'reorder', 'delay')
#: The count each fate is reported under.
COUNTED = {'pass': 'passed', 'drop': 'dropped', 'duplicate': 'duplicated',
           'reorder': 'reordered', 'delay': 'delayed'}


@dataclasses.dataclass(frozen=True)
class RelaySettings:
    """Which topic uwr_fault_relay faults (it reads <topic>/pre_fault)."""

    topic: str = setting(contract.STATE.name, 'contract topic to fault: '
                         + ', '.join(sorted(contract.TOPICS)), read_only=True)
    consumer: str = setting('', 'relay nothing until this node subscribes to the output (what '
                            'came before is counted as before_consumer); empty: at once',
                            read_only=True)

    def __post_init__(self) -> None:
        """Refuse a topic outside the contract."""
        if self.topic not in contract.TOPICS:
            raise ParameterError(f'topic must be one of {", ".join(sorted(contract.TOPICS))}, '
                                 f'got {self.topic!r}')


@dataclasses.dataclass(frozen=True)
class FaultRates:
    """Probability per message of each fault; a delayed message comes delay_s [s] late."""

    drop: float = dataclasses.field(default=0.0, metadata={
        'range': (0.0, 1.0), 'description': 'probability a message is dropped'})
    duplicate: float = dataclasses.field(default=0.0, metadata={
        'range': (0.0, 1.0), 'description': 'probability a message is sent twice'})
    reorder: float = dataclasses.field(default=0.0, metadata={
        'range': (0.0, 1.0),
        'description': 'probability a message is held back and sent after the next one'})
    delay: float = dataclasses.field(default=0.0, metadata={
        'range': (0.0, 1.0), 'description': 'probability a message is sent delay_s late'})
    delay_s: float = dataclasses.field(default=0.1, metadata={
        'range': (0.0, 60.0), 'description': 'how late a delayed message is sent [s]'})
    seed: int = dataclasses.field(default=0, metadata={
        'range': (0, 2 ** 31 - 1), 'description': 'seed of the fault draws'})

    def __post_init__(self) -> None:
        """Refuse rates outside [0, 1], or summing over 1, and a delay outside its range."""
        for name in FAULTS:
            value = getattr(self, name)
            if not 0.0 <= value <= 1.0:  # also refuses NaN
                raise ValueError(f'{name} must be a probability within [0, 1], got {value!r}')
        total = sum(getattr(self, name) for name in FAULTS)
        if total > 1.0 + 1e-12:
            raise ValueError(f'drop + duplicate + reorder + delay must be <= 1, got {total}')
        if not 0.0 <= self.delay_s <= 60.0:
            raise ValueError(f'delay_s must be within [0, 60] s, got {self.delay_s!r}')


class FaultInjector:
    """Decides each message's fate; offer() and due() return the bytes to send now, in order.

    A reordered message is held until the next message passes, so it arrives after a newer
    one (or, with none for delay_s, goes out then); a delayed one goes out delay_s later.
    counts['sent_late'] is how many went out behind a newer one: what a consumer that
    orders by stamp must count as out of order (a held or delayed message that nothing
    overtook - the next ones dropped, or none came in time - is not late).
    """

    def __init__(self, rates: FaultRates) -> None:
        """Draw faults at rates."""
        self.rates = rates
        self.counts = collections.Counter()
        self._random = random.Random(rates.seed)
        self._held: Optional[Tuple[int, int, bytes]] = None  # (release [ns], number, data)
        self._delayed: List[Tuple[int, int, bytes]] = []  # heap of (due [ns], number, data)
        self._newest_sent = 0  # arrival number of the newest message sent

    def _draw(self) -> str:
        roll, edge = self._random.random(), 0.0
        for name in FAULTS:
            edge += getattr(self.rates, name)
            if roll < edge:
                return name
        return 'pass'

    def _send(self, out: List[bytes], number: int, data: bytes) -> None:
        self.counts['sent'] += 1
        if number < self._newest_sent:
            self.counts['sent_late'] += 1
        self._newest_sent = max(self._newest_sent, number)
        out.append(data)

    def offer(self, now_ns: int, data: bytes) -> List[bytes]:
        """One message in; what to send now."""
        self.counts['received'] += 1
        number = self.counts['received']
        fault = self._draw()
        if fault == 'reorder' and self._held is not None:
            fault = 'pass'  # one held at a time: it must still go out after a newer one
        self.counts[COUNTED[fault]] += 1
        out = self.due(now_ns)
        if fault == 'drop':
            return out
        release_ns = now_ns + round(self.rates.delay_s * 1e9)
        if fault == 'reorder':
            self._held = (release_ns, number, data)
            return out
        if fault == 'delay':
            heapq.heappush(self._delayed, (release_ns, number, data))
            return out
        self._send(out, number, data)
        if fault == 'duplicate':
            self._send(out, number, data)
        if self._held is not None:  # the newer message is out: now the held one
            self._send(out, *self._held[1:])
            self._held = None
        return out

    def due(self, now_ns: int) -> List[bytes]:
        """Delayed messages whose time has come (and a held one waiting too long)."""
        out: List[bytes] = []
        while self._delayed and self._delayed[0][0] <= now_ns:
            self._send(out, *heapq.heappop(self._delayed)[1:])
        if self._held is not None and self._held[0] <= now_ns:
            self._send(out, *self._held[1:])
            self._held = None
        return out
