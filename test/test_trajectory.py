"""The cosine reference path and the excitation path."""

import math

import numpy as np
import pytest

from uwr_control.errors import ConfigError
from uwr_control.trajectory import (
    CosinePath,
    ExcitationPath,
    Reference,
    SweepSettings,
    make_path,
)


def test_values_and_derivatives_are_consistent():
    path = CosinePath(amplitude=0.25, period=10.0)
    times = np.linspace(0.5, 9.5, 50)
    step = 1e-5
    for t in times:
        here = path.sample(t)
        ahead, behind = path.sample(t + step), path.sample(t - step)
        assert here.x_d == pytest.approx(0.25 * (1.0 - math.cos(2.0 * math.pi * t / 10.0)))
        assert here.xdot_d == pytest.approx((ahead.x_d - behind.x_d) / (2 * step), abs=1e-8)
        assert here.xddot_d == pytest.approx((ahead.xdot_d - behind.xdot_d) / (2 * step),
                                             abs=1e-7)


def test_rest_before_start_and_after_the_last_period():
    path = CosinePath(start_time=2.0, periods=1, period=4.0)
    assert path.sample(1.0) == Reference()
    assert path.sample(6.5) == Reference()
    assert path.sample(4.0).x_d == pytest.approx(0.5)
    assert path.end_time == 6.0
    assert CosinePath().end_time == math.inf


@pytest.mark.parametrize('kwargs, match', [
    ({'period': 0.0}, 'period must be within'),
    ({'amplitude': math.nan}, 'amplitude must be finite'),
    ({'periods': -1}, 'periods must be within'),
    ({'periods': 1.5}, 'periods must be an integer'),
])
def test_bad_parameters_are_refused(kwargs, match):
    with pytest.raises(ConfigError, match=match):
        CosinePath(**kwargs)


def test_the_excitation_path_sweeps_both_ways_over_a_range_of_speeds_on_the_segment():
    """Cycles of 10, 6.3, 4 s back to back: x in [0, 2A], continuous position and velocity,
    each cycle's peak speed 2 pi A / T_i, both directions; then the next sweep, or rest."""
    path = make_path(CosinePath(periods=2), SweepSettings('excitation'))
    assert path.cycle_periods == pytest.approx((10.0, math.sqrt(40.0), 4.0))
    assert path.end_time == pytest.approx(2 * sum(path.cycle_periods))
    t = np.arange(0.0, path.end_time + 1.0, 1e-3)
    x, v, a = np.array([path.sample(time) for time in t]).T
    assert x.min() >= 0.0 and x.max() == pytest.approx(0.5, abs=1e-6)
    assert np.max(np.abs(np.diff(x))) < 1e-3 and np.max(np.abs(np.diff(v))) < 2e-3
    np.testing.assert_allclose(np.gradient(x, t)[1:-1], v[1:-1], atol=2e-3)
    starts = np.cumsum((0.0, *path.cycle_periods[:-1]))
    for start, period in zip(starts, path.cycle_periods):
        inside = (t >= start) & (t < start + period)
        assert v[inside].max() == pytest.approx(2 * math.pi * 0.25 / period, rel=1e-4)
        assert v[inside].min() == pytest.approx(-2 * math.pi * 0.25 / period, rel=1e-4)
    assert path.sample(path.end_time + 0.5) == Reference()
    assert make_path(CosinePath(), SweepSettings()) == CosinePath()


@pytest.mark.parametrize('kwargs, match', [
    (dict(path='zigzag'), 'path must be one of cosine, excitation'),
    (dict(sweep_cycles=0), 'sweep_cycles must be within'),
    (dict(fastest_period=0.0), 'fastest_period must be within')])
def test_bad_sweep_settings_are_refused(kwargs, match):
    with pytest.raises(ConfigError, match=match):
        SweepSettings(**kwargs)


def test_a_fastest_period_longer_than_the_period_is_refused():
    with pytest.raises(ConfigError, match='fastest_period must be within'):
        ExcitationPath(CosinePath(period=2.0), fastest_period=4.0)
