"""The bridge's end of the station link: connect, authenticate, heartbeat, reconnect.

A thread of its own owns the TCP connection: it connects with exponential backoff, opens
the session (hello both ways, then a heartbeat that the station must answer under the new
session: only then is the link up), reads frames and hands each accepted one to on_frame,
sends heartbeats, and declares the link down when nothing arrived for link_timeout. No
exception ends the thread: whatever goes wrong drops the connection and it is made again.
send() may be called from any thread. Pure (no rclpy).
"""

import collections
from dataclasses import dataclass
import select
import socket
import threading
import time
from typing import Callable, Dict, Optional

from uwr_msgs_json.parameters import setting
from uwr_msgs_json.station import (
    DEFAULT_PORT,
    MAX_REJECTIONS,
    Endpoint,
    FrameReader,
    ProtocolError,
)

__all__ = ['LinkConfig', 'StationLink']

@dataclass(frozen=True)
class LinkConfig:
    """Where the station is and how the link behaves (seconds): uwr_station_bridge's
    parameters of the same names come from these fields."""

    station_host: str = setting('127.0.0.1', 'station address')
    station_port: int = setting(DEFAULT_PORT, 'station TCP port', 1, 65535)
    mode: str = 'lockstep'
    heartbeat_period: float = setting(0.1, 'heartbeat period [s]', 1e-3, 60.0)
    link_timeout: float = setting(0.5, 'nothing from the station for this long [s]: link '
                                  'down', 1e-3, 60.0)
    max_round_trip: float = setting(0.25, 'a heartbeat round trip over this [s] drops the link '
                                    '(a relay holding bytes back: the station refuses old '
                                    'commands too)', 1e-3, 60.0)
    connect_timeout: float = setting(1.0, 'TCP connect timeout [s]', 1e-3, 60.0)
    reconnect_min: float = setting(0.1, 'first reconnect delay [s] (doubles)', 1e-3, 60.0)
    reconnect_max: float = setting(2.0, 'longest reconnect delay [s]', 1e-3, 600.0)
    key_file: str = setting('', 'pre-shared key file (64 to 256 hex digits, owned by this '
                            'user, mode 600); required, there is no default key')
    frame_timeout: float = 1.0


class _LinkDown(Exception):
    pass


class StationLink:
    """One session at a time with the station, remade after any failure."""

    def __init__(self, key: bytes, config: LinkConfig,
                 on_frame: Callable[[str, dict], None],
                 on_link: Callable[[bool, str], None]) -> None:
        """on_frame(type, body) gets every accepted frame but hellos and heartbeats;
        on_link(up, reason) every change of the link state. Both run in the link thread."""
        self.key = key
        self.config = config
        self.on_frame = on_frame
        self.on_link = on_link
        self.up = False
        self.counts: Dict[str, int] = collections.Counter()
        self.round_trips = collections.deque(maxlen=1000)  # heartbeat RTT [s]
        self.last_reason = 'not connected yet'
        self._stop = threading.Event()
        self._send_lock = threading.Lock()
        self._sock: Optional[socket.socket] = None
        self._endpoint: Optional[Endpoint] = None
        self._reader: Optional[FrameReader] = None
        self._early: list = []
        self._thread = threading.Thread(target=self._run, name='station-link', daemon=True)

    def start(self) -> None:
        """Start the link thread."""
        self._thread.start()

    def stop(self) -> None:
        """Close the link and join the thread."""
        self._stop.set()
        self._thread.join(timeout=5.0)
        self._close()

    def send(self, frame_type: str, body: dict) -> bool:
        """Send one frame now; False when the link is down (nothing is queued)."""
        with self._send_lock:
            if not self.up or self._sock is None:
                self.counts['not_sent_link_down'] += 1
                return False
            try:
                self._sock.sendall(self._endpoint.frame(frame_type, time.time_ns(), body))
            except OSError as error:
                self.counts['send_failed'] += 1
                self.last_reason = f'send failed: {error}'
                return False
            self.counts[f'sent_{frame_type}'] += 1
            return True

    # the thread -------------------------------------------------------------------------
    def _run(self) -> None:
        backoff = self.config.reconnect_min
        while not self._stop.is_set():
            try:
                self._connect()
                backoff = self.config.reconnect_min
                self._serve()
            except (OSError, ProtocolError, _LinkDown) as error:
                reason = str(error) or error.__class__.__name__
                if isinstance(error, ProtocolError):
                    self.counts[f'rejected_{error.reason}'] += 1
                self._went_down(reason)
            except Exception as error:  # noqa: B902 - a fault must never end the link thread
                self.counts['link_errors'] += 1
                self._went_down(f'internal error: {error!r}')
            if self._stop.wait(backoff):
                break
            backoff = min(backoff * 2.0, self.config.reconnect_max)
        self._went_down('stopped')

    def _connect(self) -> None:
        self.counts['connect_attempts'] += 1
        sock = socket.create_connection((self.config.station_host, self.config.station_port),
                                        timeout=self.config.connect_timeout)
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        sock.settimeout(self.config.connect_timeout)
        endpoint = Endpoint(self.key, 'bridge', self.config.mode)
        reader = FrameReader(self.config.frame_timeout)
        try:
            sock.sendall(endpoint.hello(time.time_ns()))
            payloads = self._handshake(sock, endpoint, reader)
        except BaseException:
            sock.close()
            raise
        with self._send_lock:
            self._sock, self._endpoint, self._reader = sock, endpoint, reader
            self.up = True
        self.counts['connects'] += 1
        self.last_reason = 'connected'
        local, peer = sock.getsockname(), sock.getpeername()
        self.on_link(True, f'connected from {local[0]}:{local[1]} to {peer[0]}:{peer[1]}, '
                     f'session {endpoint.session[:8]}...')
        self._early = payloads  # frames that came in the same segment as the confirmation

    def _handshake(self, sock: socket.socket, endpoint: Endpoint, reader: FrameReader) -> list:
        """Take the station's hello, confirm the session with a heartbeat and wait for the
        station's first MAC'd frame under it (a replayed hello cannot give one); return
        the payloads that came after it."""
        deadline = time.monotonic() + self.config.frame_timeout
        payloads: list = []
        while not endpoint.confirmed:
            if time.monotonic() > deadline:
                raise _LinkDown('no hello from the station' if endpoint.session is None
                                else 'the station did not confirm the session')
            ready, _, _ = select.select([sock], [], [], 0.05)
            if not ready:
                continue
            data = sock.recv(65536)
            if not data:
                raise _LinkDown('the station closed the connection')
            payloads += reader.feed(data, time.monotonic())
            while payloads and not endpoint.confirmed:
                frame_type, body, _ = endpoint.accept(payloads.pop(0))
                if frame_type == 'hello':  # the first frame must be the station's hello
                    sock.sendall(endpoint.frame('heartbeat', time.time_ns(), {
                        'sent_ns': time.time_ns(), 'echo_ns': None}))
                    self.counts['sent_heartbeat'] += 1
                else:
                    self.counts[f'received_{frame_type}'] += 1
                    self._dispatch(frame_type, body)
        return payloads

    def _serve(self) -> None:
        sock, endpoint, reader = self._sock, self._endpoint, self._reader
        last_heard = time.monotonic()
        next_heartbeat = 0.0
        rejections = 0
        backlog, self._early = self._early, []
        while not self._stop.is_set():
            now = time.monotonic()
            if now >= next_heartbeat:
                next_heartbeat = now + self.config.heartbeat_period
                self.send('heartbeat', {'sent_ns': time.time_ns(), 'echo_ns': None})
            ready, _, _ = select.select([sock], [], [], min(0.01, max(
                0.0, next_heartbeat - time.monotonic())))
            now = time.monotonic()
            if ready or backlog:
                payloads, backlog = backlog, []
                if ready:
                    data = sock.recv(65536)
                    if not data:
                        raise _LinkDown('the station closed the connection')
                    payloads += reader.feed(data, now)
                for payload in payloads:
                    try:
                        frame_type, body, _ = endpoint.accept(payload)
                    except ProtocolError as error:
                        self.counts[f'rejected_{error.reason}'] += 1
                        rejections += 1
                        if rejections > MAX_REJECTIONS:
                            raise _LinkDown('too many rejected frames') from None
                        continue
                    last_heard = now
                    self.counts[f'received_{frame_type}'] += 1
                    self._dispatch(frame_type, body)
            else:
                reader.check(now)
            if now - last_heard > self.config.link_timeout:
                raise _LinkDown(f'nothing from the station for {self.config.link_timeout} s')

    def _dispatch(self, frame_type: str, body: dict) -> None:
        if frame_type == 'heartbeat':
            if body['echo_ns'] is not None:
                round_trip = max(0, time.time_ns() - body['echo_ns']) * 1e-9
                self.round_trips.append(round_trip)
                if round_trip > self.config.max_round_trip:
                    self.counts['slow_round_trips'] += 1
                    raise _LinkDown(f'heartbeat round trip {round_trip:.3f} s over '
                                    f'max_round_trip {self.config.max_round_trip:g} s')
            else:
                self.send('heartbeat', {'sent_ns': time.time_ns(), 'echo_ns': body['sent_ns']})
        else:
            try:
                self.on_frame(frame_type, body)
            except Exception as error:  # noqa: B902 - the handler's fault: count it, go on
                self.counts['handler_errors'] += 1
                self.last_reason = f'frame handler failed: {error!r}'

    def _close(self) -> None:
        with self._send_lock:
            if self._sock is not None:
                try:
                    self._sock.close()
                except OSError:
                    pass
            self._sock, self._endpoint = None, None

    def _went_down(self, reason: str) -> None:
        was_up = self.up
        with self._send_lock:
            self.up = False
        self._close()
        self.last_reason = reason
        if was_up:
            self.counts['disconnects'] += 1
            self.on_link(False, reason)
