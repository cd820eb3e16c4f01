"""The message class of a package/msg/Type, and the contract's messages as rclpy message
objects (tests, the player's /clock), decoded through the same sample rules as the CDR
decoders (`uwr_msgs_json.codec`)."""

import importlib
from typing import List, Sequence, Tuple

from builtin_interfaces.msg import Duration, Time
from geometry_msgs.msg import WrenchStamped
from nav_msgs.msg import Odometry
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from uwr_msgs_json.codec import (
    CommandSample,
    ReferenceWindow,
    StateSample,
    ThrusterSample,
    ThrustSample,
    command_sample,
    reference_window,
    state_sample,
    thrust_sample,
    thruster_sample,
)
from uwr_msgs_json.contract import (
    BODY_FRAME_ID,
    REFERENCE_JOINT,
    STATE_FRAME_ID,
    THRUSTER_JOINT,
)
from uwr_msgs_json.errors import ContractError

__all__ = [
    'message_class', 'time_to_ns', 'ns_to_time', 'encode_state', 'decode_state',
    'encode_thruster_state', 'decode_thruster_state', 'encode_thrust', 'decode_thrust',
    'encode_command', 'decode_command', 'encode_reference', 'decode_reference', 'encode_clock',
]


def message_class(type_name: str) -> type:
    """The Python message class of a package/msg/Type; ContractError when there is none."""
    package, _, name = type_name.partition('/msg/')
    try:
        return getattr(importlib.import_module(f'{package}.msg'), name)
    except (ImportError, AttributeError, ValueError):
        raise ContractError(f'{type_name}: no Python message class (is {package} '
                            'installed?)') from None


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


def encode_thruster_state(stamp_ns: int, omega: float) -> JointState:
    """Build the /uwr/thruster/state JointState."""
    return _joint_state(stamp_ns, omega, [])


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


def decode_thrust(message: WrenchStamped) -> ThrustSample:
    """Read F_T from /uwr/thruster/thrust."""
    force, torque = message.wrench.force, message.wrench.torque
    return thrust_sample(time_to_ns(message.header.stamp), (force.x, force.y, force.z),
                         (torque.x, torque.y, torque.z))


def encode_command(stamp_ns: int, omega_ref: float) -> JointState:
    """Build the /uwr/thruster/command JointState."""
    return _joint_state(stamp_ns, omega_ref, [])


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


def decode_reference(message: JointTrajectory) -> ReferenceWindow:
    """Read every point of /uwr/reference; times must start at the stamp and increase."""
    return reference_window(
        time_to_ns(message.header.stamp), message.joint_names,
        [(time_to_ns(point.time_from_start), point.positions, point.velocities,
          point.accelerations, point.effort) for point in message.points])


def encode_clock(stamp_ns: int) -> Clock:
    """Build a /clock message."""
    return Clock(clock=ns_to_time(stamp_ns))
