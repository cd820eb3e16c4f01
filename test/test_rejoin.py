"""After a re-arm the tracked reference starts where the robot is and blends into the path:
no step in the error (the controller saturated at +210 rad/s toward a path 2 m away), and the
path itself once rejoin_time has passed."""

import math

import pytest

from uwr_control.control_loop import ControlLoop
from uwr_control.controllers import ControllerSettings, make_controller
from uwr_control.model import NominalModel
from uwr_control.rejoin import Rejoin
from uwr_control.trajectory import Reference
from uwr_msgs_json.codec import ReferenceWindow, StateSample
from uwr_msgs_json.parameters import MOTOR_SPEED_LIMIT


def _path(t: float) -> Reference:
    """A path that ran on while the robot was disarmed: 2 m ahead, moving."""
    return Reference(2.0 + 0.1 * math.sin(t), 0.1 * math.cos(t), -0.1 * math.sin(t))


def test_the_way_back_starts_at_the_robot_and_ends_on_the_path_smoothly():
    rejoin = Rejoin(4.0)
    rejoin.start()
    x0, v0 = 0.3, -0.05
    first = rejoin.apply(10.0, x0, v0, _path(10.0))
    assert first == pytest.approx(Reference(x0, v0, _path(10.0).xddot_d), abs=1e-12)
    dt = 1e-4
    previous = first
    for k in range(1, int(4.0 / dt) + 10):
        t = 10.0 + k * dt
        now = rejoin.apply(t, 0.0, 0.0, _path(t))
        # its velocity and acceleration are the derivatives of its position: no jump
        assert (now.x_d - previous.x_d) / dt == pytest.approx(
            0.5 * (now.xdot_d + previous.xdot_d), abs=1e-6)
        assert (now.xdot_d - previous.xdot_d) / dt == pytest.approx(
            0.5 * (now.xddot_d + previous.xddot_d), abs=1e-4)
        previous = now
    assert not rejoin.active and rejoin.apply(20.0, 0.0, 0.0, _path(20.0)) == _path(20.0)


def _loop(rejoin_time: float = 5.0) -> ControlLoop:
    return ControlLoop(make_controller(ControllerSettings(), NominalModel()), 0.1, rejoin_time)


def _answer(loop: ControlLoop, t: float, x: float):
    stamp = round(t * 1e9)
    loop.add_reference(ReferenceWindow(stamp, (stamp,), ((*_path(t),),)))
    loop.admit(stamp)
    return loop.offer(StateSample(stamp, x, 0.0))


def test_rearming_far_from_the_path_does_not_saturate():
    """Without the way back the first answers after re-arming 2 m behind are the motor
    limit; with it they are small and the error shrinks to the path's."""
    stepped = _loop()
    assert _answer(stepped, 30.0, 0.0).output.saturated  # what re-arming did before
    loop = _loop()
    loop.rearm()
    answers = [_answer(loop, 30.0 + k * 0.01, 0.0) for k in range(10)]
    assert all(not answer.output.saturated for answer in answers)
    assert abs(answers[0].output.omega_ref) < 0.5 * MOTOR_SPEED_LIMIT  # 64 rad/s: the blend's own
    assert loop.rejoin.active
    assert _answer(loop, 36.0, 0.0).reference == _path(36.0)  # back on the path
