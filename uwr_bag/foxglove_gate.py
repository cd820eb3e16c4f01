"""The gate in front of uwr_foxglove's WebSocket server: it reads each connection's HTTP
upgrade request, refuses an Origin or a Host not on the allow-lists (a web page in the
operator's browser can reach 127.0.0.1, and DNS rebinding gives it any Host name), and splices
the connections it lets in to the Foxglove SDK's server on a loopback port of its own.

No rclpy here. Bounded: a request head of at most MAX_HEAD_BYTES read within HEAD_TIMEOUT_S,
at most max_connections open at once; a connection past either is closed.
"""

import ipaddress
import selectors
import socket
import threading
import time
from typing import Callable, Dict, List, Optional, Sequence, Tuple
from urllib.parse import urlsplit

__all__ = ['DEFAULT_ORIGINS', 'MAX_HEAD_BYTES', 'HEAD_TIMEOUT_S', 'SUBPROTOCOL',
           'LEGACY_SUBPROTOCOL', 'request_headers', 'refusal', 'offered_subprotocols',
           'renamed_subprotocol', 'Gate']

#: The WebSocket subprotocol the Foxglove SDK's server speaks (and current Foxglove apps
#: offer, with the legacy one).
SUBPROTOCOL = 'foxglove.sdk.v1'
#: Its name before the SDK (ws-protocol, foxglove_bridge 0.8, Foxglove Studio, Lichtblick up to
#: 1.21): the same protocol under another name (foxglove/community discussion 1131), so a
#: client offering only it is let in under the new name, and told the name it offered.
LEGACY_SUBPROTOCOL = 'foxglove.websocket.v1'

#: Origins let in by default: the Foxglove web app, and pages served from this machine.
DEFAULT_ORIGINS = ('https://app.foxglove.dev', 'http://localhost', 'http://127.0.0.1',
                   'http://[::1]')
#: The largest HTTP upgrade request head read [bytes] (browsers send about 600).
MAX_HEAD_BYTES = 16384
#: How long a connection may take to send its request head [s].
HEAD_TIMEOUT_S = 5.0
_CHUNK = 65536
#: Bytes held for a slow reader before its sender is read no more. Small, with small socket
#: buffers toward the server, so that a client that stops reading is the server's to drop
#: messages for (its per-client backlog), not a growing buffer here.
_BACKLOG = 16384
_SOCKET_BUFFER = 16384  # SO_RCVBUF toward the server, SO_SNDBUF toward the client [bytes]


def request_headers(head: bytes) -> Dict[str, str]:
    """The headers of an HTTP request head (names lower-case); ValueError if it is not one."""
    try:
        text = head.decode('latin-1')
    except UnicodeDecodeError:  # pragma: no cover (latin-1 decodes every byte)
        raise ValueError('not an HTTP request') from None
    lines = text.split('\r\n')
    if len(lines[0].split(' ')) != 3 or not lines[0].endswith(('HTTP/1.1', 'HTTP/1.0')):
        raise ValueError('not an HTTP request')
    headers: Dict[str, str] = {}
    for line in lines[1:]:
        if not line:
            continue
        name, colon, value = line.partition(':')
        if not colon or not name or name != name.strip():
            raise ValueError(f'malformed header line {line[:60]!r}')
        key = name.lower()
        if key in headers and key in ('host', 'origin'):
            raise ValueError(f'{name} given twice')
        headers[key] = value.strip()
    return headers


def _host_name(authority: str) -> str:
    """The host of host[:port] or [v6]:port, lower-case."""
    authority = authority.strip().lower()
    if authority.startswith('['):
        return authority[:authority.find(']') + 1]
    return authority.rsplit(':', 1)[0] if authority.count(':') == 1 else authority


def _is_loopback_name(host: str) -> bool:
    if host == 'localhost':
        return True
    try:
        return ipaddress.ip_address(host.strip('[]')).is_loopback
    except ValueError:
        return False


def refusal(headers: Dict[str, str], origins: Sequence[str],
            hosts: Sequence[str]) -> Optional[str]:
    """Why a WebSocket upgrade with these headers is refused, or None to let it in.

    Host must be a loopback name or one of hosts (any port). Origin, when there is one (a
    browser always sends it; a program may not), must be one of origins by scheme and host
    (any port).
    """
    host = headers.get('host')
    if not host:
        return 'no Host header'
    name = _host_name(host)
    if not (_is_loopback_name(name) or name in {h.lower() for h in hosts}):
        return f'Host {host!r} is not allowed'
    origin = headers.get('origin')
    if origin is None:
        return None
    parts = urlsplit(origin.lower())
    for allowed in origins:
        wanted = urlsplit(allowed.lower())
        if parts.scheme == wanted.scheme and parts.hostname == wanted.hostname and (
                wanted.port is None or parts.port == wanted.port):
            return None
    return f'Origin {origin!r} is not allowed'


def offered_subprotocols(headers: Dict[str, str]) -> List[str]:
    """The subprotocols a WebSocket upgrade request offers, in its order."""
    return [name.strip() for name in headers.get('sec-websocket-protocol', '').split(',')
            if name.strip()]


def renamed_subprotocol(head: bytes, old: str, new: str) -> bytes:
    """An HTTP head (no final blank line) whose Sec-WebSocket-Protocol header says new
    where it said old."""
    lines = head.split(b'\r\n')
    for index, line in enumerate(lines[1:], start=1):
        name, colon, value = line.partition(b':')
        if colon and name.strip().lower() == b'sec-websocket-protocol':
            names = [item.strip() for item in value.decode('latin-1').split(',')]
            lines[index] = (name + b': ' + ', '.join(
                new if item == old else item for item in names).encode('latin-1'))
    return b'\r\n'.join(lines)


class Gate:
    """Listens on address:port and splices each allowed connection to upstream_port.

    on_event(text) is told of every connection let in or refused (with the client's address).
    addresses: the open connections' client addresses, in the order they were let in.
    """

    def __init__(self, address: str, port: int, upstream_port: int, origins: Sequence[str],
                 hosts: Sequence[str], on_event: Callable[[str], None],
                 max_connections: int = 32) -> None:
        """Bind and start the gate's thread."""
        self.upstream_port = upstream_port
        self.origins, self.hosts = tuple(origins), tuple(hosts)
        self.on_event = on_event
        self.max_connections = max_connections
        self.counts: Dict[str, int] = {'let_in': 0, 'refused': 0}
        self.addresses: List[str] = []  # client address of each connection let in, in order
        family = socket.AF_INET6 if ':' in address else socket.AF_INET
        self._listener = socket.socket(family, socket.SOCK_STREAM)
        self._listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self._listener.bind((address, port))
        self._listener.listen(64)
        self._listener.setblocking(False)
        self.port = self._listener.getsockname()[1]
        self._selector = selectors.DefaultSelector()
        self._selector.register(self._listener, selectors.EVENT_READ, ('listen', None))
        self._pending: Dict[socket.socket, Tuple[bytearray, float, str]] = {}
        self._peer: Dict[socket.socket, socket.socket] = {}  # spliced pairs, both ways
        self._outbox: Dict[socket.socket, bytearray] = {}
        # upstream sockets whose answer head is still to be renamed back (legacy clients)
        self._answers: Dict[socket.socket, bytearray] = {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True, name='foxglove gate')
        self._thread.start()

    # the loop -----------------------------------------------------------------------------
    def _run(self) -> None:
        while not self._stop.is_set():
            for key, events in self._selector.select(timeout=0.25):
                kind, _ = key.data
                try:
                    if kind == 'listen':
                        self._accept()
                    elif kind == 'head':
                        self._read_head(key.fileobj)
                    else:
                        self._pump(key.fileobj, events)
                except OSError:
                    self._close(key.fileobj)
            now = time.monotonic()
            for sock, (_, started, address) in list(self._pending.items()):
                if now - started > HEAD_TIMEOUT_S:
                    self._refuse(sock, address, 'no request head in time', answer=False)
        for sock in list(self._pending) + list(self._peer):
            self._close(sock)
        self._listener.close()

    def _accept(self) -> None:
        try:
            sock, peer = self._listener.accept()
        except BlockingIOError:
            return
        address = f'{peer[0]}:{peer[1]}'
        if len(self._pending) + len(self._peer) // 2 >= self.max_connections:
            self.counts['refused'] += 1
            sock.close()
            return
        sock.setblocking(False)
        self._pending[sock] = (bytearray(), time.monotonic(), address)
        self._selector.register(sock, selectors.EVENT_READ, ('head', None))

    def _read_head(self, sock: socket.socket) -> None:
        buffer, _, address = self._pending[sock]
        data = sock.recv(MAX_HEAD_BYTES + 1 - len(buffer))
        if not data:
            self._close(sock)
            return
        buffer += data
        end = buffer.find(b'\r\n\r\n')
        if end < 0:
            if len(buffer) > MAX_HEAD_BYTES:
                self._refuse(sock, address, f'request head over {MAX_HEAD_BYTES} bytes')
            return
        try:
            headers = request_headers(bytes(buffer[:end]))
            reason = refusal(headers, self.origins, self.hosts)
        except ValueError as error:
            reason = str(error)
        if reason is not None:
            self._refuse(sock, address, reason)
            return
        offered = offered_subprotocols(headers)
        legacy = LEGACY_SUBPROTOCOL in offered and SUBPROTOCOL not in offered
        if legacy:  # the same protocol: the server hears the name it speaks
            buffer = bytearray(renamed_subprotocol(bytes(buffer[:end]), LEGACY_SUBPROTOCOL,
                                                   SUBPROTOCOL)) + buffer[end:]
        upstream = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        upstream.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, _SOCKET_BUFFER)
        upstream.settimeout(5.0)
        upstream.connect(('127.0.0.1', self.upstream_port))
        upstream.setblocking(False)
        upstream.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, _SOCKET_BUFFER)
        del self._pending[sock]
        self._selector.unregister(sock)
        self._peer[sock], self._peer[upstream] = upstream, sock
        self._outbox[sock], self._outbox[upstream] = bytearray(), bytearray(buffer)
        if legacy:  # and the client hears the name it offered, in the server's answer
            self._answers[upstream] = bytearray()
        self._watch(sock)
        self._watch(upstream)
        self.counts['let_in'] += 1
        self.addresses.append(address)
        self.on_event(f'connection from {address} let in')

    def _refuse(self, sock: socket.socket, address: str, reason: str,
                answer: bool = True) -> None:
        self.counts['refused'] += 1
        self.on_event(f'connection from {address} refused: {reason}')
        if answer:
            try:
                sock.send(b'HTTP/1.1 403 Forbidden\r\nContent-Length: 0\r\n'
                          b'Connection: close\r\n\r\n')
            except OSError:
                pass
        self._close(sock)

    def _pump(self, sock: socket.socket, events: int) -> None:
        peer = self._peer.get(sock)
        if peer is None:
            return
        if events & selectors.EVENT_READ and len(self._outbox[peer]) < _BACKLOG:
            data = sock.recv(_CHUNK)
            if not data:
                self._close(sock)
                return
            if sock in self._answers:
                data = self._renamed_answer(sock, data)
            self._outbox[peer] += data
            self._flush(peer)
        if events & selectors.EVENT_WRITE:
            self._flush(sock)
        self._watch(sock)

    def _renamed_answer(self, upstream: socket.socket, data: bytes) -> bytes:
        """What of the server's answer may go to a legacy client now: nothing until its
        head is whole, then the head with the legacy name, and what followed it."""
        head = self._answers[upstream]
        head += data
        end = head.find(b'\r\n\r\n')
        if end < 0:
            if len(head) > MAX_HEAD_BYTES:
                raise OSError('the server answered with a head over MAX_HEAD_BYTES')
            return b''
        del self._answers[upstream]
        return renamed_subprotocol(bytes(head[:end]), SUBPROTOCOL, LEGACY_SUBPROTOCOL) + \
            bytes(head[end:])

    def _flush(self, sock: socket.socket) -> None:
        box = self._outbox.get(sock)
        if box:
            try:
                sent = sock.send(box)
            except BlockingIOError:
                sent = 0
            del box[:sent]
        if box is not None:
            self._watch(sock)
            self._watch(self._peer[sock])

    def _watch(self, sock: socket.socket) -> None:
        """Read from sock while its peer's backlog is small; write while its own is not
        empty (a slow reader holds its sender back, and nothing spins)."""
        peer = self._peer.get(sock)
        if peer is None:
            return
        mask = ((selectors.EVENT_READ if len(self._outbox[peer]) < _BACKLOG else 0)
                | (selectors.EVENT_WRITE if self._outbox[sock] else 0))
        registered = sock in self._selector.get_map()
        if not mask:
            if registered:
                self._selector.unregister(sock)
        elif registered:
            self._selector.modify(sock, mask, ('pump', None))
        else:
            self._selector.register(sock, mask, ('pump', None))

    def _close(self, sock: socket.socket) -> None:
        for each in (sock, self._peer.pop(sock, None)):
            if each is None:
                continue
            self._peer.pop(each, None)
            self._outbox.pop(each, None)
            self._answers.pop(each, None)
            self._pending.pop(each, None)
            if each in self._selector.get_map():
                self._selector.unregister(each)
            each.close()

    def stop(self) -> None:
        """Close every connection and the listener."""
        self._stop.set()
        self._thread.join(timeout=5.0)
