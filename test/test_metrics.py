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


def test_the_loop_log_counts_answers_in_its_window_and_knows_the_latest_answer():
    """What the launcher waits on: answered_count in [origin, end), latest_answered_ns over
    all (a realtime run ends once a state at or past its end is answered)."""
    from uwr_control.loop_log import LoopLog
    from uwr_control.trajectory import CosinePath
    from uwr_msgs_json.codec import CommandSample, StateSample
    log = LoopLog(CosinePath(), origin_ns=100, end_ns=300)
    assert log.latest_answered_ns is None
    for stamp in (50, 100, 200, 300, 250):  # 50 and 300 outside the window
        log.add_state(StateSample(stamp, 0.0, 0.0))
    log.add_command(CommandSample(300, 1.0))
    assert (log.answered_count, log.latest_answered_ns) == (0, 300)
    for stamp in (50, 100, 250):
        log.add_command(CommandSample(stamp, 1.0))
    log.add_command(CommandSample(999, 1.0))  # no state yet: no answer
    assert (log.answered_count, log.latest_answered_ns) == (2, 300)
    assert log.answered(100, 300) == [100, 250]
    log.add_state(StateSample(100, 5.0, 0.0))  # a duplicate is counted, never replaces
    assert log.duplicates == 1 and log.states[100].x == 0.0
