"""The emulator and the bridge's link over real TCP, without ROS: lockstep, fail-safe,
rejections survived, slow senders dropped, reconnection."""

import socket
import threading
import time

from conftest import wait_for as _wait_for
import pytest

from uwr_msgs_json import station
from uwr_msgs_json.station import Endpoint, FrameReader
from uwr_msgs_json.station_link import LinkConfig, StationLink
from uwr_sim.closed_loop import PlantConfig, make_plant
from uwr_sim.station_emulator import EmulatorConfig, StationEmulator

KEY = bytes(range(32, 64))


class Running:
    """An emulator serving in a thread."""

    def __init__(self, mode='lockstep', port=0, **config) -> None:
        """Bind and start serving."""
        self.emulator = StationEmulator(KEY, PlantConfig(), EmulatorConfig(mode=mode, **config),
                                        port=port)
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self.emulator.serve, args=(self.stop,),
                                       daemon=True)
        self.thread.start()

    @property
    def port(self) -> int:
        """The port it listens on."""
        return self.emulator.port

    def close(self) -> None:
        """Stop serving."""
        self.stop.set()
        self.thread.join(timeout=5)


@pytest.fixture
def lockstep():
    """A lockstep emulator."""
    running = Running()
    yield running
    running.close()


def wait_for(predicate, timeout: float = 5.0) -> bool:
    """conftest.wait_for with a 5 s default."""
    return _wait_for(predicate, timeout)


class Client:
    """A link to the emulator collecting the states it gets."""

    def __init__(self, port, mode='lockstep', **config) -> None:
        """Connect (in the background)."""
        self.states, self.events = [], []
        self.link = StationLink(KEY, LinkConfig(port=port, mode=mode, **config),
                                lambda kind, body: self.states.append(body) if kind == 'state'
                                else None, lambda up, why: self.events.append((up, why)))
        self.link.start()
        assert wait_for(lambda: self.link.up), self.link.last_reason


def test_lockstep_steps_exactly_like_the_plant(lockstep):
    client = Client(lockstep.port)
    try:
        plant = make_plant(PlantConfig())
        client.link.send('sync', {})
        commands = [40.0 * ((-1) ** (k // 50)) for k in range(200)]
        for k, omega_ref in enumerate(commands):
            assert wait_for(lambda k=k: len(client.states) == k + 1)
            state = client.states[k]
            assert state['stamp_ns'] == k * 10_000_000
            assert (state['x'], state['xdot'], state['omega']) == (
                plant.state.x, plant.state.xdot, plant.state.omega)
            client.link.send('command', {'stamp_ns': k * 10_000_000, 'omega_ref': omega_ref})
            plant.advance(omega_ref, 0.01)
        assert wait_for(lambda: len(client.states) == 201)
        assert client.states[-1]['x'] == plant.state.x
    finally:
        client.link.stop()


def test_failsafe_zeroes_the_thrust_within_its_timeout():
    running = Running('realtime', failsafe_timeout=0.2)
    sock = socket.create_connection(('127.0.0.1', running.port))
    try:
        endpoint = _open(sock, 'realtime')
        silent_from = time.monotonic()  # the last frame: no more commands, no heartbeats
        sock.sendall(endpoint.frame('command', 0, {'stamp_ns': 0, 'omega_ref': 60.0}))
        assert wait_for(lambda: running.emulator.command == 60.0)
        assert wait_for(lambda: running.emulator.command == 0.0, 2.0)
        # within its timeout (plus the emulator's 10 ms loop and a noisy machine's slack)
        assert 0.2 <= time.monotonic() - silent_from < 0.2 + 0.3
        assert running.emulator.failsafe_trips == 1
    finally:
        sock.close()
        running.close()


def _open(sock, mode='lockstep') -> Endpoint:
    endpoint = Endpoint(KEY, 'bridge', mode)
    sock.sendall(endpoint.hello(0))
    reader = FrameReader()
    while endpoint.session is None:
        for payload in reader.feed(sock.recv(4096), time.monotonic()):
            if endpoint.session is None:
                endpoint.accept(payload)
    return endpoint


def _signed(document) -> bytes:
    return station.canonical({**document, 'mac': station._mac(KEY, document)})


def test_bad_frames_are_counted_and_the_session_survives(lockstep):
    sock = socket.create_connection(('127.0.0.1', lockstep.port))
    try:
        endpoint = _open(sock)
        good = endpoint.frame('sync', 0, {})
        bad = [b'{nonsense', station.canonical({'v': 2}),
               station.canonical({'v': 1, 'type': 'sync', 'session': endpoint.session,
                                  'seq': 99, 't_ns': 0, 'body': {}, 'mac': '0' * 64}),
               _signed({'v': 1, 'type': 'sync', 'session': endpoint.session, 'seq': 99,
                        't_ns': 0, 'body': {'x': 1}})]
        for payload in bad:
            sock.sendall(len(payload).to_bytes(4, 'big') + payload)
        sock.sendall(good)
        sock.sendall(good)  # a replay
        counts = lockstep.emulator.counts
        assert wait_for(lambda: counts.get('sent_state') == 1 and sum(
            v for k, v in counts.items() if k.startswith('rejected')) == 5)
        assert counts['rejected_malformed'] == 1 and counts['rejected_bad_version'] == 1
        assert counts['rejected_bad_mac'] == 1 and counts['rejected_bad_schema'] == 1
        assert counts['rejected_replayed_seq'] == 1
        sock.sendall(endpoint.frame('sync', 0, {}))  # still served
        assert wait_for(lambda: counts.get('sent_state') == 2)
    finally:
        sock.close()


def test_oversize_and_slow_senders_are_dropped_while_others_are_served(lockstep):
    huge = socket.create_connection(('127.0.0.1', lockstep.port))
    huge.sendall((station.MAX_FRAME_BYTES + 1).to_bytes(4, 'big') + b'{')
    slow = socket.create_connection(('127.0.0.1', lockstep.port))
    client = Client(lockstep.port)
    try:
        hello = Endpoint(KEY, 'bridge').hello(0)
        for byte in hello[:8]:  # one byte every 0.3 s: never a whole frame in 1 s
            try:
                slow.sendall(bytes([byte]))
            except OSError:
                break
            time.sleep(0.3)
        counts = lockstep.emulator.counts
        assert wait_for(lambda: counts.get('rejected_oversize') == 1)
        assert wait_for(lambda: counts.get('rejected_slow_sender', 0)
                        + counts.get('rejected_no_hello', 0) == 1)
        client.link.send('sync', {})
        assert wait_for(lambda: len(client.states) == 1)  # the genuine session goes on
        assert client.link.up
    finally:
        client.link.stop()
        huge.close()
        slow.close()


def test_the_link_reconnects_when_the_station_is_back():
    first = Running()
    port = first.port
    client = Client(port, link_timeout=0.3, reconnect_min=0.05, reconnect_max=0.2)
    try:
        assert wait_for(lambda: client.link.up, 5.0)  # else closing races the first connect
        first.close()
        assert wait_for(lambda: not client.link.up and client.events[-1][0] is False, 3.0)
        second = Running(port=port)
        try:
            assert wait_for(lambda: client.link.up, 5.0)
            client.link.send('sync', {})
            assert wait_for(lambda: len(client.states) == 1)
            assert client.link.counts['connects'] == 2
        finally:
            second.close()
    finally:
        client.link.stop()


def test_a_wrong_key_never_gets_a_session(lockstep):
    link = StationLink(bytes(32), LinkConfig(port=lockstep.port, reconnect_min=0.05),
                       lambda *_: None, lambda *_: None)
    link.start()
    try:
        assert wait_for(lambda: lockstep.emulator.counts.get('rejected_bad_mac', 0) >= 2)
        assert not link.up and lockstep.emulator.active is None
    finally:
        link.stop()
