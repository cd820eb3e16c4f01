"""The contract's hot-path messages straight to and from CDR bytes, without message objects.

What the nodes publish and take on every control step: building an rclpy message and
converting it costs 10-130 µs a message (Odometry's covariance arrays, a JointTrajectory's
points); packing the few fields that matter costs about 1 µs. The bytes are the
little-endian CDR that rmw_fastrtps sends (4-byte encapsulation header, then fields aligned
to their size from the end of the header), equal to what rclpy serializes for the same
message (checked in test/test_cdr.py). Decoders read any valid message of the type — other
frame ids, extra joints, extra points — and validate through the same functions as codec.
Pure: no rclpy.
"""

import struct
from typing import List, Sequence, Tuple

from uwr_msgs_json import codec
from uwr_msgs_json.codec import (
    CommandSample,
    ReferenceWindow,
    StateSample,
    ThrusterSample,
    ThrustSample,
)
from uwr_msgs_json.contract import (
    BODY_FRAME_ID,
    REFERENCE_JOINT,
    STATE_FRAME_ID,
    THRUSTER_JOINT,
)
from uwr_msgs_json.errors import ContractError

__all__ = ['encode_state', 'decode_state', 'encode_thruster_state', 'decode_thruster_state',
           'encode_thrust', 'decode_thrust',
           'encode_command', 'decode_command', 'encode_reference', 'decode_reference',
           'encode_clock', 'decode_clock', 'encode_string', 'decode_string']

ENCAPSULATION = b'\x00\x01\x00\x00'  # CDR, little endian
_HEADER = 4
_STAMP = struct.Struct('<iI')
_UINT32 = struct.Struct('<I')
_DOUBLE = struct.Struct('<d')
_INT32_RANGE = (-2 ** 31, 2 ** 31 - 1)
_POSE = struct.Struct('<43d')  # geometry_msgs/PoseWithCovariance
_TWIST = struct.Struct('<42d')  # geometry_msgs/TwistWithCovariance
_WRENCH = struct.Struct('<6d')  # geometry_msgs/Wrench: force, torque
_REFERENCE_POINT_COUNTS = (1, 1, 1, 0)  # positions, velocities, accelerations, effort


def _reference_point_layout(start: int) -> struct.Struct:
    """A reference point (trajectory_msgs/JointTrajectoryPoint with one position, velocity
    and acceleration, no effort) as one struct, for a point starting `start` bytes after the
    header: count, value (8-aligned) three times, the effort count, time_from_start."""
    layout, at = '<', start
    for _ in range(3):
        padding = -(at + 4) % 8
        layout += 'I' + 'x' * padding + 'd'
        at += 4 + padding + 8
    return struct.Struct(layout + 'IiI')  # at is 4-aligned here: no padding before the stamp


# Where a point's doubles fall against 8-byte alignment depends on where it starts: one
# layout for each start modulo 8 (0 or 4: a point starts 4-aligned).
_REFERENCE_POINT_AT = {start: _reference_point_layout(start) for start in (0, 4)}


def _time_fields(nanoseconds: int) -> Tuple[int, int]:
    """(sec, nanosec) of builtin_interfaces/Time (or Duration) for a time [ns]."""
    seconds, rest = divmod(int(nanoseconds), 1_000_000_000)
    if not _INT32_RANGE[0] <= seconds <= _INT32_RANGE[1]:
        raise ContractError(f'time {nanoseconds} ns does not fit builtin_interfaces/Time')
    return seconds, rest


class _Writer:
    """Appends CDR fields to a bytearray, aligning each from the end of the header."""

    __slots__ = ('data',)

    def __init__(self) -> None:
        self.data = bytearray(ENCAPSULATION)

    def align(self, size: int) -> None:
        self.data += b'\x00' * (-(len(self.data) - _HEADER) % size)

    def stamp(self, nanoseconds: int) -> None:
        self.align(4)
        self.data += _STAMP.pack(*_time_fields(nanoseconds))

    def string(self, text: str) -> None:
        encoded = text.encode()
        self.align(4)
        self.data += _UINT32.pack(len(encoded) + 1) + encoded + b'\x00'

    def strings(self, texts: Sequence[str]) -> None:
        self.align(4)
        self.data += _UINT32.pack(len(texts))
        for text in texts:
            self.string(text)

    def doubles(self, values: Sequence[float]) -> None:
        self.align(4)
        self.data += _UINT32.pack(len(values))
        if values:  # Fast CDR aligns a sequence's elements only when there are some
            self.align(8)
            self.data += struct.pack(f'<{len(values)}d', *values)

    def bytes(self) -> bytes:
        return bytes(self.data)


class _Reader:
    """Reads CDR fields from bytes; every overrun is a ContractError."""

    __slots__ = ('data', 'offset', 'what')

    def __init__(self, data: bytes, what: str) -> None:
        self.data = memoryview(data)
        self.what = what
        if len(data) < _HEADER or bytes(self.data[:2]) != ENCAPSULATION[:2]:
            raise ContractError(f'{what}: not little-endian CDR '
                                f'({len(data)} bytes, header {bytes(self.data[:4]).hex()})')
        self.offset = _HEADER

    def _take(self, layout: struct.Struct, alignment: int) -> tuple:
        self.offset += -(self.offset - _HEADER) % alignment
        try:
            values = layout.unpack_from(self.data, self.offset)
        except struct.error:
            raise ContractError(f'{self.what}: message ends at byte {len(self.data)}, '
                                f'inside a field at byte {self.offset}') from None
        self.offset += layout.size
        return values

    def stamp_ns(self) -> int:
        seconds, nanoseconds = self._take(_STAMP, 4)
        if nanoseconds >= 1_000_000_000:
            raise ContractError(f'{self.what}: nanosec must be < 1e9, got {nanoseconds}')
        return seconds * 1_000_000_000 + nanoseconds

    def count(self) -> int:
        (count,) = self._take(_UINT32, 4)
        if count > len(self.data) - self.offset:
            raise ContractError(f'{self.what}: length {count} runs past the message end')
        return count

    def string(self) -> str:
        length = self.count()
        if length == 0:
            return ''  # tolerated: some writers send 0 for an empty string
        raw = bytes(self.data[self.offset:self.offset + length])
        self.offset += length
        if raw[-1:] != b'\x00':
            raise ContractError(f'{self.what}: string without its terminating NUL')
        try:
            return raw[:-1].decode()
        except UnicodeDecodeError:
            raise ContractError(f'{self.what}: string is not UTF-8') from None

    def strings(self) -> List[str]:
        return [self.string() for _ in range(self.count())]

    def doubles(self) -> Tuple[float, ...]:
        count = self.count()
        if count == 0:
            return ()
        return self._take(struct.Struct(f'<{count}d'), 8)

    def double(self) -> float:
        return self._take(_DOUBLE, 8)[0]

    def fixed_doubles(self, layout: struct.Struct) -> Tuple[float, ...]:
        return self._take(layout, 8)


def _state_template() -> Tuple[bytes, int, int, int]:
    """The /uwr/state bytes for stamp 0, x 0, xdot 0, and where stamp, x and xdot go."""
    writer = _Writer()
    writer.stamp(0)
    writer.string(STATE_FRAME_ID)
    writer.string(BODY_FRAME_ID)
    writer.align(8)
    x_at = len(writer.data)
    pose = [0.0] * 7
    pose[6] = 1.0  # orientation.w: the identity quaternion
    writer.data += struct.pack('<7d36d', *pose, *[0.0] * 36)
    xdot_at = len(writer.data)
    writer.data += struct.pack('<6d36d', *[0.0] * 42)
    return writer.bytes(), _HEADER, x_at, xdot_at


_STATE, _STATE_STAMP_AT, _STATE_X_AT, _STATE_XDOT_AT = _state_template()


def encode_state(stamp_ns: int, x: float, xdot: float) -> bytes:
    """/uwr/state as CDR: the Odometry of ros.messages.encode_state."""
    codec.check_stamp('state', stamp_ns)
    data = bytearray(_STATE)
    seconds, rest = divmod(int(stamp_ns), 1_000_000_000)
    _STAMP.pack_into(data, _STATE_STAMP_AT, seconds, rest)
    _DOUBLE.pack_into(data, _STATE_X_AT, float(x))
    _DOUBLE.pack_into(data, _STATE_XDOT_AT, float(xdot))
    return bytes(data)


def decode_state(data: bytes) -> StateSample:
    """x and xdot of /uwr/state CDR, validated as ros.messages.decode_state does."""
    reader = _Reader(data, 'state')
    stamp_ns = reader.stamp_ns()
    reader.string()  # header.frame_id
    reader.string()  # child_frame_id
    pose = reader.fixed_doubles(_POSE)  # position, orientation, covariance
    twist = reader.fixed_doubles(_TWIST)  # linear, angular, covariance
    return codec.state_sample(stamp_ns, pose[0], twist[0], pose + twist)


def _joint_state(stamp_ns: int, velocity: float, effort: Sequence[float],
                 frame_id: str = '') -> bytes:
    codec.check_stamp('joint state', stamp_ns)
    writer = _Writer()
    writer.stamp(stamp_ns)
    writer.string(frame_id)
    writer.strings([THRUSTER_JOINT])
    writer.doubles(())
    writer.doubles((float(velocity),))
    writer.doubles([float(value) for value in effort])
    return writer.bytes()


def _read_joint_state(data: bytes, what: str):
    reader = _Reader(data, what)
    stamp_ns = reader.stamp_ns()
    frame_id = reader.string()
    names = reader.strings()
    return stamp_ns, frame_id, names, reader.doubles(), reader.doubles(), reader.doubles()


def encode_thruster_state(stamp_ns: int, omega: float) -> bytes:
    """/uwr/thruster/state as CDR."""
    return _joint_state(stamp_ns, omega, ())


def decode_thruster_state(data: bytes) -> ThrusterSample:
    """Omega of /uwr/thruster/state CDR."""
    stamp_ns, _, names, positions, velocities, efforts = _read_joint_state(data,
                                                                           'thruster state')
    return codec.thruster_sample(stamp_ns, names, velocities, efforts, positions)


def encode_thrust(stamp_ns: int, thrust_force: float) -> bytes:
    """/uwr/thruster/thrust (geometry_msgs/WrenchStamped) as CDR: F_T in force.x."""
    codec.check_stamp('thrust', stamp_ns)
    writer = _Writer()
    writer.stamp(stamp_ns)
    writer.string(BODY_FRAME_ID)
    writer.align(8)
    writer.data += _WRENCH.pack(float(thrust_force), 0.0, 0.0, 0.0, 0.0, 0.0)
    return writer.bytes()


def decode_thrust(data: bytes) -> ThrustSample:
    """F_T of /uwr/thruster/thrust CDR."""
    reader = _Reader(data, 'thrust')
    stamp_ns = reader.stamp_ns()
    reader.string()
    wrench = reader.fixed_doubles(_WRENCH)  # force x, y, z, torque x, y, z
    return codec.thrust_sample(stamp_ns, wrench[:3], wrench[3:])


def encode_command(stamp_ns: int, omega_ref: float, frame_id: str = '') -> bytes:
    """/uwr/thruster/command as CDR (frame_id contract.WATCHDOG_FRAME_ID for watchdog zeros)."""
    return _joint_state(stamp_ns, omega_ref, (), frame_id)


def decode_command(data: bytes) -> Tuple[CommandSample, str]:
    """(Omega_ref, header.frame_id) of /uwr/thruster/command CDR."""
    stamp_ns, frame_id, names, positions, velocities, efforts = _read_joint_state(data,
                                                                                'command')
    return codec.command_sample(stamp_ns, names, velocities, positions, efforts), frame_id


def encode_reference(stamp_ns: int, offsets_ns: Sequence[int],
                     points: Sequence[Tuple[float, float, float]]) -> bytes:
    """/uwr/reference as CDR: the JointTrajectory of ros.messages.encode_reference."""
    codec.check_stamp('reference', stamp_ns)
    writer = _Writer()
    writer.stamp(stamp_ns)
    writer.string(STATE_FRAME_ID)
    writer.strings([REFERENCE_JOINT])
    writer.align(4)
    count = min(len(offsets_ns), len(points))
    writer.data += _UINT32.pack(count)
    for offset, (x_d, xdot_d, xddot_d) in zip(offsets_ns, points):
        layout = _REFERENCE_POINT_AT[(len(writer.data) - _HEADER) % 8]
        writer.data += layout.pack(1, float(x_d), 1, float(xdot_d), 1, float(xddot_d), 0,
                                   *_time_fields(offset))  # time_from_start: a Duration
    return writer.bytes()


def decode_reference(data: bytes) -> ReferenceWindow:
    """Every point of /uwr/reference CDR, validated as ros.messages.decode_reference does."""
    reader = _Reader(data, 'reference')
    stamp_ns = reader.stamp_ns()
    reader.string()  # header.frame_id
    joint_names = reader.strings()
    points = []
    for _ in range(reader.count()):
        point = _reference_point(reader)
        if point is None:  # another layout (effort, more values) or an error: field by field
            values = reader.doubles(), reader.doubles(), reader.doubles(), reader.doubles()
            point = (reader.stamp_ns(), *values)  # positions, velocities, ..., effort
        points.append(point)
    return codec.reference_window(stamp_ns, joint_names, points)


def _reference_point(reader: _Reader):
    """The next point in one unpack when it has the layout encode_reference writes, else
    None with the reader where it was."""
    layout = _REFERENCE_POINT_AT[(reader.offset - _HEADER) % 8]
    try:
        (positions, x_d, velocities, xdot_d, accelerations, xddot_d, efforts, seconds,
         nanoseconds) = layout.unpack_from(reader.data, reader.offset)
    except struct.error:
        return None
    if (positions, velocities, accelerations, efforts) != _REFERENCE_POINT_COUNTS \
            or nanoseconds >= 1_000_000_000:
        return None
    reader.offset += layout.size
    return seconds * 1_000_000_000 + nanoseconds, (x_d,), (xdot_d,), (xddot_d,), ()


def encode_clock(stamp_ns: int) -> bytes:
    """/clock as CDR."""
    codec.check_stamp('clock', stamp_ns)
    writer = _Writer()
    writer.stamp(stamp_ns)
    return writer.bytes()


def decode_clock(data: bytes) -> int:
    """The time [ns] of a /clock CDR message (refused before time 0)."""
    return codec.check_stamp('clock', _Reader(data, 'clock').stamp_ns())


def encode_string(text: str) -> bytes:
    """A std_msgs/String (the controller status JSON) as CDR."""
    writer = _Writer()
    writer.string(text)
    return writer.bytes()


def decode_string(data: bytes) -> str:
    """The text of a std_msgs/String CDR message."""
    return _Reader(data, 'string').string()
