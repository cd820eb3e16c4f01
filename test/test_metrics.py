"""Latency bookkeeping of the plant-side nodes: round trips by stamp and their percentiles."""

import random

import pytest

from uwr_control.metrics import LatencyTracker, latency_percentiles


@pytest.mark.parametrize('count', [1, 2, 3, 10, 99, 100, 101, 1000, 10_000])
def test_percentiles_are_the_order_statistics_of_the_samples(count):
    samples = [random.Random(count).expovariate(1e3) for _ in range(count)]
    ordered = sorted(samples)

    def order_statistic(q):
        return ordered[min(count - 1, int(q * count))]
    assert latency_percentiles(samples) == {
        'latency_p50_s': order_statistic(0.50), 'latency_p90_s': order_statistic(0.90),
        'latency_p99_s': order_statistic(0.99), 'latency_max_s': ordered[-1]}


def test_no_samples_give_no_percentiles():
    assert latency_percentiles([]) == {}
    assert LatencyTracker().percentiles() == {}


def test_a_round_trip_is_matched_by_stamp_whatever_the_order():
    tracker = LatencyTracker()
    tracker.sent(10, now=1.0)
    tracker.sent(20, now=2.0)
    assert tracker.answered(20, now=2.5) == pytest.approx(0.5)
    assert tracker.answered(10, now=3.0) == pytest.approx(2.0)
    assert tracker.answered(10, now=4.0) is None  # answered already
    assert tracker.answered(30, now=4.0) is None  # never sent
    assert list(tracker.samples) == pytest.approx([0.5, 2.0])


def test_only_the_newest_pending_stamps_and_trips_are_kept():
    tracker = LatencyTracker(pending=2, kept=3)
    for stamp in range(4):
        tracker.sent(stamp, now=float(stamp))
    assert tracker.answered(0, now=9.0) is None  # forgotten: two newer were pending
    assert tracker.answered(3, now=4.0) == pytest.approx(1.0)
    for stamp in range(10, 14):
        tracker.sent(stamp, now=0.0)
        tracker.answered(stamp, now=float(stamp))
    assert list(tracker.samples) == [11.0, 12.0, 13.0]
