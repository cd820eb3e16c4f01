"""The cosine reference path."""

import math

import numpy as np
import pytest

from uwr_control.errors import ConfigError
from uwr_control.trajectory import CosinePath, Reference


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
