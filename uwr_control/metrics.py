"""Tracking metrics of a closed-loop run, shared by the offline experiment and bag analysis."""

import collections
import math
import time
from typing import Dict, Optional, Sequence

import numpy as np

__all__ = ['METRIC_KEYS', 'tracking_metrics', 'latency_percentiles', 'LatencyTracker']

METRIC_KEYS = ('rms_error_m', 'max_abs_error_m', 'control_total_variation',
               'saturated_fraction', 'steps')


def tracking_metrics(errors: Sequence[float], omega_refs: Sequence[float],
                     saturated: Sequence[bool]) -> dict:
    """Return RMS and max |e| [m], sum |dOmega_ref| [rad/s], saturated fraction and steps."""
    steps = len(errors)
    if steps == 0 or len(omega_refs) != steps or len(saturated) != steps:
        raise ValueError('errors, omega_refs and saturated must be non-empty and equally long')
    total_variation = sum(abs(b - a) for a, b in zip(omega_refs, omega_refs[1:]))
    return {
        'rms_error_m': math.sqrt(math.fsum(e * e for e in errors) / steps),
        'max_abs_error_m': max(abs(e) for e in errors),
        'control_total_variation': total_variation,
        'saturated_fraction': sum(1 for flag in saturated if flag) / steps,
        'steps': steps,
    }


def latency_percentiles(samples: Sequence[float]) -> dict:
    """p50, p90, p99 and max of latency samples [s] as latency_*_s keys ({} when none)."""
    if not len(samples):
        return {}
    values = np.fromiter(samples, dtype=float, count=len(samples))
    # the order statistics sorted() would give, by partition: a node reports every second,
    # and sorting 10 000 samples took ~1 ms of its loop
    picks = [min(len(values) - 1, int(q * len(values))) for q in (0.50, 0.90, 0.99)]
    p50, p90, p99, top = np.partition(values, picks + [len(values) - 1])[
        picks + [len(values) - 1]].tolist()
    return {'latency_p50_s': p50, 'latency_p90_s': p90, 'latency_p99_s': p99,
            'latency_max_s': top}


class LatencyTracker:
    """State sent at (stamp) -> its command received: the loop's round trip, by stamp."""

    def __init__(self, pending: int = 1000, kept: int = 10_000) -> None:
        """Remember the send times of the last `pending` stamps and the last `kept` trips."""
        self._sent: Dict[int, float] = {}
        self._pending = pending
        self.samples = collections.deque(maxlen=kept)

    def sent(self, stamp_ns: int, now: Optional[float] = None) -> None:
        """A state stamped stamp_ns went out (monotonic time now)."""
        self._sent[stamp_ns] = time.monotonic() if now is None else now
        if len(self._sent) > self._pending:
            self._sent.pop(next(iter(self._sent)))

    def answered(self, stamp_ns: int, now: Optional[float] = None) -> Optional[float]:
        """The command for stamp_ns came in: its latency [s], or None if unknown."""
        sent = self._sent.pop(stamp_ns, None)
        if sent is None:
            return None
        latency = (time.monotonic() if now is None else now) - sent
        self.samples.append(latency)
        return latency

    def percentiles(self) -> dict:
        """latency_percentiles of the trips so far."""
        return latency_percentiles(self.samples)
