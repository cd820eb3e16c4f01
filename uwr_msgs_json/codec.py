"""Encode and decode the contract's messages; every decode validates every field it reads.

Imports message classes only (no rclpy), so bag analysis and tests use it without a ROS graph.
"""

import math
from typing import List, NamedTuple, Sequence, Tuple

from builtin_interfaces.msg import Duration, Time
from geometry_msgs.msg import WrenchStamped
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
    'StateSample', 'ThrusterSample', 'ThrustSample', 'CommandSample', 'ReferenceWindow',
    'time_to_ns', 'ns_to_time', 'encode_state', 'decode_state', 'encode_thruster_state',
    'decode_thruster_state', 'encode_thrust', 'decode_thrust', 'thrust_sample',
    'encode_command', 'decode_command', 'encode_reference',
    'decode_reference', 'encode_clock', 'check_value', 'state_sample', 'thruster_sample',
    'command_sample', 'reference_window', 'check_stamp', 'check_finite',
]


class StateSample(NamedTuple):
    """A vehicle state sample: stamp [ns], x [m], xdot [m/s]."""

    stamp_ns: int
    x: float
    xdot: float


class ThrusterSample(NamedTuple):
    """A thruster state sample: stamp [ns], motor speed [rad/s]."""

    stamp_ns: int
    omega: float


class ThrustSample(NamedTuple):
    """The thruster's force on the vehicle: stamp [ns], thrust along the wall path [N]."""

    stamp_ns: int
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


def check_stamp(what: str, stamp_ns: int) -> int:
    """Return stamp_ns, or raise ContractError when it is before time 0."""
    if stamp_ns < 0:
        raise ContractError(f'{what}: stamp must be >= 0, got {stamp_ns * 1e-9:.9f} s')
    return stamp_ns


def check_finite(what: str, values: Sequence[float]) -> None:
    """Raise ContractError unless every value is finite: the fields a node does not use
    too, so a corrupted message is refused whole."""
    if math.isfinite(sum(values)):  # one pass: NaN and inf make the sum non-finite
        return
    for index, value in enumerate(values):
        if not math.isfinite(value):
            raise ContractError(f'{what}: value {index} must be finite, got {value!r}')
    raise ContractError(f'{what}: values too large (their sum overflows)')


def state_sample(stamp_ns: int, x: float, xdot: float,
                 every_value: Sequence[float] = ()) -> StateSample:
    """A StateSample from field values, refusing non-finite or out-of-range ones (and a
    message with any non-finite value in every_value, all its floating-point fields)."""
    check_finite('state', every_value)
    return StateSample(check_stamp('state', stamp_ns), check_value('x', x),
                       check_value('xdot', xdot))


def _odometry_values(message: Odometry) -> List[float]:
    pose, twist = message.pose, message.twist
    point, turn = pose.pose.position, pose.pose.orientation
    linear, angular = twist.twist.linear, twist.twist.angular
    return [point.x, point.y, point.z, turn.x, turn.y, turn.z, turn.w, *pose.covariance,
            linear.x, linear.y, linear.z, angular.x, angular.y, angular.z, *twist.covariance]


def decode_state(message: Odometry) -> StateSample:
    """Read x and xdot from /uwr/state, refusing non-finite or out-of-range values."""
    return state_sample(time_to_ns(message.header.stamp), message.pose.pose.position.x,
                        message.twist.twist.linear.x, _odometry_values(message))


def _joint_state(stamp_ns: int, velocity: float, effort: Sequence[float]) -> JointState:
    message = JointState()
    message.header.stamp = ns_to_time(stamp_ns)
    message.name = [THRUSTER_JOINT]
    message.velocity = [float(velocity)]
    message.effort = [float(value) for value in effort]
    return message


def _thruster_index(names: Sequence[str], velocities: Sequence[float], topic: str) -> int:
    try:
        index = list(names).index(THRUSTER_JOINT)
    except ValueError:
        raise ContractError(f'{topic}: no joint named {THRUSTER_JOINT}') from None
    if len(velocities) <= index:
        raise ContractError(f'{topic}: {THRUSTER_JOINT} has no velocity')
    return index


def encode_thruster_state(stamp_ns: int, omega: float) -> JointState:
    """Build the /uwr/thruster/state JointState."""
    return _joint_state(stamp_ns, omega, [])


def thruster_sample(stamp_ns: int, names: Sequence[str], velocities: Sequence[float],
                    efforts: Sequence[float], positions: Sequence[float] = ()) -> ThrusterSample:
    """A ThrusterSample from JointState fields: Omega of main_thruster, validated (and
    every position, velocity and effort of every joint finite)."""
    check_stamp('thruster state', stamp_ns)
    check_finite('thruster state', [*positions, *velocities, *efforts])
    index = _thruster_index(names, velocities, 'thruster state')
    return ThrusterSample(stamp_ns, check_value('omega', velocities[index]))


def decode_thruster_state(message: JointState) -> ThrusterSample:
    """Read Omega from /uwr/thruster/state."""
    return thruster_sample(time_to_ns(message.header.stamp), message.name, message.velocity,
                           message.effort, message.position)


def encode_thrust(stamp_ns: int, thrust_force: float) -> WrenchStamped:
    """Build the /uwr/thruster/thrust WrenchStamped."""
    message = WrenchStamped()
    message.header.stamp = ns_to_time(stamp_ns)
    message.header.frame_id = BODY_FRAME_ID
    message.wrench.force.x = float(thrust_force)
    return message


def thrust_sample(stamp_ns: int, force: Sequence[float], torque: Sequence[float]
                  ) -> ThrustSample:
    """A ThrustSample from a Wrench's force and torque: F_T = force.x, validated (and all
    six finite)."""
    check_stamp('thrust', stamp_ns)
    check_finite('thrust', [*force, *torque])
    return ThrustSample(stamp_ns, check_value('thrust_force', force[0]))


def decode_thrust(message: WrenchStamped) -> ThrustSample:
    """Read F_T from /uwr/thruster/thrust."""
    force, torque = message.wrench.force, message.wrench.torque
    return thrust_sample(time_to_ns(message.header.stamp), (force.x, force.y, force.z),
                         (torque.x, torque.y, torque.z))


def encode_command(stamp_ns: int, omega_ref: float) -> JointState:
    """Build the /uwr/thruster/command JointState."""
    return _joint_state(stamp_ns, omega_ref, [])


def command_sample(stamp_ns: int, names: Sequence[str], velocities: Sequence[float],
                   positions: Sequence[float] = (), efforts: Sequence[float] = ()
                   ) -> CommandSample:
    """A CommandSample from JointState fields: Omega_ref of main_thruster, validated
    (and every position, velocity and effort of every joint finite)."""
    check_stamp('command', stamp_ns)
    check_finite('command', [*positions, *velocities, *efforts])
    index = _thruster_index(names, velocities, 'command')
    return CommandSample(stamp_ns, check_value('omega_ref', velocities[index]))


def decode_command(message: JointState) -> CommandSample:
    """Read Omega_ref from /uwr/thruster/command."""
    return command_sample(time_to_ns(message.header.stamp), message.name, message.velocity,
                          message.position, message.effort)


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


def reference_window(stamp_ns: int, joint_names: Sequence[str],
                     points: Sequence[Tuple[int, Sequence[float], Sequence[float],
                                            Sequence[float], Sequence[float]]]
                     ) -> ReferenceWindow:
    """A ReferenceWindow from JointTrajectory fields, points as (time_from_start [ns],
    positions, velocities, accelerations, effort); times must start at the stamp and
    increase; every value must be finite."""
    check_stamp('reference', stamp_ns)
    if list(joint_names) != [REFERENCE_JOINT]:
        raise ContractError(f'reference: joint_names must be [{REFERENCE_JOINT!r}], '
                            f'got {list(joint_names)!r}')
    if not points:
        raise ContractError('reference: no points')
    times, values = [], []
    previous = -1
    for index, (offset, positions, velocities, accelerations, effort) in enumerate(points):
        check_finite(f'reference: point {index} effort', effort)
        if offset < 0 or offset <= previous:
            raise ContractError(f'reference: point {index} time_from_start must increase '
                                'from >= 0')
        if (len(positions), len(velocities), len(accelerations)) != (1, 1, 1):
            raise ContractError(f'reference: point {index} needs one position, velocity '
                                'and acceleration')
        previous = offset
        times.append(stamp_ns + offset)
        values.append((check_value('x_d', positions[0]), check_value('xdot_d', velocities[0]),
                       check_value('xddot_d', accelerations[0])))
    if times[0] != stamp_ns:
        raise ContractError('reference: point 0 must be at header.stamp (time_from_start 0)')
    return ReferenceWindow(stamp_ns, tuple(times), tuple(values))


def decode_reference(message: JointTrajectory) -> ReferenceWindow:
    """Read every point of /uwr/reference; times must start at the stamp and increase."""
    return reference_window(
        time_to_ns(message.header.stamp), message.joint_names,
        [(time_to_ns(point.time_from_start), point.positions, point.velocities,
          point.accelerations, point.effort) for point in message.points])


def encode_clock(stamp_ns: int) -> Clock:
    """Build a /clock message."""
    return Clock(clock=ns_to_time(stamp_ns))
