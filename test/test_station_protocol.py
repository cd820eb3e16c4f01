"""The station protocol without sockets: frames, every rejection, fuzzing, key files."""

import json
import os
import random

import pytest

from uwr_msgs_json import station
from uwr_msgs_json.station import (
    Endpoint,
    FrameReader,
    KeyFileError,
    ProtocolError,
    encode_frame,
    load_key,
)

KEY = bytes(range(32))
SENSORS = {name: 'ok' for name in station.SENSORS}
STATE = {'stamp_ns': 10_000_000, 'x': 0.1, 'xdot': 0.2, 'omega': 30.0, 'thrust_force': 1.5,
         'sensors': SENSORS}


def session():
    """A bridge and a station endpoint that exchanged hellos."""
    bridge, robot = Endpoint(KEY, 'bridge'), Endpoint(KEY, 'station')
    robot.accept(bridge.hello(1)[4:])
    bridge.accept(robot.hello(2)[4:])
    return bridge, robot


def payload(frame: bytes) -> bytes:
    """A frame without its length prefix."""
    return frame[station.HEADER_BYTES:]


def test_a_session_carries_every_frame_type():
    bridge, robot = session()
    assert bridge.session == robot.session and len(bridge.session) == 64
    frames = [('state', STATE), ('heartbeat', {'sent_ns': 5, 'echo_ns': None}),
              ('error', {'code': 'x', 'message': 'y'})]
    for frame_type, body in frames:
        assert robot.accept(payload(bridge.frame(frame_type, 3, body)))[:2] == (frame_type, body)
    command = {'stamp_ns': 10_000_000, 'omega_ref': -12.5}
    assert bridge.accept(payload(robot.frame('command', 4, command)))[:2] == ('command', command)
    assert robot.accept(payload(bridge.frame('sync', 5, {})))[0] == 'sync'


def _resigned(frame: dict) -> bytes:
    frame = dict(frame)
    frame.pop('mac', None)
    frame['mac'] = station._mac(KEY, frame)
    return station.canonical(frame)


def _good():
    bridge, robot = session()
    frame = json.loads(payload(bridge.frame('state', 3, STATE)))
    return bridge, robot, frame


@pytest.mark.parametrize('reason,make', [
    ('malformed', lambda f: b'{"v": 1, "type": '),
    ('malformed', lambda f: b'\xff\xfe not utf-8'),
    ('malformed', lambda f: b'[1, 2, 3]'),
    ('malformed', lambda f: _resigned(f).replace(b'0.1', b'NaN', 1)),
    ('malformed', lambda f: _resigned(f).replace(b'"x":0.1', b'"x":1e-1', 1)),
    ('bad_version', lambda f: _resigned({**f, 'v': 2})),
    ('bad_schema', lambda f: _resigned({k: v for k, v in f.items() if k != 't_ns'})),
    ('bad_schema', lambda f: _resigned({**f, 'extra': 1})),
    ('bad_schema', lambda f: _resigned({**f, 'body': {k: v for k, v in f['body'].items()
                                                      if k != 'x'}})),
    ('bad_schema', lambda f: _resigned({**f, 'body': {**f['body'], 'z': 0.0}})),
    ('bad_field', lambda f: _resigned({**f, 'body': {**f['body'], 'x': 'far'}})),
    ('bad_value', lambda f: _resigned({**f, 'body': {**f['body'], 'omega': 1e9}})),
    ('bad_field', lambda f: _resigned({**f, 'body': {**f['body'], 'sensors': {}}})),
    ('unknown_type', lambda f: _resigned({**f, 'type': 'launch'})),
    ('bad_mac', lambda f: station.canonical({**f, 'mac': '0' * 64})),
    ('bad_mac', lambda f: station.canonical({**f, 'seq': f['seq'] + 1})),
    ('malformed', lambda f: json.dumps(f).encode()),  # not canonical
    ('bad_session', lambda f: _resigned({**f, 'session': 'a' * 64})),
    ('seq_window', lambda f: _resigned({**f, 'seq': f['seq'] + station.SEQ_WINDOW + 1})),
])
def test_bad_frames_are_refused_with_their_reason(reason, make):
    _, robot, frame = _good()
    with pytest.raises(ProtocolError) as refused:
        robot.accept(make(frame))
    assert refused.value.reason == reason
    assert robot.received_seq == 0  # nothing was accepted


def test_a_replayed_frame_is_refused():
    bridge, robot = session()
    frame = payload(bridge.frame('state', 3, STATE))
    robot.accept(frame)
    with pytest.raises(ProtocolError, match='replayed_seq'):
        robot.accept(frame)
    other_bridge, other_robot = session()  # another session: the old frame never verifies
    with pytest.raises(ProtocolError, match='bad_session'):
        other_robot.accept(frame)


def test_frames_before_hello_and_a_second_hello_are_refused():
    bridge, robot = Endpoint(KEY, 'bridge'), Endpoint(KEY, 'station')
    with pytest.raises(ProtocolError, match='no_session'):
        bridge.frame('sync', 0, {})
    robot.accept(payload(bridge.hello(0)))
    with pytest.raises(ProtocolError, match='bad_sequence'):
        robot.accept(payload(Endpoint(KEY, 'bridge').hello(0)))
    with pytest.raises(ProtocolError, match='bad_mode'):
        Endpoint(KEY, 'station', 'realtime').accept(payload(bridge.hello(0)))


def test_oversize_frames_are_refused_on_both_sides():
    with pytest.raises(ProtocolError, match='oversize'):
        encode_frame(KEY, 'error', 'a' * 5000, 1, 0, {'code': 'x', 'message': 'y'})
    with pytest.raises(ProtocolError, match='oversize'):
        station.parse_frame(KEY, b' ' * (station.MAX_FRAME_BYTES + 1))
    with pytest.raises(ProtocolError, match='oversize'):
        FrameReader().feed((station.MAX_FRAME_BYTES + 1).to_bytes(4, 'big') + b'{', 0.0)


def test_frame_reader_splits_a_stream_and_drops_a_slow_sender():
    bridge, _ = session()
    frames = [bridge.frame('heartbeat', i, {'sent_ns': i, 'echo_ns': None}) for i in range(3)]
    stream = b''.join(frames)
    reader = FrameReader(frame_timeout=1.0)
    got = []
    for index in range(0, len(stream), 7):  # arbitrary TCP segmentation
        got += reader.feed(stream[index:index + 7], now=0.0)
    assert got == [payload(frame) for frame in frames]
    slow = FrameReader(frame_timeout=1.0)
    slow.feed(frames[0][:10], now=0.0)
    slow.feed(frames[0][10:11], now=0.9)
    with pytest.raises(ProtocolError, match='slow_sender'):
        slow.feed(frames[0][11:12], now=1.2)


def test_fuzz_ten_thousand_random_and_mutated_frames():
    rng = random.Random(20261215)
    bridge, robot = session()
    genuine = [payload(bridge.frame(t, i, b)) for i, (t, b) in enumerate(
        [('state', STATE), ('sync', {}), ('heartbeat', {'sent_ns': 1, 'echo_ns': 2}),
         ('command', {'stamp_ns': 3, 'omega_ref': 4.0})] * 5)]
    accepted, refused = [], 0
    for trial in range(10_000):
        if trial % 3 == 0:
            data = bytes(rng.randrange(256) for _ in range(rng.randrange(1, 300)))
        else:
            data = bytearray(rng.choice(genuine))
            for _ in range(rng.randrange(1, 6)):
                operation = rng.randrange(3)
                position = rng.randrange(len(data))
                if operation == 0:
                    data[position] = rng.randrange(256)
                elif operation == 1:
                    del data[position]
                else:
                    data.insert(position, rng.randrange(256))
            data = bytes(data)
        try:
            robot.accept(data)
            accepted.append(data)
        except ProtocolError:
            refused += 1
        reader = FrameReader()
        try:
            reader.feed(data, 0.0)
        except ProtocolError:
            pass
    # A mutated frame that still verifies would be an HMAC collision; the genuine frames were
    # never sent to this endpoint, so none may pass as new either (their seq is checked too).
    for data in genuine:
        try:
            robot.accept(data)
            accepted.append(data)
        except ProtocolError:
            refused += 1
    assert refused + len(accepted) == 10_000 + len(genuine)
    assert set(accepted) <= set(genuine)  # nothing but untouched genuine frames ...
    assert len(set(accepted)) == len(accepted) >= 1  # ... each at most once


@pytest.mark.parametrize('mode,content,message', [
    (0o600, 'ab' * 8, 'shorter than 32 bytes'),
    (0o644, 'ab' * 32, 'readable or writable by others'),
    (0o640, 'ab' * 32, 'readable or writable by others'),
])
def test_key_files_are_checked(tmp_path, mode, content, message):
    path = tmp_path / 'key'
    path.write_text(content)
    os.chmod(path, mode)
    with pytest.raises(KeyFileError, match=message):
        load_key(str(path))


def test_key_file_missing_or_absent_and_a_good_one(tmp_path):
    with pytest.raises(KeyFileError, match='there is no built-in key'):
        load_key('')
    with pytest.raises(KeyFileError, match='No such file'):
        load_key(str(tmp_path / 'none'))
    path = tmp_path / 'key'
    path.write_text(KEY.hex() + '\n')
    os.chmod(path, 0o600)
    assert load_key(str(path)) == KEY


def test_the_published_json_schema_is_the_one_enforced():
    path = os.path.join(os.path.dirname(__file__), '..', 'docs', 'station_protocol.schema.json')
    with open(path) as stream:
        published = json.load(stream)
    assert published == json.loads(json.dumps(station.json_schema()))
    by_type = {item['properties']['type']['const']: item for item in published['oneOf']}
    assert set(by_type) == set(station.BODIES)
    for frame_type, body in station.BODIES.items():
        assert by_type[frame_type]['properties']['body']['required'] == list(body)
