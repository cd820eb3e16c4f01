"""Which reference a state sample uses: the point at its stamp, or between preview points."""

from bisect import bisect_left
from collections import deque
from typing import Optional

from uwr_control.trajectory import Reference
from uwr_msgs_json.codec import ReferenceWindow

__all__ = ['ReferenceBuffer']


class ReferenceBuffer:
    """Keeps the newest reference messages; looks up the reference for a sample time.

    The newest message whose points span the time answers: with the point at exactly that
    time if it has one (lockstep: always), else by linear interpolation between the two
    points around it (realtime, where state and reference stamps differ).
    """

    def __init__(self, capacity: int = 16) -> None:
        """Keep at most capacity messages."""
        self._windows = deque(maxlen=capacity)

    def add(self, window: ReferenceWindow) -> None:
        """Add a decoded reference message."""
        self._windows.append(window)

    def lookup(self, t_ns: int) -> Optional[Reference]:
        """Return the reference at t_ns, or None when no message spans it."""
        for window in reversed(self._windows):
            times = window.times_ns
            if not times[0] <= t_ns <= times[-1]:
                continue
            index = bisect_left(times, t_ns)
            if times[index] == t_ns:
                return Reference(*window.points[index])
            before, after = window.points[index - 1], window.points[index]
            weight = (t_ns - times[index - 1]) / (times[index] - times[index - 1])
            return Reference(*(a + weight * (b - a) for a, b in zip(before, after)))
        return None
