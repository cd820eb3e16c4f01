"""The emulator and the bridge's link over real TCP, without ROS: lockstep, fail-safe,
rejections survived, slow senders dropped, reconnection."""

import os
import socket
import threading
import time

from conftest import wait_for as _wait_for
import pytest

from uwr_msgs_json import station
from uwr_msgs_json.station import Endpoint, FrameReader
from uwr_msgs_json.station_link import LinkConfig, StationLink
from uwr_sim.plant_config import PlantConfig, make_plant
from uwr_sim.station_emulator import (
    ControlLines,
    EmulatorConfig,
    StationEmulator,
    parse_control_line,
)

KEY = bytes(range(32, 64))


class Running:
    """An emulator serving in a thread."""

    def __init__(self, mode='lockstep', port=0, control=False, **config) -> None:
        """Bind and start serving (control: reading control lines from a pipe whose write
        end is self.control)."""
        self.emulator = StationEmulator(KEY, PlantConfig(), EmulatorConfig(mode=mode, **config),
                                        port=port)
        self.stop = threading.Event()
        read_end, self.control = os.pipe() if control else (None, None)
        self.thread = threading.Thread(target=self.emulator.serve, args=(self.stop, read_end),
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
        if self.control is not None:
            os.close(self.control)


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
        self.link = StationLink(KEY, LinkConfig(station_port=port, mode=mode, **config),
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
        sock.sendall(endpoint.frame('command', 0, {'stamp_ns': time.time_ns(),
                                                   'omega_ref': 60.0}))
        assert wait_for(lambda: running.emulator.command == 60.0)
        assert wait_for(lambda: running.emulator.command == 0.0, 2.0)
        assert running.emulator.failsafe_trips == 1
        (held_at, held), (zeroed_at, zero) = running.emulator.command_events
        assert (held, zero) == (60.0, 0.0)
        # on the emulator's own clock: it tripped at the first check after the timeout
        [(check_before, check, command_at)] = running.emulator.hold.trip_checks
        assert check == zeroed_at and command_at == held_at
        assert check_before - held_at <= 0.2 < zeroed_at - held_at
    finally:
        sock.close()
        running.close()


def _open(sock, mode='lockstep', confirm=True) -> Endpoint:
    """A session with the emulator on sock, as the bridge opens it (hello, heartbeat, echo)."""
    endpoint = Endpoint(KEY, 'bridge', mode)
    sock.sendall(endpoint.hello(0))
    _receive(sock, endpoint, lambda: endpoint.session is not None)
    if confirm:
        sock.sendall(endpoint.frame('heartbeat', 0, {'sent_ns': 1, 'echo_ns': None}))
        _receive(sock, endpoint, lambda: endpoint.confirmed)
    return endpoint


def _receive(sock, endpoint, done, timeout=5.0) -> list:
    """Accept frames from sock until done() holds; return their (type, body)."""
    reader, got = FrameReader(), []
    sock.settimeout(timeout)
    while not done():
        for payload in reader.feed(sock.recv(4096), time.monotonic()):
            got.append(endpoint.accept(payload)[:2])
    return got


def _signed(document, sender='bridge') -> bytes:
    mac_key = station.direction_key(KEY, sender)
    return station.canonical({**document, 'mac': station._mac(mac_key, document)})


def test_bad_frames_are_counted_and_the_session_survives(lockstep):
    sock = socket.create_connection(('127.0.0.1', lockstep.port))
    try:
        endpoint = _open(sock)
        good = endpoint.frame('sync', 0, {})
        v = station.VERSION
        bad = [b'{nonsense', station.canonical({'v': 1}),
               station.canonical({'v': v, 'type': 'sync', 'session': endpoint.session,
                                  'seq': 99, 't_ns': 0, 'body': {}, 'mac': '0' * 64}),
               _signed({'v': v, 'type': 'sync', 'session': endpoint.session, 'seq': 99,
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
    link = StationLink(bytes(32), LinkConfig(station_port=lockstep.port, reconnect_min=0.05),
                       lambda *_: None, lambda *_: None)
    link.start()
    try:
        assert wait_for(lambda: lockstep.emulator.counts.get('rejected_bad_mac', 0) >= 2)
        assert not link.up and lockstep.emulator.active is None
    finally:
        link.stop()


DEEP = b'[' * 1100 + b']' * 1100  # 2.2 KB: a RecursionError in json.loads (v1 died of it)


def _frame(payload: bytes) -> bytes:
    return len(payload).to_bytes(4, 'big') + payload


def test_a_deeply_nested_frame_is_a_refusal_and_the_session_goes_on(lockstep):
    client = Client(lockstep.port)
    attacker = socket.create_connection(('127.0.0.1', lockstep.port))
    try:
        attacker.sendall(_frame(DEEP))
        counts = lockstep.emulator.counts
        assert wait_for(lambda: counts.get('closed_rejected') == 1)
        assert counts['rejected_malformed'] == 1 and lockstep.thread.is_alive()
        assert attacker.recv(10) == b''  # that one connection closed, nothing else
        client.link.send('sync', {})
        assert wait_for(lambda: len(client.states) == 1) and client.link.up
    finally:
        client.link.stop()
        attacker.close()


class AttackingStation:
    """A TCP server whose first `attacks` connections get `attack(sock)`; later ones are
    forwarded to the real emulator at `port` (so a link that survives reconnects there)."""

    def __init__(self, port: int, attack, attacks: int = 1) -> None:
        """Listen on a free port; serve in a thread."""
        self.target, self.attack, self.left = port, attack, attacks
        self.listener = socket.create_server(('127.0.0.1', 0))
        self.port = self.listener.getsockname()[1]
        self.threads = []
        threading.Thread(target=self._serve, daemon=True).start()

    def _serve(self) -> None:
        while True:
            try:
                sock, _ = self.listener.accept()
            except OSError:
                return
            if self.left > 0:
                self.left -= 1
                thread = threading.Thread(target=self._attack, args=(sock,), daemon=True)
            else:
                thread = threading.Thread(target=self._forward, args=(sock,), daemon=True)
            thread.start()
            self.threads.append(thread)

    def _attack(self, sock) -> None:
        with sock:
            try:
                self.attack(sock)
            except OSError:
                pass

    def _forward(self, sock) -> None:
        upstream = socket.create_connection(('127.0.0.1', self.target))

        def pump(source, sink):
            try:
                while data := source.recv(65536):
                    sink.sendall(data)
            except OSError:
                pass
            for end in (source, sink):
                end.close()
        threading.Thread(target=pump, args=(upstream, sock), daemon=True).start()
        pump(sock, upstream)

    def close(self) -> None:
        """Stop listening."""
        self.listener.close()


def _as_station(sock, then) -> None:
    """Open a genuine session as a key-holding station would, then call then(sock, endpoint)."""
    endpoint = Endpoint(KEY, 'station')
    _receive(sock, endpoint, lambda: endpoint.session is not None)
    sock.sendall(endpoint.hello(0))
    _receive(sock, endpoint, lambda: endpoint.confirmed)
    sock.sendall(endpoint.frame('heartbeat', 0, {'sent_ns': 1, 'echo_ns': None}))
    then(sock, endpoint)


@pytest.mark.parametrize('attack', ['deep_json_first', 'surrogate_from_a_key_holder',
                                    'huge_number_from_a_key_holder', 'reflected_hello'])
def test_the_bridge_link_thread_survives_every_attack_and_reconnects(lockstep, attack):
    def surrogate(sock, endpoint):
        document = {'v': station.VERSION, 'type': 'error', 'session': endpoint.session,
                    'seq': endpoint.sent_seq + 1, 't_ns': 0,
                    'body': {'code': 'x', 'message': '\ud800'}}  # breaks a logger
        sock.sendall(_frame(_signed(document, 'station')))
        time.sleep(0.3)

    def huge(sock, endpoint):
        document = {'v': station.VERSION, 'type': 'state', 'session': endpoint.session,
                    'seq': endpoint.sent_seq + 1, 't_ns': 0,
                    'body': {'stamp_ns': 0, 'x': 10 ** 400, 'xdot': 0.0, 'omega': 0.0,
                             'thrust_force': 0.0, 'sensors': {n: 'ok' for n in station.SENSORS}}}
        sock.sendall(_frame(_signed(document, 'station')))
        time.sleep(0.3)

    def reflect(sock):
        sock.sendall(Endpoint(KEY, 'bridge').hello(0))  # a bridge's hello, sent to a bridge
        time.sleep(0.3)

    attacks = {'deep_json_first': lambda sock: sock.sendall(_frame(DEEP)),
               'surrogate_from_a_key_holder': lambda sock: _as_station(sock, surrogate),
               'huge_number_from_a_key_holder': lambda sock: _as_station(sock, huge),
               'reflected_hello': reflect}
    fake = AttackingStation(lockstep.port, attacks[attack])
    states, events = [], []
    link = StationLink(KEY, LinkConfig(station_port=fake.port, reconnect_min=0.05,
                                       reconnect_max=0.1),
                       lambda kind, body: states.append(body) if kind == 'state' else None,
                       lambda up, why: events.append((up, why)))
    link.start()
    try:
        # the attack is refused, the link thread lives on and the next connection is genuine
        assert wait_for(lambda: link.up and link.counts['connects'] == (
            2 if attack.endswith('key_holder') else 1), 10), (link.last_reason, events)
        assert link._thread.is_alive()
        refused = {key for key in link.counts if key.startswith('rejected_')}
        expected = {'deep_json_first': 'rejected_malformed', 'reflected_hello': 'rejected_bad_mac',
                    'surrogate_from_a_key_holder': 'rejected_malformed',
                    'huge_number_from_a_key_holder': 'rejected_malformed'}[attack]
        assert expected in refused, (refused, events)
        link.send('sync', {})
        assert wait_for(lambda: len(states) == 1)
    finally:
        link.stop()
        fake.close()


def test_a_replayed_hello_neither_takes_over_nor_keeps_the_thrust(capfd):
    running = Running('realtime', failsafe_timeout=0.25)
    client = Client(running.port, 'realtime')
    replays = []
    try:
        hello = Endpoint(KEY, 'bridge', 'realtime').hello(0)  # a hello as captured on the wire
        assert wait_for(lambda: running.emulator.active is not None)
        legitimate = running.emulator.active
        client.link.send('command', {'stamp_ns': time.time_ns(), 'omega_ref': 60.0})
        assert wait_for(lambda: running.emulator.command == 60.0)
        deadline = time.monotonic() + 1.0
        while time.monotonic() < deadline:  # replayed every 0.15 s from new connections
            replay = socket.create_connection(('127.0.0.1', running.port))
            replay.sendall(hello)
            replays.append(replay)
            time.sleep(0.15)
        emulator = running.emulator
        assert emulator.active is legitimate and client.link.up  # never replaced
        assert emulator.counts['sessions'] == 1 and 'closed_replaced' not in emulator.counts
        # the bridge kept heartbeating, the replays kept coming: the thrust was zeroed anyway
        assert wait_for(lambda: emulator.failsafe_trips == 1)  # 0.25 s after the command
        assert emulator.command == 0.0
        assert wait_for(lambda: client.link.counts['sent_heartbeat'] > 5)
        assert emulator.failsafe_trips == 1
        assert wait_for(lambda: emulator.counts.get('rejected_unconfirmed', 0)
                        + emulator.counts.get('closed_evicted', 0) >= len(replays) - 4, 3)
    finally:
        client.link.stop()
        for replay in replays:
            replay.close()
        running.close()
    assert 'session from 127.0.0.1:' in capfd.readouterr().err


def test_frames_reflected_to_the_station_are_refused(lockstep):
    sock = socket.create_connection(('127.0.0.1', lockstep.port))
    try:
        endpoint = _open(sock)
        sock.sendall(endpoint.frame('sync', 0, {}))
        received = []
        reader = FrameReader()
        while not any(b'"type":"state"' in p for p in received):
            received += reader.feed(sock.recv(4096), time.monotonic())
        for payload in received:  # the station's own heartbeats and state, sent back
            sock.sendall(_frame(payload))
        counts = lockstep.emulator.counts
        assert wait_for(lambda: counts.get('rejected_bad_mac', 0) == len(received))
        assert counts['received_heartbeat'] == 1 and lockstep.emulator.step == 0
        sock.sendall(endpoint.frame('sync', 0, {}))  # the session itself goes on
        assert wait_for(lambda: counts.get('sent_state') == 2)
    finally:
        sock.close()


def test_replayed_hellos_cannot_fill_every_place_and_lock_the_bridge_out(lockstep):
    hello = Endpoint(KEY, 'bridge').hello(0)
    squatters = []
    for _ in range(8):  # twice the places, all unconfirmed
        squatter = socket.create_connection(('127.0.0.1', lockstep.port))
        squatter.sendall(hello)
        squatters.append(squatter)
    try:
        counts = lockstep.emulator.counts
        assert wait_for(lambda: counts.get('received_hello', 0) >= 4)
        client = Client(lockstep.port)  # gets in: the oldest unconfirmed one gives way
        try:
            client.link.send('sync', {})
            assert wait_for(lambda: len(client.states) == 1)
            assert counts['closed_evicted'] >= 1
        finally:
            client.link.stop()
    finally:
        for squatter in squatters:
            squatter.close()


def test_a_second_key_holder_taking_over_is_logged_and_told(lockstep, capfd):
    first = Client(lockstep.port)
    errors = []
    second = None
    try:
        first.link.on_frame = lambda kind, body: errors.append(body) if kind == 'error' else None
        second = Client(lockstep.port)
        assert wait_for(lambda: errors and errors[0]['code'] == 'replaced')
        assert 'another session took over from 127.0.0.1:' in errors[0]['message']
        err = capfd.readouterr().err
        assert 'takes over from 127.0.0.1:' in err and 'warning' in err
    finally:
        first.link.stop()
        if second is not None:
            second.link.stop()


def test_listening_beyond_loopback_is_warned_about(capfd):
    emulator = StationEmulator(KEY, PlantConfig(), EmulatorConfig(), host='0.0.0.0', port=0)
    emulator.listener.close()
    assert 'not on loopback' in capfd.readouterr().err
    assert station.is_loopback('127.0.0.1') and station.is_loopback('::1')
    assert station.is_loopback('localhost') and not station.is_loopback('0.0.0.0')
    assert not station.is_loopback('192.168.1.20') and not station.is_loopback('robot.local')


@pytest.mark.parametrize('line', [
    b'', b'\n', b'time_origin\n', b'time_origin 5', b'time_origin  5\n', b'time_origin 5 6\n',
    b'TIME_ORIGIN 5\n', b'time_origin nan\n', b'time_origin inf\n', b'time_origin -1\n',
    b'time_origin 1e11\n', b'time_origin 0x10\n', b'time_origin \xff\n',
    b'time_origin 5\r\n', b'time_origin ' + b'9' * 300 + b'\n', b'\x00' * 40 + b'\n'])
def test_a_bad_control_line_is_refused_with_its_reason(line):
    with pytest.raises(ValueError) as refused:
        parse_control_line(line)
    assert type(refused.value) is ValueError and str(refused.value)


def test_random_control_lines_are_only_ever_refused_or_taken():
    import random
    generator = random.Random(14)
    alphabet = b'time_origin 0123456789.e-+naif \n\x00\xff'
    for _ in range(5000):
        line = bytes(generator.choice(alphabet) for _ in range(generator.randrange(0, 40)))
        try:
            origin_ns = parse_control_line(line)
        except ValueError:
            continue
        assert 0 <= origin_ns <= 10 ** 19
    # as rclpy's double parameter, the sim node and the trajectory node take it
    assert parse_control_line(b'time_origin 1797500000.25\n') == round(1797500000.25 * 1e9)


def test_control_lines_are_the_same_however_the_input_is_chunked():
    import random
    generator = random.Random(7)
    data = b'a\n' + b'x' * 600 + b'\nb\n' + b'y' * 256 + b'\n' + b'z' * 255 + b'\nc'
    for _ in range(200):
        lines, cuts = ControlLines(), sorted(generator.sample(range(len(data)), 5))
        got = [line for start, end in zip([0, *cuts], [*cuts, len(data)])
               for line in lines.feed(data[start:end])]
        assert got == [b'a\n', None, b'b\n', None, b'z' * 255 + b'\n']
        assert lines.pending == b'c'


def test_the_control_input_moves_the_origin_before_it_came_and_survives_garbage(capfd):
    """What uwr_closed_loop writes to the emulator's stdin, over a real pipe: the origin
    moves while it is to come; junk, an overlong line and a late move are refused with the
    reason and change nothing; the end of the input ends only the reading."""
    origin_s = time.time() + 3600.0  # provisional, as the launcher gives it
    running = Running('realtime', time_origin=origin_s, control=True)
    emulator = running.emulator
    try:
        os.write(running.control, b'move it\n' + b'x' * 300)
        new_s = time.time() + 30.0
        os.write(running.control, f'\ntime_origin {new_s!r}\n'.encode())
        assert wait_for(lambda: emulator.counts.get('control') == 1)
        assert emulator.clock.origin_ns == round(new_s * 1e9)
        past_s = time.time() - 1.0
        os.write(running.control, f'time_origin {past_s!r}\n'.encode())
        assert wait_for(lambda: emulator.counts.get('rejected_control') == 3)
        assert emulator.clock.origin_ns == round(new_s * 1e9)
        os.close(running.control)
        running.control = None
        sock = socket.create_connection(('127.0.0.1', running.port))  # still serving
        try:
            _open(sock, 'realtime')
        finally:
            sock.close()
    finally:
        running.close()
    out = capfd.readouterr().out.splitlines()
    answers = [line for line in out if 'time origin' in line]
    assert answers[0].startswith('uwr_station_emulator: time origin refused: the one control')
    assert answers[1].endswith('refused: a control line is at most 256 bytes')
    assert answers[2] == ('uwr_station_emulator: time origin moved to '
                          f'{round(new_s * 1e9) * 1e-9:.9f} s')
    assert 'has passed already' in answers[3] and len(answers) == 4


class DelayingRelay(AttackingStation):
    """Passes the handshake and every byte, but holds the bridge->station bytes delay_s back
    (an on-path relay): the station gets each command delay_s late, the link stays up."""

    def __init__(self, port: int, delay_s: float) -> None:
        """Forward to the emulator at port."""
        self.delay_s = delay_s
        super().__init__(port, attack=None, attacks=0)

    def _forward(self, sock) -> None:
        upstream = socket.create_connection(('127.0.0.1', self.target))

        def pump(source, sink, delay_s):
            try:
                while data := source.recv(65536):
                    if delay_s:
                        threading.Timer(delay_s, self._send, (sink, data)).start()
                    else:
                        sink.sendall(data)
            except OSError:
                pass
        threading.Thread(target=pump, args=(upstream, sock, 0.0), daemon=True).start()
        pump(sock, upstream, self.delay_s)

    @staticmethod
    def _send(sink, data) -> None:
        try:
            sink.sendall(data)
        except OSError:
            pass


def test_a_command_held_back_on_the_way_is_refused_and_the_round_trip_drops_the_link():
    """The station refuses a non-zero command answering a state it sent longer ago than
    max_command_age (its own clock, no sync); the bridge's link drops on a heartbeat round
    trip over max_round_trip. Zero is always taken."""
    running = Running('realtime', failsafe_timeout=5.0, max_command_age=0.1)
    sock = socket.create_connection(('127.0.0.1', running.port))
    try:
        endpoint = _open(sock, 'realtime')
        old = time.time_ns() - 2_000_000_000  # the state it answers went out 2 s ago
        sock.sendall(endpoint.frame('command', 1, {'stamp_ns': old, 'omega_ref': 150.0}))
        future = time.time_ns() + 2_000_000_000  # a stamp this station never sent
        sock.sendall(endpoint.frame('command', 2, {'stamp_ns': future, 'omega_ref': 150.0}))
        assert wait_for(lambda: running.emulator.counts.get('stale_commands') == 2)
        assert running.emulator.command == 0.0
        sock.sendall(endpoint.frame('command', 3, {'stamp_ns': time.time_ns(),
                                                   'omega_ref': 40.0}))
        assert wait_for(lambda: running.emulator.command == 40.0)
        sock.sendall(endpoint.frame('command', 4, {'stamp_ns': old, 'omega_ref': 0.0}))
        assert wait_for(lambda: running.emulator.command == 0.0)  # a zero: always taken
    finally:
        sock.close()
        running.close()
    running = Running('realtime', failsafe_timeout=5.0)
    relay = DelayingRelay(running.port, delay_s=0.35)
    events = []
    link = StationLink(KEY, LinkConfig(station_port=relay.port, mode='realtime',
                                       max_round_trip=0.25, link_timeout=5.0),
                       lambda kind, body: None, lambda up, why: events.append((up, why)))
    link.start()
    try:
        # (here already the session's confirming heartbeat: the link never comes up)
        assert wait_for(lambda: link.counts['slow_round_trips'] >= 2, 10.0), link.last_reason
        assert 'heartbeat round trip' in link.last_reason and not link.up
        assert not any(up for up, _ in events)
    finally:
        link.stop()
        relay.close()
        running.close()
