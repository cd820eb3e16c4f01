"""Joins a closed loop's states, commands and statuses by stamp and computes its metrics.

Used by the ROS launcher's monitor (and by bag analysis): the same metrics as the offline
experiment, from what went over the wire.
"""

from typing import Dict, Optional

from uwr_control.metrics import tracking_metrics
from uwr_control.trajectory import Path
from uwr_msgs_json.codec import CommandSample, StateSample

__all__ = ['LoopLog']


class LoopLog:
    """States, commands and saturation flags keyed by stamp [ns]; the first of each wins."""

    def __init__(self, path: Path, origin_ns: int = 0,
                 end_ns: Optional[int] = None) -> None:
        """Errors are measured against path, whose time 0 is origin_ns of ROS time.

        answered_count counts the answered stamps in [origin_ns, end_ns) as they come;
        latest_answered_ns is the latest answered stamp of all (None before the first).
        """
        self.path = path
        self.origin_ns = origin_ns
        self.end_ns = end_ns
        self.states: Dict[int, StateSample] = {}
        self.commands: Dict[int, CommandSample] = {}
        self.saturated: Dict[int, bool] = {}
        self.duplicates = 0
        self.answered_count = 0
        self.latest_answered_ns: Optional[int] = None

    def add_state(self, sample: StateSample) -> None:
        """Record a state sample."""
        if sample.stamp_ns in self.states:
            self.duplicates += 1
            return
        self.states[sample.stamp_ns] = sample
        if sample.stamp_ns in self.commands:
            self._count(sample.stamp_ns)

    def add_command(self, sample: CommandSample) -> None:
        """Record a command (watchdog zero commands should not be given here)."""
        if sample.stamp_ns in self.commands:
            self.duplicates += 1
            return
        self.commands[sample.stamp_ns] = sample
        if sample.stamp_ns in self.states:
            self._count(sample.stamp_ns)

    def _count(self, stamp_ns: int) -> None:
        if self.latest_answered_ns is None or stamp_ns > self.latest_answered_ns:
            self.latest_answered_ns = stamp_ns
        if stamp_ns >= self.origin_ns and (self.end_ns is None or stamp_ns < self.end_ns):
            self.answered_count += 1

    def add_saturated(self, stamp_ns: int, saturated: bool) -> None:
        """Record the controller's saturation flag for the sample at stamp_ns."""
        self.saturated.setdefault(stamp_ns, saturated)

    def answered(self, start_ns: int = 0, end_ns: Optional[int] = None) -> list:
        """Stamps in [start_ns, end_ns) that have both a state and a command, in order."""
        return sorted(stamp for stamp in self.states.keys() & self.commands.keys()
                      if stamp >= start_ns and (end_ns is None or stamp < end_ns))

    def metrics(self, start_ns: int = 0, end_ns: Optional[int] = None) -> dict:
        """tracking_metrics over the answered samples in [start_ns, end_ns)."""
        stamps = self.answered(start_ns, end_ns)
        errors = [self.states[stamp].x
                  - self.path.sample((stamp - self.origin_ns) * 1e-9).x_d for stamp in stamps]
        return tracking_metrics(errors, [self.commands[stamp].omega_ref for stamp in stamps],
                                [self.saturated.get(stamp, False) for stamp in stamps])
