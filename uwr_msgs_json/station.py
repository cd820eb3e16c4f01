"""The station protocol, once: authenticated JSON frames between the ROS bridge and the robot.

On the real system the robot's sensors and thrusters are reached through the Remote
Operating Station over the tether's Ethernet. Both sides speak this over TCP:

- a frame is a 4-byte big-endian length, then that many bytes of UTF-8 JSON (at most
  MAX_FRAME_BYTES);
- the JSON is an object with exactly the keys `v` (VERSION), `type`, `session`, `seq`,
  `t_ns`, `body` and `mac`, in canonical form (sorted keys, no spaces, no NaN); `mac` is
  HMAC-SHA256 (hex) over the canonical JSON of the other keys, under the *sender's* key:
  HMAC-SHA256(pre-shared key, DIRECTION_LABEL + role), so a frame sent back to its sender
  (reflected) never verifies; the pre-shared key has at least 32 bytes;
- before parsing, the structure is checked: no arrays, objects at most MAX_DEPTH deep, no
  number longer than MAX_NUMBER_CHARS, no duplicate key, no lone surrogate;
- each side opens with a `hello` (seq 0) carrying a fresh random nonce; every later frame
  carries `session` = the bridge's nonce + the station's nonce, so a frame of another
  session never verifies, and `seq` counts up from 1 per direction: a seq not above the last
  one accepted (a replay) or more than SEQ_WINDOW above it is refused. A hello proves
  nothing (it can be replayed): a session counts as confirmed only once a MAC'd frame under
  it arrived, which needs the key and the other side's fresh nonce;
- each role sends only its own frame types (SENDS); bodies per type are in BODIES: every
  key present, no other, of its type, numbers finite and within the contract's LIMITS.

Pure: no rclpy, no sockets (see `FrameReader` for the byte stream side).
"""

import hashlib
import hmac
import ipaddress
import json
import math
import os
import re
import secrets
import stat
from typing import Any, Dict, Optional, Tuple

from uwr_msgs_json.contract import LIMITS, MODES
from uwr_msgs_json.errors import ContractError

__all__ = ['VERSION', 'DEFAULT_PORT', 'MAX_REJECTIONS', 'MAX_FRAME_BYTES', 'SEQ_WINDOW',
           'BODIES', 'SENDS', 'SENSORS',
           'ProtocolError', 'KeyFileError', 'load_key', 'create_key_file', 'new_nonce',
           'Endpoint', 'FrameReader', 'encode_frame', 'parse_frame', 'HEADER_BYTES',
           'canonical', 'json_schema', 'is_loopback', 'peer_role']

VERSION = 2
#: The station's TCP port unless configured otherwise.
DEFAULT_PORT = 7788
#: Refused frames one connection may bring before either end closes it (and the bridge
#: connects again).
MAX_REJECTIONS = 100
MAX_FRAME_BYTES = 4096
HEADER_BYTES = 4
SEQ_WINDOW = 1000
MIN_KEY_BYTES = 32
MAX_KEY_BYTES = 128
MIN_DISTINCT_KEY_BYTES = 16  # a random 32-byte key has fewer with probability < 1e-14
MAX_DEPTH = 3  # frame -> body -> sensors
MAX_NUMBER_CHARS = 32
NONCE_HEX = 32
DIRECTION_LABEL = b'uwr station protocol v2, sent by '
SENSORS = ('laser', 'inclinometer', 'encoder')
SENSOR_STATES = ('ok', 'degraded', 'fault')
ROLES = ('bridge', 'station')
FRAME_KEYS = ('v', 'type', 'session', 'seq', 't_ns', 'body', 'mac')

#: Body schema per frame type: key -> kind ('x'... name a LIMITS entry; others are types).
BODIES: Dict[str, Dict[str, str]] = {
    'hello': {'role': 'role', 'nonce': 'nonce', 'mode': 'mode'},
    'sync': {},  # bridge -> station: send the current state now (lockstep start, resend)
    'state': {'stamp_ns': 'stamp', 'x': 'x', 'xdot': 'xdot', 'omega': 'omega',
              'thrust_force': 'thrust_force', 'sensors': 'sensors'},
    'command': {'stamp_ns': 'stamp', 'omega_ref': 'omega_ref'},
    'heartbeat': {'sent_ns': 'stamp', 'echo_ns': 'stamp_or_null'},
    'error': {'code': 'code', 'message': 'text'},
}

#: The frame types each role sends; a frame of the other role's types is refused.
SENDS: Dict[str, Tuple[str, ...]] = {
    'bridge': ('hello', 'sync', 'command', 'heartbeat', 'error'),
    'station': ('hello', 'state', 'heartbeat', 'error'),
}


class ProtocolError(ContractError):
    """A frame refused: the reason names what was wrong (counted by reason)."""

    def __init__(self, reason: str, detail: str) -> None:
        """reason is a short counter name (bad_mac, replayed_seq, ...); detail says more."""
        super().__init__(f'{reason}: {detail}')
        self.reason = reason


class KeyFileError(ValueError):
    """The pre-shared key file is missing, unsafe, badly encoded or weak."""


_HEX_KEY = re.compile(r'[0-9a-fA-F]+')


def load_key(path: Optional[str]) -> bytes:
    """The pre-shared key in path: hex text (64 to 256 hex digits, one line).

    The file must be a regular file (not reached through a symbolic link), owned by the user
    running this and readable by nobody else; it is checked on the open file (no race
    between the check and the read) and read up to a small cap.
    """
    if not path:
        raise KeyFileError('no key file given (key_file); there is no built-in key')
    flags = os.O_RDONLY | os.O_NOFOLLOW | os.O_NONBLOCK | getattr(os, 'O_CLOEXEC', 0)
    try:
        descriptor = os.open(path, flags)
    except OSError as error:
        if os.path.islink(path):
            raise KeyFileError(f'key file {path}: is a symbolic link; name the file '
                               'itself') from None
        raise KeyFileError(f'key file {path}: {error.strerror}') from None
    try:
        info = os.fstat(descriptor)
        if not stat.S_ISREG(info.st_mode):
            raise KeyFileError(f'key file {path}: not a regular file')
        if info.st_uid != os.geteuid():
            raise KeyFileError(f'key file {path}: owned by uid {info.st_uid}, not by this '
                               f'user (uid {os.geteuid()})')
        if info.st_mode & 0o077:
            raise KeyFileError(f'key file {path}: readable or writable by others (mode '
                               f'{stat.S_IMODE(info.st_mode):04o}); chmod 600 it')
        limit = 2 * MAX_KEY_BYTES + 8  # hex digits, a line end and some spaces
        data = os.read(descriptor, limit + 1)
    finally:
        os.close(descriptor)
    return _decode_key(path, data, limit)


def _decode_key(path: str, data: bytes, limit: int) -> bytes:
    if len(data) > limit:
        raise KeyFileError(f'key file {path}: longer than {limit} bytes; it must hold the '
                           f'key as {2 * MIN_KEY_BYTES} to {2 * MAX_KEY_BYTES} hex digits')
    try:
        text = data.decode('ascii').strip()
    except UnicodeDecodeError:
        text = None
    if text is None or not _HEX_KEY.fullmatch(text):
        raise KeyFileError(f'key file {path}: not hex text; it must hold the key as '
                           f'{2 * MIN_KEY_BYTES} to {2 * MAX_KEY_BYTES} hex digits')
    if len(text) % 2:
        raise KeyFileError(f'key file {path}: an odd number of hex digits ({len(text)})')
    key = bytes.fromhex(text)
    if len(key) < MIN_KEY_BYTES:
        raise KeyFileError(f'key file {path}: key of {len(key)} bytes, shorter than '
                           f'{MIN_KEY_BYTES} bytes ({2 * MIN_KEY_BYTES} hex digits)')
    if len(set(key)) < MIN_DISTINCT_KEY_BYTES:
        raise KeyFileError(f'key file {path}: weak key ({len(set(key))} distinct byte '
                           f'values); make a random one')
    return key


def create_key_file(path: str) -> bytes:
    """Write a fresh random key to path as hex (mode 600), never into a file that exists.

    An existing file there is removed first (a link is removed, never followed); if one is
    created again in between, this refuses rather than writing into it.
    """
    key = secrets.token_bytes(MIN_KEY_BYTES)
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW | getattr(os, 'O_CLOEXEC', 0)
    try:
        os.unlink(path)
    except FileNotFoundError:
        pass
    except OSError as error:
        raise KeyFileError(f'key file {path}: cannot replace it: {error.strerror}') from None
    try:
        descriptor = os.open(path, flags, 0o600)
    except OSError as error:
        raise KeyFileError(f'key file {path}: cannot create it: {error.strerror}') from None
    with os.fdopen(descriptor, 'w') as stream:
        stream.write(key.hex() + '\n')
    return key


def is_loopback(host: str) -> bool:
    """Whether host names only this machine (localhost or a loopback address)."""
    if host == 'localhost':
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def peer_role(role: str) -> str:
    """The role at the other end of a session."""
    return ROLES[1 - ROLES.index(role)]


def new_nonce() -> str:
    """A fresh session nonce (hex)."""
    return secrets.token_hex(NONCE_HEX // 2)


def canonical(document: Dict[str, Any]) -> bytes:
    """The one accepted encoding of a JSON document: sorted keys, no spaces, no NaN."""
    return json.dumps(document, sort_keys=True, separators=(',', ':'),
                      allow_nan=False).encode()


def direction_key(key: bytes, sender: str) -> bytes:
    """The MAC key of the frames that sender (a role) sends."""
    return hmac.new(key, DIRECTION_LABEL + sender.encode(), hashlib.sha256).digest()


def _mac(mac_key: bytes, document: Dict[str, Any]) -> str:
    return hmac.new(mac_key, canonical(document), hashlib.sha256).hexdigest()


def encode_frame(key: bytes, sender: str, frame_type: str, session: str, seq: int,
                 t_ns: int, body: Dict[str, Any]) -> bytes:
    """The bytes of one frame sender sends (length prefix included); the body is checked."""
    return _encode(direction_key(key, sender), frame_type, session, seq, t_ns, body)


def _encode(mac_key: bytes, frame_type: str, session: str, seq: int, t_ns: int,
            body: Dict[str, Any]) -> bytes:
    _check_body(frame_type, body)
    document = {'v': VERSION, 'type': frame_type, 'session': session, 'seq': seq,
                't_ns': t_ns, 'body': body}
    document['mac'] = _mac(mac_key, document)
    payload = canonical(document)
    if len(payload) > MAX_FRAME_BYTES:
        raise ProtocolError('oversize', f'{len(payload)} bytes > {MAX_FRAME_BYTES}')
    return len(payload).to_bytes(HEADER_BYTES, 'big') + payload


def _is_int(value) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _check_value(key: str, kind: str, value) -> None:
    where = f'body.{key}'
    if kind in LIMITS:
        if not isinstance(value, (int, float)) or isinstance(value, bool):
            raise ProtocolError('bad_field', f'{where} must be a number')
        if not math.isfinite(value) or abs(value) > LIMITS[kind]:
            raise ProtocolError('bad_value', f'{where} = {value!r} is not finite or beyond '
                                f'+-{LIMITS[kind]}')
    elif kind == 'stamp' or (kind == 'stamp_or_null' and value is not None):
        if not _is_int(value) or not 0 <= value < 2 ** 63:
            raise ProtocolError('bad_field', f'{where} must be an integer in [0, 2^63)')
    elif kind == 'stamp_or_null':
        pass
    elif kind == 'role':
        if value not in ROLES:
            raise ProtocolError('bad_field', f'{where} must be one of {", ".join(ROLES)}')
    elif kind == 'mode':
        if value not in MODES:
            raise ProtocolError('bad_field', f'{where} must be one of {", ".join(MODES)}')
    elif kind == 'nonce':
        if not isinstance(value, str) or len(value) != NONCE_HEX or any(
                c not in '0123456789abcdef' for c in value):
            raise ProtocolError('bad_field', f'{where} must be {NONCE_HEX} hex digits')
    elif kind == 'sensors':
        if not isinstance(value, dict) or set(value) != set(SENSORS) or any(
                item not in SENSOR_STATES for item in value.values()):
            raise ProtocolError('bad_field', f'{where} must map {", ".join(SENSORS)} to one '
                                f'of {", ".join(SENSOR_STATES)}')
    elif kind in ('code', 'text'):
        if not isinstance(value, str) or len(value) > 256:
            raise ProtocolError('bad_field', f'{where} must be a string of <= 256 chars')
    else:  # pragma: no cover - BODIES names only the kinds above
        raise AssertionError(kind)


def _check_body(frame_type: str, body) -> None:
    schema = BODIES.get(frame_type)
    if schema is None:
        raise ProtocolError('unknown_type', f'type {frame_type!r}')
    if not isinstance(body, dict):
        raise ProtocolError('bad_schema', 'body must be an object')
    missing, extra = sorted(set(schema) - set(body)), sorted(set(body) - set(schema))
    if missing or extra:
        raise ProtocolError('bad_schema', f'{frame_type} body: missing {missing}, '
                            f'extra {extra}')
    for key, kind in schema.items():
        _check_value(key, kind, body[key])


# A string runs to its closing quote or to the end of the payload: never a retry from a later
# quote (which would make a payload of escaped quotes cost quadratic time).
_STRING = re.compile(rb'"(?:[^"\\]|\\.)*(?:"|\\?\Z)', re.DOTALL)
_LONG_NUMBER = re.compile(rb'[-+.0-9eE]{%d,}' % (MAX_NUMBER_CHARS + 1))
_BRACES = re.compile(rb'[{}]')


def _check_structure(payload: bytes) -> None:
    """Refuse, before parsing, what no valid frame holds: arrays, deep nesting, long numbers."""
    skeleton = _STRING.sub(b'""', payload)
    if b'[' in skeleton:
        raise ProtocolError('malformed', 'an array (no frame has one)')
    depth = 0
    for brace in _BRACES.findall(skeleton):
        depth += 1 if brace == b'{' else -1
        if depth > MAX_DEPTH:
            raise ProtocolError('malformed', f'objects nested deeper than {MAX_DEPTH}')
    if _LONG_NUMBER.search(skeleton):
        raise ProtocolError('malformed', f'a number longer than {MAX_NUMBER_CHARS} '
                            'characters')


def _unique_pairs(pairs) -> dict:
    document = {}
    for key, value in pairs:
        if key in document:
            raise ValueError(f'duplicate key {key!r}')
        for text in (key, value):
            if isinstance(text, str):
                text.encode('utf-8')  # UnicodeEncodeError (a ValueError) on a lone surrogate
        document[key] = value
    return document


def parse_frame(key: bytes, sender: str, payload: bytes) -> Dict[str, Any]:
    """Check one frame's JSON payload (no length prefix) that sender sent: structure,
    syntax, MAC, then schema. Sequence and session are the Endpoint's business."""
    return _parse(direction_key(key, sender), payload)


def _parse(mac_key: bytes, payload: bytes) -> Dict[str, Any]:
    if len(payload) > MAX_FRAME_BYTES:
        raise ProtocolError('oversize', f'{len(payload)} bytes > {MAX_FRAME_BYTES}')
    _check_structure(payload)
    try:
        document = json.loads(payload.decode('utf-8'), parse_constant=_refuse_constant,
                              object_pairs_hook=_unique_pairs)
    except Exception as error:  # noqa: B902 - whatever the parser raises is a refusal
        raise ProtocolError('malformed', f'not JSON ({error.__class__.__name__})') from None
    if not isinstance(document, dict):
        raise ProtocolError('malformed', 'not a JSON object')
    if document.get('v') != VERSION:
        raise ProtocolError('bad_version', f'v = {document.get("v")!r}, expected {VERSION}')
    if set(document) != set(FRAME_KEYS):
        raise ProtocolError('bad_schema', f'keys {sorted(document)}, expected '
                            f'{sorted(FRAME_KEYS)}')
    try:
        in_canonical_form = canonical(document) == payload
        mac = document.pop('mac')
        expected = _mac(mac_key, document)
    except (TypeError, ValueError):
        raise ProtocolError('malformed', 'not canonical JSON') from None
    if not in_canonical_form:  # one encoding per frame: no malleable whitespace or key order
        raise ProtocolError('malformed', 'not in canonical form (sorted keys, no spaces)')
    if not isinstance(mac, str) or len(mac) != 64 or not mac.isascii() \
            or not hmac.compare_digest(mac, expected):
        raise ProtocolError('bad_mac', 'HMAC does not verify')
    if not isinstance(document['type'], str) or not isinstance(document['session'], str):
        raise ProtocolError('bad_schema', 'type and session must be strings')
    if not _is_int(document['seq']) or not _is_int(document['t_ns']) \
            or not 0 <= document['seq'] < 2 ** 63 or not 0 <= document['t_ns'] < 2 ** 63:
        raise ProtocolError('bad_schema', 'seq and t_ns must be integers in [0, 2^63)')
    _check_body(document['type'], document['body'])
    return document


def _refuse_constant(name: str):
    raise ValueError(f'{name} is not JSON')


class Endpoint:
    """One side of a session: numbers what it sends, checks what it receives.

    Open with hello() / accept() of the peer's hello; then frame() to send and accept() to
    receive. `confirmed` turns True with the first MAC'd frame of the session received.
    """

    def __init__(self, key: bytes, role: str, mode: str = 'lockstep') -> None:
        """role: 'bridge' (opens the session) or 'station'."""
        if role not in ROLES or mode not in MODES:
            raise ValueError(f'role must be in {ROLES} and mode in {MODES}')
        self.role = role
        self.mode = mode
        self._send_key = direction_key(key, role)
        self._receive_key = direction_key(key, peer_role(role))
        self._peer_sends = SENDS[peer_role(role)]
        self.nonce = new_nonce()
        self.peer_nonce: Optional[str] = None
        self.confirmed = False
        self.sent_seq = 0
        self.received_seq = 0

    @property
    def session(self) -> Optional[str]:
        """The session id (bridge nonce + station nonce), once both hellos are known."""
        if self.peer_nonce is None:
            return None
        ours, theirs = self.nonce, self.peer_nonce
        return ours + theirs if self.role == 'bridge' else theirs + ours

    def hello(self, t_ns: int) -> bytes:
        """This side's hello frame (seq 0, no session yet)."""
        return _encode(self._send_key, 'hello', '', 0, t_ns,
                       {'role': self.role, 'nonce': self.nonce, 'mode': self.mode})

    def frame(self, frame_type: str, t_ns: int, body: Dict[str, Any]) -> bytes:
        """The next frame of the session."""
        if self.session is None:
            raise ProtocolError('no_session', 'no hello received yet')
        if frame_type not in SENDS[self.role] or frame_type == 'hello':
            raise ProtocolError('wrong_direction', f'a {self.role} does not send '
                                f'{frame_type}')
        self.sent_seq += 1
        return _encode(self._send_key, frame_type, self.session, self.sent_seq, t_ns, body)

    def accept(self, payload: bytes) -> Tuple[str, Dict[str, Any], Dict[str, Any]]:
        """(type, body, whole frame) of a received payload, or ProtocolError."""
        frame = _parse(self._receive_key, payload)
        if frame['type'] not in self._peer_sends:
            raise ProtocolError('wrong_direction', f'{frame["type"]} is not sent by a '
                                f'{peer_role(self.role)}')
        if frame['type'] == 'hello':
            body = frame['body']
            if self.peer_nonce is not None:
                raise ProtocolError('bad_sequence', 'second hello in a session')
            if body['role'] == self.role or frame['seq'] != 0 or frame['session'] != '':
                raise ProtocolError('bad_sequence', 'hello from the same role or numbered')
            if body['mode'] != self.mode:
                raise ProtocolError('bad_mode', f'peer runs {body["mode"]}, we run '
                                    f'{self.mode}')
            self.peer_nonce = body['nonce']
            return 'hello', body, frame
        if self.session is None:
            raise ProtocolError('no_session', f'{frame["type"]} before hello')
        if frame['session'] != self.session:
            raise ProtocolError('bad_session', 'frame of another session')
        seq = frame['seq']
        if seq <= self.received_seq:
            raise ProtocolError('replayed_seq', f'seq {seq} <= last {self.received_seq}')
        if seq > self.received_seq + SEQ_WINDOW:
            raise ProtocolError('seq_window', f'seq {seq} > last {self.received_seq} + '
                                f'{SEQ_WINDOW}')
        self.received_seq = seq
        self.confirmed = True
        return frame['type'], frame['body'], frame


class FrameReader:
    """Splits a byte stream into frame payloads; refuses oversize or never-ending frames."""

    def __init__(self, frame_timeout: float = 1.0) -> None:
        """A frame must be complete within frame_timeout [s] of its first byte."""
        self.buffer = bytearray()
        self.frame_timeout = frame_timeout
        self.started: Optional[float] = None

    def feed(self, data: bytes, now: float) -> list:
        """Add received bytes; return the complete payloads (raise ProtocolError to drop)."""
        if data and not self.buffer:
            self.started = now
        self.buffer += data
        payloads = []
        while len(self.buffer) >= HEADER_BYTES:
            length = int.from_bytes(self.buffer[:HEADER_BYTES], 'big')
            if length > MAX_FRAME_BYTES or length == 0:
                raise ProtocolError('oversize', f'frame of {length} bytes announced')
            if len(self.buffer) < HEADER_BYTES + length:
                break
            payloads.append(bytes(self.buffer[HEADER_BYTES:HEADER_BYTES + length]))
            del self.buffer[:HEADER_BYTES + length]
            self.started = now if self.buffer else None
        self.check(now)
        return payloads

    def check(self, now: float) -> None:
        """Raise ProtocolError when a started frame is overdue (a slow-loris sender)."""
        if self.buffer and self.started is not None and now - self.started > self.frame_timeout:
            raise ProtocolError('slow_sender', f'frame incomplete after {self.frame_timeout} s')


def _kind_schema(kind: str) -> dict:
    if kind in LIMITS:
        return {'type': 'number', 'minimum': -LIMITS[kind], 'maximum': LIMITS[kind]}
    if kind == 'stamp':
        return {'type': 'integer', 'minimum': 0, 'maximum': 2 ** 63 - 1}
    if kind == 'stamp_or_null':
        return {'type': ['integer', 'null'], 'minimum': 0, 'maximum': 2 ** 63 - 1}
    if kind == 'role':
        return {'enum': list(ROLES)}
    if kind == 'mode':
        return {'enum': list(MODES)}
    if kind == 'nonce':
        return {'type': 'string', 'pattern': f'^[0-9a-f]{{{NONCE_HEX}}}$'}
    if kind == 'sensors':
        return {'type': 'object', 'additionalProperties': False, 'required': list(SENSORS),
                'properties': {name: {'enum': list(SENSOR_STATES)} for name in SENSORS}}
    return {'type': 'string', 'maxLength': 256}


def json_schema() -> dict:
    """JSON Schema (2020-12) of every frame, as parse_frame enforces it (MAC aside)."""
    frames = []
    for frame_type, body in BODIES.items():
        senders = ' and '.join(role for role in ROLES if frame_type in SENDS[role])
        frames.append({
            'description': f'{frame_type}, sent by the {senders}',
            'type': 'object', 'additionalProperties': False, 'required': list(FRAME_KEYS),
            'properties': {
                'v': {'const': VERSION}, 'type': {'const': frame_type},
                'session': {'type': 'string'},
                'seq': {'type': 'integer', 'minimum': 0, 'maximum': 2 ** 63 - 1},
                't_ns': {'type': 'integer', 'minimum': 0, 'maximum': 2 ** 63 - 1},
                'mac': {'type': 'string', 'pattern': '^[0-9a-f]{64}$'},
                'body': {'type': 'object', 'additionalProperties': False,
                         'required': list(body),
                         'properties': {key: _kind_schema(kind) for key, kind in body.items()}},
            }})
    return {'$schema': 'https://json-schema.org/draft/2020-12/schema',
            '$id': f'uwr.station.frame.v{VERSION}',
            'title': f'uwr station protocol frame, version {VERSION}',
            'description': 'One frame: 4-byte big-endian length, then this JSON in canonical '
                           'form (sorted keys, no spaces, no arrays, objects at most '
                           f'{MAX_DEPTH} deep, no duplicate keys); mac = hex HMAC-SHA256 over '
                           'the canonical JSON of the other keys, keyed with '
                           'HMAC-SHA256(pre-shared key, '
                           f'"{DIRECTION_LABEL.decode()}" + sender role).',
            'oneOf': frames}
