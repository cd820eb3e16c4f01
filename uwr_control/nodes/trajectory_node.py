"""uwr_trajectory_node: publishes the reference path (cosine, or excitation) on /uwr/reference."""

import collections

from diagnostic_msgs.msg import DiagnosticArray
from rosgraph_msgs.msg import Clock as ClockMessage
from trajectory_msgs.msg import JointTrajectory

from uwr_control.trajectory import CosinePath, PreviewSettings, SweepSettings, make_path
from uwr_msgs_json import cdr, contract
from uwr_msgs_json.errors import ContractError
from uwr_msgs_json.ros.diagnostics import diagnostic_array
from uwr_msgs_json.ros.parameters import declare_settings, settings_from_node, time_origin_callback
from uwr_msgs_json.ros.run import run_node
from uwr_msgs_json.ros.serialized_node import SerializedNode, serialized
from uwr_msgs_json.time_base import check_origin_move, period_nanoseconds

__all__ = ['TrajectoryNode', 'main']


class TrajectoryNode(SerializedNode):
    """One reference per /clock step under sim time, else one per 1/rate_hz of ROS time.

    Each message holds preview_points points spaced preview_step apart, the first at its
    stamp; the path's own time is the ROS time minus time_origin, which may move while the
    path has not started (a launcher starts it once the loop is closed).
    """

    def __init__(self, **kwargs) -> None:
        """Declare parameters, build the path once, publish on clock steps or a timer."""
        super().__init__('uwr_trajectory_node', **kwargs)
        declare_settings(self, CosinePath, read_only=True)
        declare_settings(self, SweepSettings)
        declare_settings(self, PreviewSettings)
        self.path = make_path(settings_from_node(self, CosinePath),
                              settings_from_node(self, SweepSettings))
        preview = settings_from_node(self, PreviewSettings)
        self.step_ns = period_nanoseconds(preview.preview_step)
        self.offsets_ns = [j * self.step_ns for j in range(preview.preview_points)]
        origin = preview.time_origin
        self.origin_ns = (self.get_clock().now().nanoseconds if origin < 0
                          else round(origin * 1e9))
        self.counts = collections.Counter()
        self._last_stamp_ns = None
        self._publisher = self.publisher(JointTrajectory, contract.REFERENCE)
        self._diagnostics_pub = self.publisher(DiagnosticArray, contract.DIAGNOSTICS)
        if self.get_parameter('use_sim_time').value:
            self.subscribe(ClockMessage, contract.CLOCK, self._on_clock, raw=True)
        else:
            self.every(1.0 / preview.rate_hz, self._on_timer)
        self.every(1.0, self.report, steady=True)
        self.add_on_set_parameters_callback(time_origin_callback(self, self._move_origin))

    @serialized
    def _move_origin(self, origin_ns: int) -> None:
        """The path's time 0 moves to origin_ns [ns of ROS time] (it has not started)."""
        check_origin_move(self.origin_ns, origin_ns, self.get_clock().now().nanoseconds)
        self.origin_ns = origin_ns

    def reference_message(self, stamp_ns: int) -> bytes:
        """The reference message for stamp_ns [ns of ROS time], as CDR."""
        points = [self.path.sample((stamp_ns + offset - self.origin_ns) * 1e-9)
                  for offset in self.offsets_ns]
        return cdr.encode_reference(stamp_ns, self.offsets_ns, points)

    def _publish(self, stamp_ns: int) -> None:
        if stamp_ns == self._last_stamp_ns:
            return  # a republished clock step: its reference is out already
        if self._last_stamp_ns is not None and stamp_ns < self._last_stamp_ns:
            self.counts['clock_jumps_back'] += 1
            self.get_logger().warning('time went backwards: restarting the reference stream')
        self._last_stamp_ns = stamp_ns
        self._publisher.publish(self.reference_message(stamp_ns))
        self.counts['references'] += 1

    @serialized
    def _on_clock(self, data: bytes) -> None:
        try:
            stamp_ns = cdr.decode_clock(data)
        except ContractError as error:
            self.counts['rejected_clocks'] += 1
            self.warn_throttled('clock', f'clock refused: {error}')
            return
        self._publish(stamp_ns)

    @serialized
    def _on_timer(self) -> None:
        self._publish(self.get_clock().now().nanoseconds)

    @serialized
    def report(self) -> None:
        self._diagnostics_pub.publish(diagnostic_array(
            self, contract.DIAGNOSTIC_NAMES['uwr_trajectory_node'], 'OK',
            f'{self.counts["references"]} references', dict(self.counts)))


def main(args=None) -> int:
    """Run uwr_trajectory_node."""
    return run_node(TrajectoryNode, args)
