"""uwr_msgs_json.cdr: the bytes equal rclpy's and rosbags' CDR; decoders read any valid message
of the type, validate like the message-object codec (ros.messages), and refuse every
malformed byte string with a ContractError."""

import math

from builtin_interfaces.msg import Duration
from geometry_msgs.msg import WrenchStamped
from nav_msgs.msg import Odometry
import pytest
from rclpy.serialization import deserialize_message
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from uwr_bag.msgdefs import serialize
from uwr_msgs_json import cdr, contract
from uwr_msgs_json.errors import ContractError
from uwr_msgs_json.ros import messages

STAMPS = [0, 1, 999_999_999, 1_000_000_000, 1_797_315_915_616_742_445]
OFFSETS = [0, 10_000_000, 20_000_000, 1_500_000_000]
POINTS = [(0.1, -0.2, 0.3), (1e-300, 0.0, -0.0), (2.5, 1.25, -7.0), (0.0, 0.0, 0.0)]


def assert_same_wire(ours: bytes, message, type_name: str, message_type) -> None:
    """Equal to the typestore's CDR, and rclpy (Fast CDR) reads it back to the same message."""
    assert ours == serialize(message, type_name)
    assert deserialize_message(ours, message_type) == message


@pytest.mark.parametrize('stamp', STAMPS)
def test_encoders_write_what_rclpy_and_rosbags_write(stamp):
    assert_same_wire(cdr.encode_state(stamp, 0.123, -4.5),
                     messages.encode_state(stamp, 0.123, -4.5),
                     'nav_msgs/msg/Odometry', Odometry)
    assert_same_wire(cdr.encode_thruster_state(stamp, 80.0),
                     messages.encode_thruster_state(stamp, 80.0),
                     'sensor_msgs/msg/JointState', JointState)
    for force in (2.5, -0.0, 1e-300):
        assert_same_wire(cdr.encode_thrust(stamp, force), messages.encode_thrust(stamp, force),
                         'geometry_msgs/msg/WrenchStamped', WrenchStamped)
    assert_same_wire(cdr.encode_command(stamp, -66.0), messages.encode_command(stamp, -66.0),
                     'sensor_msgs/msg/JointState', JointState)
    watchdog = messages.encode_command(stamp, 0.0)
    watchdog.header.frame_id = contract.WATCHDOG_FRAME_ID
    assert_same_wire(cdr.encode_command(stamp, 0.0, contract.WATCHDOG_FRAME_ID), watchdog,
                     'sensor_msgs/msg/JointState', JointState)
    for count in (1, 2, 4):
        assert_same_wire(cdr.encode_reference(stamp, OFFSETS[:count], POINTS[:count]),
                         messages.encode_reference(stamp, OFFSETS[:count], POINTS[:count]),
                         'trajectory_msgs/msg/JointTrajectory', JointTrajectory)
    assert_same_wire(cdr.encode_clock(stamp), messages.encode_clock(stamp),
                     'rosgraph_msgs/msg/Clock', Clock)
    for text in ('', 'a', '{"schema": "uwr.controller_status"}', 'é' * 7):
        assert_same_wire(cdr.encode_string(text), String(data=text), 'std_msgs/msg/String',
                         String)


def _state(frame_id: str, child: str, x: float, xdot: float) -> Odometry:
    message = messages.encode_state(1_234_567_890, 0.0, 0.0)
    message.header.frame_id, message.child_frame_id = frame_id, child
    message.pose.pose.position.x, message.pose.pose.position.y = x, 7.0
    message.pose.covariance[0] = 3.0
    message.twist.twist.linear.x, message.twist.twist.angular.z = xdot, -1.0
    return message


@pytest.mark.parametrize('frame_id', ['', 'o', 'odom', 'map_frame', 'x' * 13])
def test_decoders_read_any_valid_message_like_the_message_objects(frame_id):
    state = _state(frame_id, frame_id[::-1], 0.25, -0.5)
    assert cdr.decode_state(serialize(state, 'nav_msgs/msg/Odometry')) == \
        messages.decode_state(state) == (1_234_567_890, 0.25, -0.5)

    joints = JointState(name=['other', contract.THRUSTER_JOINT], position=[1.0, 2.0],
                        velocity=[5.0, 42.0], effort=[0.5, 1.5])
    joints.header.stamp = messages.ns_to_time(77)
    joints.header.frame_id = frame_id
    data = serialize(joints, 'sensor_msgs/msg/JointState')
    assert cdr.decode_command(data) == (messages.decode_command(joints), frame_id)
    assert cdr.decode_command(data)[0] == (77, 42.0)
    assert cdr.decode_thruster_state(data) == messages.decode_thruster_state(joints) == (77, 42.0)
    wrench = messages.encode_thrust(88, -3.25)
    wrench.header.frame_id = frame_id
    wrench.wrench.torque.z = 0.5  # any valid wrench: only force.x is F_T
    data = serialize(wrench, 'geometry_msgs/msg/WrenchStamped')
    assert cdr.decode_thrust(data) == messages.decode_thrust(wrench) == (88, -3.25)

    reference = messages.encode_reference(5_000_000_000, OFFSETS, POINTS)
    reference.header.frame_id = frame_id
    reference.points[1].effort = [9.0]
    data = serialize(reference, 'trajectory_msgs/msg/JointTrajectory')
    assert cdr.decode_reference(data) == messages.decode_reference(reference)
    assert cdr.decode_clock(serialize(messages.encode_clock(42), 'rosgraph_msgs/msg/Clock')) == 42


@pytest.mark.parametrize('frame_id', ['', 'o', 'od', 'odo', 'odom'])
def test_a_reference_of_any_point_layout_decodes_like_the_message_objects(frame_id):
    """Points laid out as encode_reference writes them (read in one unpack each) mixed with
    others (an effort, a second position: read field by field), at every alignment."""
    offsets = [index * 10_000_000 for index in range(9)]
    points = [(0.5 * index, -0.25 * index, 1e-3 * index) for index in range(9)]
    reference = messages.encode_reference(7_000_000_123, offsets, points)
    reference.header.frame_id = frame_id
    reference.points[3].effort = [1.0, 2.0]
    reference.points[6].effort = [0.5]
    data = serialize(reference, 'trajectory_msgs/msg/JointTrajectory')
    assert cdr.decode_reference(data) == messages.decode_reference(reference)
    assert cdr.decode_reference(data).points[6] == points[6]
    reference.points[4].positions = [1.0, 2.0]
    with pytest.raises(ContractError, match='point 4 needs one position'):
        cdr.decode_reference(serialize(reference, 'trajectory_msgs/msg/JointTrajectory'))
    plain = messages.encode_reference(7_000_000_123, offsets, points)
    plain.header.frame_id = frame_id
    assert cdr.decode_reference(serialize(plain, 'trajectory_msgs/msg/JointTrajectory')) == \
        messages.decode_reference(plain)


def _valid_messages():
    return {
        'state': (cdr.decode_state, cdr.encode_state(10, 0.1, 0.2)),
        'command': (cdr.decode_command, cdr.encode_command(10, 3.0)),
        'thruster': (cdr.decode_thruster_state, cdr.encode_thruster_state(10, 3.0)),
        'thrust': (cdr.decode_thrust, cdr.encode_thrust(10, 1.0)),
        'reference': (cdr.decode_reference, cdr.encode_reference(10, OFFSETS, POINTS)),
        'clock': (cdr.decode_clock, cdr.encode_clock(10)),
        'string': (cdr.decode_string, cdr.encode_string('status')),
    }


@pytest.mark.parametrize('name', sorted(_valid_messages()))
def test_every_truncation_and_corruption_is_a_contract_error(name):
    decode, data = _valid_messages()[name]
    decode(data)
    for length in range(len(data)):
        try:
            decode(data[:length])
        except ContractError:
            continue
        # a prefix may still hold a complete message only when what is cut is end padding
        assert length >= len(data) - 3, f'{name}: {length} of {len(data)} bytes accepted'
    with pytest.raises(ContractError, match='not little-endian CDR'):
        decode(b'\x00\x00\x00\x00' + data[4:])  # big endian
    with pytest.raises(ContractError):
        decode(data[:4] + b'\xff' * (len(data) - 4))  # counts past the end, bad nanosec


@pytest.mark.parametrize('bad', [math.nan, math.inf, -math.inf, 1e12])
def test_bad_values_are_refused_like_the_message_objects(bad):
    with pytest.raises(ContractError):
        cdr.decode_state(serialize(_state('odom', 'base_link', bad, 0.0), 'nav_msgs/msg/Odometry'))
    with pytest.raises(ContractError):
        cdr.decode_state(serialize(_state('odom', 'base_link', 0.0, bad), 'nav_msgs/msg/Odometry'))
    with pytest.raises(ContractError):
        cdr.decode_command(cdr.encode_command(1, bad))
    with pytest.raises(ContractError):
        cdr.decode_thrust(cdr.encode_thrust(1, bad))
    for field in range(3):
        points = [list(point) for point in POINTS]
        points[2][field] = bad
        with pytest.raises(ContractError):
            cdr.decode_reference(cdr.encode_reference(1, OFFSETS, points))


def test_structural_faults_are_refused_like_the_message_objects():
    reference = messages.encode_reference(1, OFFSETS, POINTS)
    reference.points[2].time_from_start = Duration(sec=0, nanosec=5)  # not increasing
    with pytest.raises(ContractError, match='increase'):
        cdr.decode_reference(serialize(reference, 'trajectory_msgs/msg/JointTrajectory'))
    reference = messages.encode_reference(1, OFFSETS, POINTS)
    reference.points = [JointTrajectoryPoint(positions=[1.0], velocities=[1.0])]
    with pytest.raises(ContractError, match='one position'):
        cdr.decode_reference(serialize(reference, 'trajectory_msgs/msg/JointTrajectory'))
    with pytest.raises(ContractError, match='no points'):
        cdr.decode_reference(serialize(JointTrajectory(joint_names=['x']),
                                       'trajectory_msgs/msg/JointTrajectory'))
    with pytest.raises(ContractError, match='no joint named'):
        cdr.decode_command(serialize(JointState(name=['x'], velocity=[1.0]),
                                     'sensor_msgs/msg/JointState'))
    with pytest.raises(ContractError, match='stamp must be >= 0'):
        cdr.encode_state(-1, 0.0, 0.0)


def _odometry_fields(message):
    """(setter, name) for every floating-point field of an Odometry."""
    fields = []
    pose, twist = message.pose.pose, message.twist.twist
    for part, vector in (('pose', pose.position), ('pose', pose.orientation),
                         ('twist', twist.linear), ('twist', twist.angular)):
        for axis in ('x', 'y', 'z', 'w'):
            if hasattr(vector, axis):
                fields.append((lambda value, v=vector, a=axis: setattr(v, a, value),
                               f'{part}.{axis}'))
    for part in (message.pose, message.twist):
        for index in range(36):
            fields.append((lambda value, c=part.covariance, i=index: c.__setitem__(i, value),
                           f'covariance[{index}]'))
    return fields


@pytest.mark.parametrize('bad', [math.nan, math.inf, -math.inf])
def test_a_bad_value_in_any_field_refuses_the_whole_message(bad):
    fields = _odometry_fields(messages.encode_state(5, 0.1, 0.2))
    assert len(fields) == 2 * 7 - 1 + 72  # position 3, orientation 4, linear 3, angular 3
    for index in range(len(fields)):
        message = messages.encode_state(5, 0.1, 0.2)
        setter, name = _odometry_fields(message)[index]
        setter(bad)
        data = serialize(message, 'nav_msgs/msg/Odometry')
        with pytest.raises(ContractError):
            cdr.decode_state(data)
        with pytest.raises(ContractError):
            messages.decode_state(message)
    for field in ('position', 'velocity', 'effort'):
        joints = JointState(name=[contract.THRUSTER_JOINT, 'other'], position=[0.0, 0.0],
                            velocity=[1.0, 2.0], effort=[0.5, 0.5])
        getattr(joints, field)[1] = bad  # the other joint: unused, still refused
        data = serialize(joints, 'sensor_msgs/msg/JointState')
        for decode in (cdr.decode_command, cdr.decode_thruster_state):
            with pytest.raises(ContractError, match='must be finite'):
                decode(data)
        with pytest.raises(ContractError, match='must be finite'):
            messages.decode_command(joints)
    reference = messages.encode_reference(1, OFFSETS, POINTS)
    reference.points[3].effort = [bad]
    with pytest.raises(ContractError, match='effort'):
        cdr.decode_reference(serialize(reference, 'trajectory_msgs/msg/JointTrajectory'))
    with pytest.raises(ContractError, match='effort'):
        messages.decode_reference(reference)


def test_stamps_before_time_0_are_refused():
    state = messages.encode_state(0, 0.1, 0.2)
    state.header.stamp.sec = -1
    with pytest.raises(ContractError, match='stamp must be >= 0'):
        cdr.decode_state(serialize(state, 'nav_msgs/msg/Odometry'))
    joints = JointState(name=[contract.THRUSTER_JOINT], velocity=[1.0], effort=[1.0])
    joints.header.stamp.sec = -5
    with pytest.raises(ContractError, match='stamp must be >= 0'):
        cdr.decode_command(serialize(joints, 'sensor_msgs/msg/JointState'))
    reference = messages.encode_reference(0, OFFSETS, POINTS)
    reference.header.stamp.sec = -2
    with pytest.raises(ContractError, match='stamp must be >= 0'):
        cdr.decode_reference(serialize(reference, 'trajectory_msgs/msg/JointTrajectory'))
    clock = Clock()
    clock.clock.sec = -1
    with pytest.raises(ContractError, match='stamp must be >= 0'):
        cdr.decode_clock(serialize(clock, 'rosgraph_msgs/msg/Clock'))
