"""Encode and decode the contract's messages; every decode validates every field it reads.

Imports message classes only (no rclpy), so bag analysis and tests use it without a ROS graph.
"""

import math
from typing import List, NamedTuple, Sequence, Tuple

from builtin_interfaces.msg import Duration, Time
from nav_msgs.msg import Odometry
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from uwr_msgs_json.contract import (
    BODY_FRAME_ID,
    LIMITS,
    REFERENCE_JOINT,
    STATE_FRAME_ID,
    THRUSTER_JOINT,
)
from uwr_msgs_json.errors import ContractError

__all__ = [
    'StateSample', 'ThrusterSample', 'CommandSample', 'ReferenceWindow',
    'time_to_ns', 'ns_to_time', 'encode_state', 'decode_state', 'encode_thruster_state',
    'decode_thruster_state', 'encode_command', 'decode_command', 'encode_reference',
    'decode_reference', 'encode_clock', 'check_value',
]


class StateSample(NamedTuple):
    """A vehicle state sample: stamp [ns], x [m], xdot [m/s]."""

    stamp_ns: int
    x: float
    xdot: float


class ThrusterSample(NamedTuple):
    """A thruster state sample: stamp [ns], motor speed [rad/s], thrust [N]."""

    stamp_ns: int
    omega: float
    thrust_force: float


class CommandSample(NamedTuple):
    """A thruster command: stamp of the state it answers [ns], Omega_ref [rad/s]."""

    stamp_ns: int
    omega_ref: float


class ReferenceWindow(NamedTuple):
    """The points of one reference message: absolute times [ns] and (x_d, xdot_d, xddot_d)."""

    stamp_ns: int
    times_ns: Tuple[int, ...]
    points: Tuple[Tuple[float, float, float], ...]


def time_to_ns(stamp) -> int:
    """builtin_interfaces/Time (or Duration) to integer nanoseconds."""
    return stamp.sec * 1_000_000_000 + stamp.nanosec


def ns_to_time(nanoseconds: int) -> Time:
    """Integer nanoseconds (>= 0) to builtin_interfaces/Time."""
    if nanoseconds < 0:
        raise ContractError(f'stamp must be >= 0 ns, got {nanoseconds}')
    seconds, rest = divmod(int(nanoseconds), 1_000_000_000)
    return Time(sec=seconds, nanosec=rest)


def _ns_to_duration(nanoseconds: int) -> Duration:
    seconds, rest = divmod(int(nanoseconds), 1_000_000_000)
    return Duration(sec=seconds, nanosec=rest)


def check_value(field: str, value: float) -> float:
    """Return value, or raise ContractError when it is not finite or beyond LIMITS[field]."""
    if not math.isfinite(value):
        raise ContractError(f'{field} must be finite, got {value!r}')
    if abs(value) > LIMITS[field]:
        raise ContractError(f'{field} must be within +-{LIMITS[field]}, got {value!r}')
    return value


def encode_state(stamp_ns: int, x: float, xdot: float) -> Odometry:
    """Build the /uwr/state Odometry."""
    message = Odometry()
    message.header.stamp = ns_to_time(stamp_ns)
    message.header.frame_id = STATE_FRAME_ID
    message.child_frame_id = BODY_FRAME_ID
    message.pose.pose.position.x = float(x)
    message.pose.pose.orientation.w = 1.0
    message.twist.twist.linear.x = float(xdot)
    return message


def decode_state(message: Odometry) -> StateSample:
    """Read x and xdot from /uwr/state, refusing non-finite or out-of-range values."""
    return StateSample(time_to_ns(message.header.stamp),
                       check_value('x', message.pose.pose.position.x),
                       check_value('xdot', message.twist.twist.linear.x))


def _joint_state(stamp_ns: int, velocity: float, effort: Sequence[float]) -> JointState:
    message = JointState()
    message.header.stamp = ns_to_time(stamp_ns)
    message.name = [THRUSTER_JOINT]
    message.velocity = [float(velocity)]
    message.effort = [float(value) for value in effort]
    return message


def _thruster_index(message: JointState, topic: str) -> int:
    try:
        index = list(message.name).index(THRUSTER_JOINT)
    except ValueError:
        raise ContractError(f'{topic}: no joint named {THRUSTER_JOINT}') from None
    if len(message.velocity) <= index:
        raise ContractError(f'{topic}: {THRUSTER_JOINT} has no velocity')
    return index


def encode_thruster_state(stamp_ns: int, omega: float, thrust_force: float) -> JointState:
    """Build the /uwr/thruster/state JointState."""
    return _joint_state(stamp_ns, omega, [thrust_force])


def decode_thruster_state(message: JointState) -> ThrusterSample:
    """Read Omega and F_T from /uwr/thruster/state."""
    index = _thruster_index(message, 'thruster state')
    if len(message.effort) <= index:
        raise ContractError(f'thruster state: {THRUSTER_JOINT} has no effort')
    return ThrusterSample(time_to_ns(message.header.stamp),
                          check_value('omega', message.velocity[index]),
                          check_value('thrust_force', message.effort[index]))


def encode_command(stamp_ns: int, omega_ref: float) -> JointState:
    """Build the /uwr/thruster/command JointState."""
    return _joint_state(stamp_ns, omega_ref, [])


def decode_command(message: JointState) -> CommandSample:
    """Read Omega_ref from /uwr/thruster/command."""
    index = _thruster_index(message, 'command')
    return CommandSample(time_to_ns(message.header.stamp),
                         check_value('omega_ref', message.velocity[index]))


def encode_reference(stamp_ns: int, offsets_ns: Sequence[int],
                     points: Sequence[Tuple[float, float, float]]) -> JointTrajectory:
    """Build /uwr/reference: point j at stamp + offsets_ns[j] holds (x_d, xdot_d, xddot_d)."""
    message = JointTrajectory()
    message.header.stamp = ns_to_time(stamp_ns)
    message.header.frame_id = STATE_FRAME_ID
    message.joint_names = [REFERENCE_JOINT]
    encoded: List[JointTrajectoryPoint] = []
    for offset, (x_d, xdot_d, xddot_d) in zip(offsets_ns, points):
        point = JointTrajectoryPoint()
        point.positions = [float(x_d)]
        point.velocities = [float(xdot_d)]
        point.accelerations = [float(xddot_d)]
        point.time_from_start = _ns_to_duration(offset)
        encoded.append(point)
    message.points = encoded
    return message


def decode_reference(message: JointTrajectory) -> ReferenceWindow:
    """Read every point of /uwr/reference; times must start at the stamp and increase."""
    if list(message.joint_names) != [REFERENCE_JOINT]:
        raise ContractError(f'reference: joint_names must be [{REFERENCE_JOINT!r}], '
                            f'got {list(message.joint_names)!r}')
    if not message.points:
        raise ContractError('reference: no points')
    stamp = time_to_ns(message.header.stamp)
    times, points = [], []
    previous = -1
    for index, point in enumerate(message.points):
        offset = time_to_ns(point.time_from_start)
        if offset < 0 or offset <= previous:
            raise ContractError(f'reference: point {index} time_from_start must increase '
                                'from >= 0')
        if (len(point.positions), len(point.velocities), len(point.accelerations)) != (1, 1, 1):
            raise ContractError(f'reference: point {index} needs one position, velocity '
                                'and acceleration')
        previous = offset
        times.append(stamp + offset)
        points.append((check_value('x_d', point.positions[0]),
                       check_value('xdot_d', point.velocities[0]),
                       check_value('xddot_d', point.accelerations[0])))
    if times[0] != stamp:
        raise ContractError('reference: point 0 must be at header.stamp (time_from_start 0)')
    return ReferenceWindow(stamp, tuple(times), tuple(points))


def encode_clock(stamp_ns: int) -> Clock:
    """Build a /clock message."""
    return Clock(clock=ns_to_time(stamp_ns))
