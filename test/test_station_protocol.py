"""The station protocol without sockets: frames, every rejection, attacks, fuzzing, key files."""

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


def test_a_session_carries_every_frame_type_in_its_direction():
    bridge, robot = session()
    assert bridge.session == robot.session and len(bridge.session) == 64
    assert not bridge.confirmed and not robot.confirmed  # hellos prove nothing
    heartbeat, error = {'sent_ns': 5, 'echo_ns': None}, {'code': 'x', 'message': 'y'}
    for frame_type, body in [('state', STATE), ('heartbeat', heartbeat), ('error', error)]:
        assert bridge.accept(payload(robot.frame(frame_type, 3, body)))[:2] == (frame_type, body)
    assert bridge.confirmed
    command = {'stamp_ns': 10_000_000, 'omega_ref': -12.5}
    for frame_type, body in [('command', command), ('sync', {}), ('heartbeat', heartbeat),
                             ('error', error)]:
        assert robot.accept(payload(bridge.frame(frame_type, 4, body)))[:2] == (frame_type, body)
    assert robot.confirmed
    assert set(station.SENDS['bridge']) | set(station.SENDS['station']) == set(station.BODIES)
    with pytest.raises(ProtocolError, match='wrong_direction'):
        bridge.frame('state', 0, STATE)
    with pytest.raises(ProtocolError, match='wrong_direction'):
        robot.frame('command', 0, command)


STATION_KEY = station.direction_key(KEY, 'station')


def _resigned(frame: dict, mac_key: bytes = STATION_KEY) -> bytes:
    frame = dict(frame)
    frame.pop('mac', None)
    frame['mac'] = station._mac(mac_key, frame)
    return station.canonical(frame)


def _good():
    """A bridge that took a session's hello, and a state frame as the station signs it."""
    bridge, robot = session()
    frame = json.loads(payload(robot.frame('state', 3, STATE)))
    return bridge, frame


@pytest.mark.parametrize('reason,make', [
    ('malformed', lambda f: b'{"v": 1, "type": '),
    ('malformed', lambda f: b'\xff\xfe not utf-8'),
    ('malformed', lambda f: b'[1, 2, 3]'),
    ('malformed', lambda f: _resigned(f).replace(b'0.1', b'NaN', 1)),
    ('malformed', lambda f: _resigned(f).replace(b'"x":0.1', b'"x":1e-1', 1)),
    ('bad_version', lambda f: _resigned({**f, 'v': 1})),
    ('bad_mac', lambda f: _resigned(f, KEY)),  # the v1 MAC: the pre-shared key itself
    ('bad_mac', lambda f: _resigned(f, station.direction_key(KEY, 'bridge'))),  # reflected
    ('wrong_direction', lambda f: _resigned({**f, 'type': 'command', 'body': {
        'stamp_ns': 0, 'omega_ref': 1.0}})),
    ('malformed', lambda f: _resigned(f).replace(b'"x":0.1', b'"x":0.1,"x":0.1', 1)),
    ('malformed', lambda f: _resigned(f).replace(b'"x":0.1', b'"x":[0.1]', 1)),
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
    bridge, frame = _good()
    with pytest.raises(ProtocolError) as refused:
        bridge.accept(make(frame))
    assert refused.value.reason == reason
    assert bridge.received_seq == 0 and not bridge.confirmed  # nothing was accepted


def test_a_replayed_frame_is_refused():
    bridge, robot = session()
    frame = payload(robot.frame('state', 3, STATE))
    bridge.accept(frame)
    with pytest.raises(ProtocolError, match='replayed_seq'):
        bridge.accept(frame)
    other_bridge, other_robot = session()  # another session: the old frame never verifies
    with pytest.raises(ProtocolError, match='bad_session'):
        other_bridge.accept(frame)


def test_reflected_frames_never_verify():
    """Every frame a side sent, sent back to it, is refused: the MAC is keyed by the sender."""
    bridge, robot = session()
    sent_by_robot = [robot.frame(t, 1, b) for t, b in [
        ('state', STATE), ('heartbeat', {'sent_ns': 1, 'echo_ns': None}),
        ('error', {'code': 'x', 'message': 'y'})]]
    sent_by_bridge = [bridge.frame(t, 1, b) for t, b in [
        ('command', {'stamp_ns': 0, 'omega_ref': 60.0}), ('sync', {}),
        ('heartbeat', {'sent_ns': 1, 'echo_ns': None})]]
    for receiver, frames in ((robot, sent_by_robot), (bridge, sent_by_bridge)):
        for frame in frames:
            with pytest.raises(ProtocolError, match='bad_mac'):
                receiver.accept(payload(frame))
        assert not receiver.confirmed and receiver.received_seq == 0
    with pytest.raises(ProtocolError, match='bad_mac'):  # a side's own hello, reflected
        Endpoint(KEY, 'station').accept(payload(robot.hello(0)))


@pytest.mark.parametrize('name,data', [
    ('nested arrays', b'[' * 1100 + b']' * 1100),
    ('nested objects', b'{"a":' * 600 + b'1' + b'}' * 600),
    ('nesting after a string', b'{"a":"[{","b":' + b'{"c":' * 5 + b'1' + b'}' * 6),
    ('a huge integer', b'{"body":{"omega_ref":1' + b'0' * 400 + b'}}'),
    ('a long float', b'{"t":0.' + b'1' * 40 + b'}'),
    ('an infinite float', b'{"v":2,"x":1e999}'),
    ('a lone surrogate', b'{"v":2,"type":"\\ud800"}'),
    ('a duplicate key', b'{"v":2,"v":2}'),
    ('an unclosed string', b'{"v":2,"type":"' + b'\\"' * 1000),
    ('invalid utf-8', b'{"v":2,"type":"\xed\xa0\x80"}'),
])
def test_structure_attacks_are_refused_without_parsing_them(name, data):
    assert len(data) <= station.MAX_FRAME_BYTES, name
    for receiver in session():
        with pytest.raises(ProtocolError) as refused:
            receiver.accept(data)
        assert refused.value.reason in ('malformed', 'bad_version', 'bad_schema'), name


def test_a_huge_number_in_a_signed_frame_is_refused_not_raised():
    """A key holder's omega_ref = 10**400 (an OverflowError in v1) is a refusal."""
    bridge, robot = session()
    document = {'v': station.VERSION, 'type': 'command', 'session': bridge.session, 'seq': 1,
                't_ns': 0, 'body': {'stamp_ns': 0, 'omega_ref': 10 ** 400}}
    signed = _resigned(document, station.direction_key(KEY, 'bridge'))
    with pytest.raises(ProtocolError, match='malformed'):
        robot.accept(signed)
    document['body']['omega_ref'] = 10 ** 30  # an integer the parser takes, beyond the limit
    with pytest.raises(ProtocolError, match='bad_value'):
        robot.accept(_resigned(document, station.direction_key(KEY, 'bridge')))
    text = {'v': station.VERSION, 'type': 'error', 'session': bridge.session, 'seq': 1,
            't_ns': 0, 'body': {'code': 'x', 'message': '\ud800'}}
    signed = station.canonical({**text, 'mac': station._mac(STATION_KEY, text)})
    with pytest.raises(ProtocolError, match='malformed'):  # would break a logger
        bridge.accept(signed)


def test_the_structure_check_takes_linear_time():
    """A 4 KB frame built to make a backtracking scanner quadratic costs what any frame does.

    Each cost is the best of 15 interleaved rounds: a preemption only ever adds time (one
    round of two suites on two cores took 36 ms against 0.7 ms), a quadratic scan is slow
    in every round."""
    import time
    worst = b'"' + b'\\"' * 2047
    ordinary = bytes(random.Random(1).randrange(32, 127) for _ in range(len(worst)))
    timings = {'worst': [], 'ordinary': []}
    for _ in range(15):
        for name, data in (('worst', worst), ('ordinary', ordinary)):
            start = time.perf_counter()
            for _ in range(20):
                try:
                    station._check_structure(data)
                except ProtocolError:
                    pass
            timings[name].append(time.perf_counter() - start)
    best = {name: min(rounds) for name, rounds in timings.items()}
    assert best['worst'] < 20 * best['ordinary'] + 0.01, best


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
        encode_frame(KEY, 'bridge', 'error', 'a' * 5000, 1, 0, {'code': 'x', 'message': 'y'})
    with pytest.raises(ProtocolError, match='oversize'):
        station.parse_frame(KEY, 'bridge', b' ' * (station.MAX_FRAME_BYTES + 1))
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


def _attacks(rng, bridge, robot, other_session):
    """Structure and protocol attacks on the robot side, each a payload (one per call)."""
    kind = rng.randrange(8)
    depth = rng.randrange(4, 600)  # within a frame's size: it reaches the parser's checks
    if kind == 0:
        return rng.choice([b'[' * depth + b']' * depth, b'{"a":' * depth + b'0' + b'}' * depth])
    if kind == 1:
        digits = b'9' * rng.randrange(33, 3000)
        return b'{"v":2,"body":{"omega_ref":' + rng.choice([digits, b'1e' + digits]) + b'}}'
    if kind == 2:
        return b'{"v":2,"type":"\\u' + rng.choice([b'd800', b'dfff', b'dbff']) + b'"}'
    if kind == 3:
        return b'{"v":2,"v":2,"type":"sync"}'
    if kind == 4:  # a replayed hello
        return payload(Endpoint(KEY, 'bridge').hello(rng.randrange(10)))
    if kind == 5:  # reflected: what the robot itself sent
        return payload(robot.frame('heartbeat', 0, {'sent_ns': 0, 'echo_ns': None}))
    if kind == 6:  # a genuine frame of another session
        return payload(other_session.frame('command', 0, {'stamp_ns': 0, 'omega_ref': 60.0}))
    whole = payload(bridge.frame('sync', 0, {}))
    return whole[:rng.randrange(1, len(whole))]  # truncated


def test_fuzz_ten_thousand_random_mutated_and_attack_frames():
    rng = random.Random(20261215)
    bridge, robot = session()
    other_bridge, _ = session()
    genuine = [payload(bridge.frame(t, i, b)) for i, (t, b) in enumerate(
        [('sync', {}), ('heartbeat', {'sent_ns': 1, 'echo_ns': 2}),
         ('command', {'stamp_ns': 3, 'omega_ref': 4.0}),
         ('error', {'code': 'e', 'message': 'm'})] * 5)]
    accepted, refused = [], 0
    for trial in range(10_000):
        if trial % 4 == 0:
            data = bytes(rng.randrange(256) for _ in range(rng.randrange(1, 300)))
        elif trial % 4 == 1:
            data = _attacks(rng, bridge, robot, other_bridge)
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
    # only a genuine frame (a mutation that changed nothing) may have confirmed the session
    assert robot.confirmed == bool(accepted) and set(accepted) <= set(genuine)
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
    assert robot.confirmed  # and the legitimate session carried on


def _key_file(tmp_path, content, mode=0o600) -> str:
    path = tmp_path / 'key'
    path.write_bytes(content if isinstance(content, bytes) else content.encode())
    os.chmod(path, mode)
    return str(path)


@pytest.mark.parametrize('mode,content,message', [
    (0o600, 'ab' * 8, 'key of 8 bytes, shorter than 32'),
    (0o600, '0123456789abcdef' * 2, 'key of 16 bytes, shorter than 32'),  # 32 characters
    (0o600, '0123456789abcdef' * 4 + '0', 'odd number of hex digits'),  # 65 digits
    (0o600, ('0123456789abcdef' * 4)[:63], 'odd number of hex digits'),  # 63 digits
    (0o600, '00' * 32, 'weak key'),
    (0o600, 'abab' * 16, 'weak key'),
    (0o600, bytes(range(32, 96)), 'not hex text'),  # raw bytes: not an encoding we take
    (0o600, '0123456789abcdef' * 4 + 'x', 'not hex text'),
    (0o600, '0123456789abcdef' * 4 * 100, 'longer than'),  # read up to a cap, then refused
    (0o644, 'ab' * 32, 'readable or writable by others'),
    (0o640, 'ab' * 32, 'readable or writable by others'),
])
def test_key_files_are_checked(tmp_path, mode, content, message):
    with pytest.raises(KeyFileError, match=message):
        load_key(_key_file(tmp_path, content, mode))


def test_key_file_missing_or_absent_and_a_good_one(tmp_path):
    with pytest.raises(KeyFileError, match='there is no built-in key'):
        load_key('')
    with pytest.raises(KeyFileError, match='No such file'):
        load_key(str(tmp_path / 'none'))
    assert load_key(_key_file(tmp_path, KEY.hex() + '\n')) == KEY
    assert load_key(_key_file(tmp_path, (KEY * 2).hex().upper())) == KEY * 2


def test_a_key_file_behind_a_link_or_not_a_file_or_not_ours_is_refused(tmp_path):
    real = _key_file(tmp_path, KEY.hex())
    link = tmp_path / 'link'
    link.symlink_to(real)
    with pytest.raises(KeyFileError, match='symbolic link'):
        load_key(str(link))
    fifo = tmp_path / 'fifo'
    os.mkfifo(fifo, 0o600)  # opened without blocking, then refused
    with pytest.raises(KeyFileError, match='not a regular file'):
        load_key(str(fifo))
    with pytest.raises(KeyFileError, match='not a regular file'):
        load_key(str(tmp_path))
    if os.geteuid() == 0:
        os.chown(real, 12345, -1)
        with pytest.raises(KeyFileError, match='owned by uid 12345'):
            load_key(real)


def test_a_key_file_is_created_afresh_never_written_through(tmp_path):
    target = tmp_path / 'victim'
    target.write_text('precious')
    path = tmp_path / 'station.key'
    path.symlink_to(target)  # planted by someone else: removed, never followed
    key = station.create_key_file(str(path))
    assert target.read_text() == 'precious' and not path.is_symlink()
    assert os.stat(path).st_mode & 0o777 == 0o600 and load_key(str(path)) == key
    assert station.create_key_file(str(path)) != key  # a new key each time


def test_the_published_json_schema_is_the_one_enforced():
    path = os.path.join(os.path.dirname(__file__), '..', 'docs', 'station_protocol.schema.json')
    with open(path) as stream:
        published = json.load(stream)
    assert published == json.loads(json.dumps(station.json_schema()))
    by_type = {item['properties']['type']['const']: item for item in published['oneOf']}
    assert set(by_type) == set(station.BODIES)
    for frame_type, body in station.BODIES.items():
        assert by_type[frame_type]['properties']['body']['required'] == list(body)
