"""uwr_sim.plant_side: the plant side's rules once (the sim node, the bridge and the emulator
call them): command order, the lockstep schedule, the realtime clock, the fail-safe."""

import math

import pytest

from uwr_msgs_json.codec import CommandSample
from uwr_msgs_json.errors import ParameterError
from uwr_sim.plant_side import CommandHold, Lockstep, PlantSide, RealtimeClock


def test_commands_are_taken_in_order_once_and_watchdog_zeros_always():
    side = PlantSide('realtime', 10_000_000)
    side.state_sent(10, wall=1.0)
    assert side.accept(CommandSample(10, 5.0), False, wall=1.002)
    assert not side.accept(CommandSample(10, 5.0), False, wall=1.003)  # a copy
    assert not side.accept(CommandSample(5, 4.0), False, wall=1.004)  # overtaken
    assert side.accept(CommandSample(1, 0.0), True, wall=1.005)  # watchdog: its own clock
    assert dict(side.counts) == {'states': 1, 'commands': 1, 'duplicate_commands': 1,
                                 'out_of_order_commands': 1, 'watchdog_commands': 1}
    assert side.latency.samples[0] == 1.002 - 1.0
    side.state_sent(3, wall=2.0)  # time went back (a restarted station): order afresh
    assert side.accept(CommandSample(3, 1.0), False, wall=2.001)


def test_the_fail_safe_times_out_on_commands_not_on_time_alone():
    hold = CommandHold(0.25)
    assert not hold.expired(100.0)  # nothing held yet
    assert hold.received(50.0, wall=1.0) and not hold.received(50.0, wall=1.2)
    assert not hold.expired(1.45)  # 0.25 s after the last command: not yet
    assert hold.expired(1.46)
    hold.trip()
    assert hold.value == 0.0 and hold.trips == 1 and not hold.expired(5.0)  # zero stays zero


def test_a_trip_keeps_the_check_before_it_and_the_one_that_tripped():
    """The fail-safe's timing on its own clock: it tripped at its first check past the
    timeout after the last command (a stalled check comes late, never early)."""
    hold = CommandHold(0.25)
    hold.received(50.0, wall=1.0)
    assert not hold.check(1.2) and not hold.check(1.24)
    assert hold.check(1.9)  # a stalled process: its next check came 0.66 s later
    hold.trip()
    assert hold.trip_checks == [(1.24, 1.9, 1.0)]
    hold.received(20.0, wall=3.0)
    assert hold.check(3.3)  # a first check after the command, past the timeout
    hold.trip()
    assert hold.trip_checks[-1] == (1.9, 3.3, 3.0) and hold.trips == 2
    untracked = CommandHold(0.25)  # tripped with no check: nothing to report
    untracked.received(1.0, wall=0.0)
    untracked.trip()
    assert untracked.trip_checks == [] and untracked.trips == 1


def test_lockstep_awaits_each_step_resends_when_overdue_and_ends_the_run():
    lockstep = Lockstep(10_000_000, total_steps=2, step_timeout_s=1.0)
    lockstep.start(wall=10.0)
    lockstep.sent(lockstep.next_stamp_ns(), wall=10.0)
    assert lockstep.resend_due(10.5) is None and lockstep.resend_due(11.0) == 0
    assert not lockstep.answers(10_000_000) and lockstep.answers(0)
    assert not lockstep.advance(wall=11.2) and lockstep.next_stamp_ns() == 10_000_000
    assert lockstep.resend_due(20.0) is None  # nothing sent since: nothing awaited
    lockstep.sent(10_000_000, wall=11.3)
    assert lockstep.advance(wall=12.0)  # the second and last step
    assert lockstep.finished and lockstep.run_wall_s == 2.0
    assert not lockstep.answers(20_000_000) and lockstep.resend_due(99.0) is None


def test_the_realtime_clock_sets_the_scenario_time_and_counts_late_ticks():
    clock = RealtimeClock(10_000_000, origin_ns=4_000_000_000)
    assert clock.scenario_time(5_000_000_000) == 1.0
    assert clock.advance(5_010_000_000) == 10_000_000 * 1e-9 and clock.late_ticks == 0
    assert clock.advance(5_025_000_000) == 15_000_000 * 1e-9 and clock.late_ticks == 0  # 1.5 T
    assert clock.advance(5_041_000_000) == 16_000_000 * 1e-9 and clock.late_ticks == 1
    assert clock.late_periods == 1  # 1.6 periods: one without its sample
    clock.advance(5_091_000_000)  # 5 periods in one tick: 4 without
    assert clock.late_ticks == 2 and clock.late_periods == 5
    assert clock.advance(5_041_000_000) == 0.0  # the clock did not move on
    assert clock.elapsed_steps(5_041_000_000) == 4
    assert RealtimeClock(10_000_000).scenario_time(123) == 0.0  # no origin: the first tick


def test_the_origin_moves_only_before_it_came_and_only_to_a_time_to_come():
    clock = RealtimeClock(10_000_000, origin_ns=100_000_000_000)  # a provisional origin
    assert clock.move_origin(50_000_000_000, now_ns=9_000_000_000) is None  # no tick yet
    clock.scenario_time(10_000_000_000)
    clock.advance(10_010_000_000)
    # the scenario time of the last tick under the new origin: the plant is put there
    assert clock.move_origin(11_000_000_000, now_ns=10_015_000_000) == pytest.approx(-0.99)
    assert clock.origin_ns == 11_000_000_000
    with pytest.raises(ParameterError, match='has passed already'):
        clock.move_origin(10_000_000_000, now_ns=10_020_000_000)
    assert clock.move_origin(11_000_000_000, now_ns=12_000_000_000) is not None  # the same
    with pytest.raises(ParameterError, match='has started already'):  # it came: it stays
        clock.move_origin(13_000_000_000, now_ns=12_000_000_000)
    assert clock.origin_ns == 11_000_000_000
    with pytest.raises(ParameterError, match='has started already'):  # none: the first tick
        RealtimeClock(10_000_000).move_origin(13_000_000_000, now_ns=12_000_000_000)


def test_the_diagnostics_carry_the_fail_safe_late_ticks_and_pace():
    side = PlantSide('lockstep', 10_000_000, total_steps=1)
    side.lockstep.start(wall=0.0)
    side.lockstep.sent(0, wall=0.0)
    side.lockstep.advance(wall=0.5)
    side.hold.received(3.0, wall=0.0)
    side.hold.check(0.125)
    assert side.hold.check(0.5)
    side.hold.trip()
    side.clock.late_ticks, side.clock.late_periods = 2, 7
    assert side.values() == {'step': 1, 'command_timeouts': 1,
                             'last_trip_check_before_s': 0.125,
                             'last_trip_after_s': 0.5, 'late_ticks': 2, 'late_periods': 7,
                             'steps_per_s': 2.0}


def test_lockstep_commands_for_another_step_are_counted_and_watchdog_zeros_ignored():
    side = PlantSide('lockstep', 10_000_000, total_steps=5)
    side.lockstep.sent(0, wall=0.0)
    assert not side.answers_step(CommandSample(0, 0.0), True)  # a watchdog zero: no step
    assert not side.answers_step(CommandSample(10_000_000, 1.0), False)
    assert side.answers_step(CommandSample(0, 1.0), False)
    assert side.counts == {'unexpected_commands': 1}


def test_a_late_tick_is_integrated_in_control_periods_so_the_plant_stays_finite():
    """A stalled host (a realtime tick 2 s late) in one RK4 piece diverges the plant (seen:
    the sim node dead of a math domain error); in pieces of one period it is the plant of
    200 ordinary ticks."""
    from uwr_sim.closed_loop import PlantConfig, make_plant
    from uwr_sim.plant_side import advance_in_periods
    one_piece = make_plant(PlantConfig())
    with pytest.raises(ValueError):
        one_piece.advance(210.0, 2.0)
    late, ticked = make_plant(PlantConfig()), make_plant(PlantConfig())
    advance_in_periods(late, 210.0, 2.0, 0.01)
    for _ in range(200):
        ticked.advance(210.0, 0.01)
    assert late.state == pytest.approx(ticked.state, rel=1e-9)
    assert all(math.isfinite(value) for value in late.state)
    pieces = []

    class Recorder:
        def advance(self, omega_ref, duration):
            pieces.append(duration)
    advance_in_periods(Recorder(), 0.0, 0.0, 0.01)  # no time: no step
    advance_in_periods(Recorder(), 0.0, 0.0102, 0.01)  # an ordinary tick: one piece
    advance_in_periods(Recorder(), 0.0, 0.016, 0.01)  # over 1.5 periods: two
    assert pieces == [0.0102, 0.008, 0.008]
