"""The way back to the path after a re-arm: the reference the controller tracks starts where
the robot is and blends into the path, so re-arming never steps the command.

While disarmed the path runs on (the trajectory node keeps time), so on re-arm the robot can
be metres behind it. With e0 and edot0 the position and velocity errors at the first sample
after re-arming, the tracked reference is the path plus an offset

    d(t) = (e0 + edot0 t) (1 - b(t / T)),   b(s) = 10 s^3 - 15 s^4 + 6 s^5  (0 <= s <= 1)

that starts at the robot's position and velocity (zero error: no step) and reaches the path
with zero offset, velocity and acceleration after T = rejoin_time. Pure: no ROS.
"""

from typing import Optional

from uwr_control.trajectory import Reference

__all__ = ['Rejoin']


class Rejoin:
    """The offset from the path after a re-arm, for rejoin_time [s]; inactive until start()."""

    def __init__(self, rejoin_time: float) -> None:
        """rejoin_time: how long the way back to the path takes [s] (> 0)."""
        if not rejoin_time > 0.0:
            raise ValueError(f'rejoin_time must be > 0, got {rejoin_time!r}')
        self.rejoin_time = rejoin_time
        self._armed_again = False
        self._anchor: Optional[tuple] = None  # (t0, e0, edot0)

    @property
    def active(self) -> bool:
        """True from start() until the blend has reached the path."""
        return self._armed_again or self._anchor is not None

    def start(self) -> None:
        """Armed again: the next sample anchors the way back."""
        self._armed_again = True
        self._anchor = None

    def apply(self, t: float, x: float, xdot: float, reference: Reference) -> Reference:
        """The reference to track at t [s] for a sample (x, xdot) and the path's reference."""
        if self._armed_again:
            self._armed_again = False
            self._anchor = (t, x - reference.x_d, xdot - reference.xdot_d)
        if self._anchor is None:
            return reference
        t0, e0, edot0 = self._anchor
        T = self.rejoin_time
        tau = t - t0
        if tau >= T or tau < 0.0:
            self._anchor = None
            return reference
        s = tau / T
        b = s * s * s * (10.0 + s * (-15.0 + 6.0 * s))
        db = 30.0 * s * s * (1.0 - s) * (1.0 - s) / T
        ddb = 60.0 * s * (1.0 - s) * (1.0 - 2.0 * s) / (T * T)
        line = e0 + edot0 * tau
        offset = line * (1.0 - b)
        offset_dot = edot0 * (1.0 - b) - line * db
        offset_ddot = -2.0 * edot0 * db - line * ddb
        return Reference(reference.x_d + offset, reference.xdot_d + offset_dot,
                         reference.xddot_d + offset_ddot)
