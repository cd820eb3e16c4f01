"""Which reference a state sample uses: the point at its stamp, or between preview points."""

from bisect import bisect_left
from collections import deque
from typing import Optional

from uwr_control.trajectory import Reference
from uwr_msgs_json.codec import ReferenceWindow

__all__ = ['ReferenceBuffer', 'NEW', 'LATE', 'DUPLICATE']


#: What add() found a message to be.
NEW, LATE, DUPLICATE = 'new', 'late', 'duplicate'


class ReferenceBuffer:
    """Keeps the last reference messages received; looks up the reference for a sample time.

    Of the messages whose points span the time, the one with the newest stamp answers, so a
    message that arrives late (delayed, reordered) never overrides a newer one: with the
    point at exactly that time if it has one (lockstep: always), else by linear
    interpolation between the two points around it (realtime, where state and reference
    stamps differ). Messages are dropped oldest-received first, so after time jumps back
    the new messages are the ones kept.
    """

    def __init__(self, capacity: int = 16) -> None:
        """Keep at most capacity messages."""
        self._windows = deque(maxlen=capacity)
        self._newest_stamp_ns: Optional[int] = None

    def add(self, window: ReferenceWindow) -> str:
        """Add a decoded reference message; NEW, LATE (older than one kept) or DUPLICATE
        (a stamp kept already: not added)."""
        if any(kept.stamp_ns == window.stamp_ns for kept in self._windows):
            return DUPLICATE
        self._windows.append(window)
        if self._newest_stamp_ns is not None and window.stamp_ns < self._newest_stamp_ns:
            return LATE
        self._newest_stamp_ns = window.stamp_ns
        return NEW

    def lookup(self, t_ns: int) -> Optional[Reference]:
        """Return the reference at t_ns, or None when no message spans it."""
        spanning = [window for window in self._windows
                    if window.times_ns[0] <= t_ns <= window.times_ns[-1]]
        if not spanning:
            return None
        window = max(spanning, key=lambda candidate: candidate.stamp_ns)
        times = window.times_ns
        index = bisect_left(times, t_ns)
        if times[index] == t_ns:
            return Reference(*window.points[index])
        before, after = window.points[index - 1], window.points[index]
        weight = (t_ns - times[index - 1]) / (times[index] - times[index - 1])
        return Reference(*(a + weight * (b - a) for a, b in zip(before, after)))
