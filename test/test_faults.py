"""uwr_sim.faults: each message gets at most one fault at the drawn rates, reordered and
delayed messages always arrive after a newer one, and bad rates are refused."""

import math

import pytest

from uwr_sim.faults import FaultInjector, FaultRates

MS = 1_000_000


def _run(rates: FaultRates, count: int = 20_000):
    """Offer count numbered messages 10 ms apart; return what came out, in order."""
    injector = FaultInjector(rates)
    out = []
    for index in range(count):
        out += injector.offer(index * 10 * MS, index.to_bytes(4, 'little'))
    out += injector.due(10 ** 18)  # everything still held or delayed
    return injector.counts, [int.from_bytes(data, 'little') for data in out]


def test_counts_match_the_rates_and_what_comes_out():
    rates = FaultRates(drop=0.1, duplicate=0.05, reorder=0.05, delay=0.05, delay_s=0.035)
    counts, out = _run(rates)
    assert counts['received'] == 20_000
    assert sum(counts[key] for key in ('passed', 'dropped', 'duplicated', 'reordered',
                                       'delayed')) == 20_000
    for key, rate in (('dropped', 0.1), ('duplicated', 0.05), ('reordered', 0.05),
                      ('delayed', 0.05)):
        assert abs(counts[key] / 20_000 - rate) < 0.01, key
    assert len(out) == counts['sent'] == 20_000 - counts['dropped'] + counts['duplicated']
    assert len(set(out)) == 20_000 - counts['dropped']  # nothing invented, nothing lost twice


def test_every_late_message_arrives_after_a_newer_one():
    # delayed by 10 periods: a newer message gets through first unless all 10 are faulted
    rates = FaultRates(reorder=0.1, delay=0.1, delay_s=0.1)
    counts, out = _run(rates)
    newest, late = -1, 0
    for number in out:
        if number < newest:
            late += 1
        newest = max(newest, number)
    assert late == counts['sent_late'] == counts['reordered'] + counts['delayed']


def test_sent_late_counts_only_what_a_newer_message_overtook():
    # delayed by 1.5 periods while half the messages are dropped: often nothing overtakes
    counts, out = _run(FaultRates(drop=0.5, reorder=0.1, delay=0.2, delay_s=0.015))
    newest, late = -1, 0
    for number in out:
        late += number < newest
        newest = max(newest, number)
    assert late == counts['sent_late']
    assert 0 < late < counts['reordered'] + counts['delayed']


def test_duplicates_follow_their_original_and_the_draws_repeat_with_the_seed():
    counts, out = _run(FaultRates(duplicate=0.2, seed=7))
    assert sum(1 for a, b in zip(out, out[1:]) if a == b) == counts['duplicated']
    assert _run(FaultRates(duplicate=0.2, seed=7)) == (counts, out)
    assert _run(FaultRates(duplicate=0.2, seed=8))[1] != out


def test_a_delayed_message_waits_delay_s():
    injector = FaultInjector(FaultRates(delay=1.0, delay_s=0.05))
    assert injector.offer(0, b'a') == []
    assert injector.due(49 * MS) == []
    assert injector.due(50 * MS) == [b'a']


def test_a_held_message_goes_out_after_delay_s_without_a_successor():
    injector = FaultInjector(FaultRates(reorder=1.0, delay_s=0.02))
    assert injector.offer(0, b'a') == []
    assert injector.due(19 * MS) == []
    assert injector.due(20 * MS) == [b'a']


@pytest.mark.parametrize('fields, match', [
    ({'drop': -0.1}, 'drop must be a probability'),
    ({'duplicate': 1.5}, 'duplicate must be a probability'),
    ({'reorder': math.nan}, 'reorder must be a probability'),
    ({'delay': math.inf}, 'delay must be a probability'),
    ({'drop': 0.6, 'delay': 0.6}, 'must be <= 1'),
    ({'delay_s': -1.0}, 'delay_s must be within'),
    ({'delay_s': math.nan}, 'delay_s must be within'),
])
def test_bad_rates_are_refused_with_a_reason(fields, match):
    with pytest.raises(ValueError, match=match):
        FaultRates(**fields)
