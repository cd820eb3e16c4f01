"""uwr_station_emulator: the robot side of the station protocol, on the plant model.

It stands in for the Remote Operating Station and the robot behind it: it listens on TCP,
opens an authenticated session with the bridge, sends state reports from the same plant code
as uwr_sim_node and applies thruster commands. lockstep: one state per `sync` or per command
answering the state it sent, advancing exactly one control period per command. realtime: it
integrates against wall time at the control period, holding the last command.

A session drives the robot only once it is confirmed (a MAC'd frame under it arrived; a
replayed hello confirms nothing); the newest confirmed session replaces the one before, and
every change is logged with the peer's address. Anything a connection sends that does not
parse is a refusal that may close that connection, never the emulator.

With --control-stdin it also reads lines on its standard input: `time_origin SECONDS` moves
eq. (29)'s time 0 while it has not come (uwr_closed_loop starts the path so once the loop is
closed); it answers each on stdout, `time origin moved to ...` or `time origin refused: ...`
(its control channel; the log on stderr has them too).

The fail-safe lives here, on the robot side: when no command arrived for failsafe_timeout,
the held thruster command becomes 0 (and stays 0 until a new command). Heartbeats keep the
link alive but never the thrust: a dead controller behind a live bridge still trips it. It
watches realtime runs: in lockstep the plant advances only on a step's own command and holds
still in between, so a step that waits (a loaded machine) endangers nothing.
"""

import argparse
from dataclasses import dataclass, field
import json
import os
import re
import selectors
import socket
import sys
import threading
import time
from typing import Dict, Optional, Sequence, Union

from uwr_control.metrics import LatencyTracker
from uwr_msgs_json import contract, early_signals, station
from uwr_msgs_json.cli import HelpFormatter, add_settings_options, run_cli, settings_from_args
from uwr_msgs_json.errors import ParameterError
from uwr_msgs_json.parameters import check_ranges, setting
from uwr_msgs_json.station import (
    DEFAULT_PORT,
    MAX_REJECTIONS,
    Endpoint,
    FrameReader,
    KeyFileError,
    ProtocolError,
    load_key,
)
from uwr_msgs_json.time_base import period_nanoseconds
from uwr_sim.plant_config import PlantConfig, make_plant, make_sensor
from uwr_sim.plant_side import CommandHold, RealtimeClock, advance_in_periods

__all__ = ['EmulatorConfig', 'StationEmulator', 'ControlLines', 'parse_control_line',
           'main']

PROGRAM = 'uwr_station_emulator'
MAX_CLIENTS = 4
MAX_CONTROL_LINE = 256  # bytes of one control line (stdin), its newline included
SENSORS_OK = {name: 'ok' for name in station.SENSORS}


@dataclass(frozen=True)
class EmulatorConfig:
    """How the emulator runs (SI units)."""

    mode: str = setting('lockstep', 'lockstep (a state per command) | realtime')
    control_period: float = setting(0.01, 'control period [s]', 1e-4, 10.0)
    time_origin: float = setting(-1.0, "realtime: wall time [s] where eq. (29)'s time is 0; "
                                 '< 0: the first session', -1.0, 1e10)
    failsafe_timeout: float = setting(0.25, 'no command for this long [s]: thrust command 0 '
                                      '(heartbeats do not count)', 1e-3, 60.0)
    heartbeat_period: float = setting(0.1, 'heartbeat period [s]', 1e-3, 60.0)
    max_command_age: float = setting(0.1, 'realtime: a non-zero command answering a state '
                                     'sent longer ago than this [s] (on this clock) is '
                                     'refused', 1e-3, 60.0)
    frame_timeout: float = setting(1.0, 'a frame (and the hello) must arrive complete '
                                   'within this [s]', 1e-3, 60.0)

    def __post_init__(self) -> None:
        """Refuse an unknown mode and values outside their ranges."""
        check_ranges(self, ValueError)
        if self.mode not in contract.MODES:
            raise ValueError(f'mode must be one of {", ".join(contract.MODES)}, got '
                             f'{self.mode!r}')


@dataclass
class _Client:
    sock: socket.socket
    address: str
    endpoint: Endpoint
    reader: FrameReader
    opened: float
    outgoing: bytearray = field(default_factory=bytearray)
    rejections: int = 0


class StationEmulator:
    """The robot side: a TCP server, the plant, the fail-safe."""

    def __init__(self, key: bytes, plant_config: PlantConfig = PlantConfig(),
                 config: EmulatorConfig = EmulatorConfig(), host: str = '127.0.0.1',
                 port: int = DEFAULT_PORT) -> None:
        """Build the plant and bind the listening socket (port 0 picks a free one)."""
        self.key = key
        self.config = config
        self.period_ns = period_nanoseconds(config.control_period)
        self.plant = make_plant(plant_config)
        self.sensor = make_sensor(plant_config)
        self.listener = socket.create_server((host, port), reuse_port=False)
        if not station.is_loopback(host):
            _log(f'warning: listening on {host}, not on loopback: any host that reaches it '
                 'may connect (only the key keeps it out)')
        self.listener.setblocking(False)
        self.port = self.listener.getsockname()[1]
        self.selector = selectors.DefaultSelector()
        self.selector.register(self.listener, selectors.EVENT_READ)
        self.clients: Dict[socket.socket, _Client] = {}
        self.active: Optional[_Client] = None
        self.step = 0
        self.counts: Dict[str, int] = {}
        self.latency = LatencyTracker(kept=100_000)
        self.hold = CommandHold(config.failsafe_timeout)  # commands only: heartbeats keep none
        origin = config.time_origin
        self.clock = RealtimeClock(self.period_ns, None if origin < 0 else round(origin * 1e9))
        self.command_events: list = []  # (monotonic time, command now held) on each change
        self._next_heartbeat = 0.0
        self._next_tick: Optional[float] = None

    @property
    def command(self) -> float:
        """The thrust command the robot holds [rad/s]."""
        return self.hold.value

    @property
    def failsafe_trips(self) -> int:
        """How often the fail-safe zeroed the command."""
        return self.hold.trips

    # bookkeeping ------------------------------------------------------------------------
    def _count(self, name: str) -> None:
        self.counts[name] = self.counts.get(name, 0) + 1

    def stats(self) -> dict:
        """Counters, the fail-safe trips and the state-to-command latency percentiles [s]."""
        return {'counts': dict(sorted(self.counts.items())), 'step': self.step,
                'failsafe_trips': self.failsafe_trips, 'late_ticks': self.clock.late_ticks,
                **self.latency.percentiles()}

    def move_origin(self, origin_ns: int) -> None:
        """Realtime: eq. (29)'s time 0 moves to origin_ns [ns of wall time], only while it has
        not come and only to a time still to come (ParameterError otherwise)."""
        if self.config.mode != 'realtime':
            raise ParameterError('time_origin: lockstep runs start at time 0')
        scenario_s = self.clock.move_origin(origin_ns, time.time_ns())
        if scenario_s is not None:
            self.plant.reset(self.plant.state, scenario_s)

    def control(self, line: Optional[bytes]) -> str:
        """Apply one control line (`time_origin SECONDS`; None: one too long); the answer to
        print. Anything else is refused with the reason, changing nothing."""
        try:
            if line is None:
                raise ValueError(f'a control line is at most {MAX_CONTROL_LINE} bytes')
            origin_ns = parse_control_line(line)
            self.move_origin(origin_ns)
        except ValueError as error:
            self._count('rejected_control')
            return f'time origin refused: {error}'
        self._count('control')
        return f'time origin moved to {origin_ns * 1e-9:.9f} s'

    # the server loop --------------------------------------------------------------------
    def serve(self, stop: Union[early_signals.StopFlag, threading.Event],
              control: Optional[int] = None) -> None:
        """Run until stop is set; control: a file descriptor to read control lines from
        (answered on stdout; its end only ends the reading)."""
        lines = ControlLines()
        if control is not None:
            os.set_blocking(control, False)
            self.selector.register(control, selectors.EVENT_READ)
        while not stop.is_set():
            for key, _ in self.selector.select(timeout=self._timeout()):
                if key.fileobj is self.listener:
                    self._accept()
                    continue
                if key.fileobj == control:
                    if not self._read_control(control, lines):
                        self.selector.unregister(control)
                        control = None
                    continue
                client = self.clients.get(key.fileobj)
                try:
                    self._readable(client)
                except Exception as error:  # noqa: B902 - one connection's fault, not ours
                    self._count('internal_errors')
                    _log(f'error on the connection from {client.address}: {error!r}; '
                         'closed')
                    self._close(client, 'internal_error')
            self._timers(time.monotonic())
        for client in list(self.clients.values()):
            self._close(client, 'shutdown')
        self.selector.close()
        self.listener.close()

    def _read_control(self, control: int, lines: 'ControlLines') -> bool:
        """Read and answer the complete control lines that came; False at their end."""
        try:
            data = os.read(control, 4096)
        except (BlockingIOError, InterruptedError):
            return True
        except OSError as error:
            _log(f'control input failed: {error}; no longer read')
            return False
        if not data:
            return False
        for line in lines.feed(data):
            answer = self.control(line)
            _log(answer)
            print(f'{PROGRAM}: {answer}', flush=True)  # the control channel's answer
        return True

    def _timeout(self) -> float:
        now = time.monotonic()
        due = [self._next_heartbeat]
        if self._next_tick is not None:
            due.append(self._next_tick)
        return max(0.0, min(0.01, min(due) - now))

    def _accept(self) -> None:
        try:
            sock, peer = self.listener.accept()
        except (BlockingIOError, InterruptedError):
            return
        except OSError as error:  # e.g. out of file descriptors: refuse, keep serving
            self._count('accept_failed')
            _log(f'accept failed: {error}')
            return
        if len(self.clients) >= MAX_CLIENTS:
            # Unconfirmed connections (no MAC'd frame yet) give way to a new one, oldest
            # first, so replayed hellos cannot fill every place and lock the bridge out.
            pending = [c for c in self.clients.values() if not c.endpoint.confirmed]
            if not pending:
                self._count('refused_connections')
                sock.close()
                return
            self._close(min(pending, key=lambda c: c.opened), 'evicted')
        sock.setblocking(False)
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        client = _Client(sock, _address(peer), Endpoint(self.key, 'station', self.config.mode),
                         FrameReader(self.config.frame_timeout), time.monotonic())
        self.clients[sock] = client
        self.selector.register(sock, selectors.EVENT_READ)
        self._count('connections')

    def _close(self, client: _Client, reason: str) -> None:
        if client.sock not in self.clients:
            return
        self.selector.unregister(client.sock)
        client.sock.close()
        del self.clients[client.sock]
        self._count(f'closed_{reason}')
        if client is self.active:
            self.active = None
            _log(f'session from {client.address} ended ({reason})')

    def _readable(self, client: Optional[_Client]) -> None:
        if client is None:
            return
        try:
            data = client.sock.recv(65536)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            data = b''
        if not data:
            self._close(client, 'by_peer')
            return
        now = time.monotonic()
        try:
            payloads = client.reader.feed(data, now)
        except ProtocolError as error:
            self._count(f'rejected_{error.reason}')
            self._close(client, error.reason)
            return
        for payload in payloads:
            try:
                frame_type, body, frame = client.endpoint.accept(payload)
            except ProtocolError as error:
                self._count(f'rejected_{error.reason}')
                client.rejections += 1
                if client.rejections > MAX_REJECTIONS or not client.endpoint.confirmed:
                    self._close(client, 'rejected')
                    return
                continue
            self._count(f'received_{frame_type}')
            if client is not self.active and client.endpoint.confirmed:
                self._activate(client)
            self._handle(client, frame_type, body, now)
            if client.sock not in self.clients:
                return

    def _activate(self, client: _Client) -> None:
        """Let a confirmed session drive the robot, replacing the one before (logged)."""
        previous = self.active
        if previous is not None:
            _log(f'warning: session from {client.address} takes over from {previous.address}')
            self._send(previous, 'error', {'code': 'replaced', 'message':
                                           f'another session took over from {client.address}'})
            self._close(previous, 'replaced')
        else:
            _log(f'session from {client.address} active')
        self.active = client
        self._count('sessions')
        self._next_heartbeat = 0.0  # answer at once: the bridge's link is up on this frame
        if self.config.mode == 'realtime' and self._next_tick is None:
            self._start_realtime()

    def _send(self, client: _Client, frame_type: str, body: dict) -> None:
        data = client.endpoint.frame(frame_type, time.time_ns(), body)
        try:
            client.sock.sendall(data)
        except OSError:
            self._close(client, 'send_failed')
            return
        self._count(f'sent_{frame_type}')

    # frames -----------------------------------------------------------------------------
    def _handle(self, client: _Client, frame_type: str, body: dict, now: float) -> None:
        if frame_type == 'hello':  # proves nothing yet: the session waits for a MAC'd frame
            try:
                client.sock.sendall(client.endpoint.hello(time.time_ns()))
            except OSError:
                self._close(client, 'send_failed')
            return
        if client is not self.active:
            return
        if frame_type == 'heartbeat':
            if body['echo_ns'] is None:
                self._send(client, 'heartbeat', {'sent_ns': time.time_ns(),
                                                 'echo_ns': body['sent_ns']})
        elif frame_type == 'command':
            self._on_command(client, body, now)
        elif frame_type == 'error':
            self._count('bridge_errors')
            _log(f'error from the bridge at {client.address}: {body["code"]!r} '
                 f'{body["message"]!r}')
        elif frame_type == 'sync' and self.config.mode == 'lockstep':
            self._send_state(client, self.step * self.period_ns)

    def _on_command(self, client: _Client, body: dict, now: float) -> None:
        if self.config.mode == 'realtime':
            # each state is stamped with this clock when sent: a command answers one of them
            age_s = (time.time_ns() - body['stamp_ns']) * 1e-9
            if body['omega_ref'] != 0.0 and not 0.0 <= age_s <= self.config.max_command_age:
                self._count('stale_commands')  # held back on the way: not applied
                return
            self.latency.answered(body['stamp_ns'], now)
            self._hold(body['omega_ref'], now)
            return
        self.latency.answered(body['stamp_ns'], now)
        if body['stamp_ns'] != self.step * self.period_ns:
            self._count('unexpected_commands')
            return
        self._hold(body['omega_ref'], now)
        self.plant.advance(self.hold.value, self.period_ns * 1e-9)
        self.step += 1
        self._send_state(client, self.step * self.period_ns)

    def _hold(self, command: float, now: float) -> None:
        if self.hold.received(command, now):
            self._held_changed(now)

    def _held_changed(self, now: float) -> None:
        self.command_events.append((now, self.hold.value))
        del self.command_events[:-1000]

    def _send_state(self, client: _Client, stamp_ns: int) -> None:
        state = self.plant.state
        x, xdot = self.sensor.measure(state.x, state.xdot)
        self.latency.sent(stamp_ns)
        self._send(client, 'state', {'stamp_ns': stamp_ns, 'x': x, 'xdot': xdot,
                                     'omega': state.omega,
                                     'thrust_force': self.plant.thrust_force(),
                                     'sensors': SENSORS_OK})

    # time -------------------------------------------------------------------------------
    def _start_realtime(self) -> None:
        self.plant.reset(self.plant.state, self.clock.scenario_time(time.time_ns()))
        self._next_tick = time.monotonic()

    def _timers(self, now: float) -> None:
        for client in list(self.clients.values()):
            try:
                client.reader.check(now)
            except ProtocolError as error:
                self._count(f'rejected_{error.reason}')
                self._close(client, error.reason)
                continue
            if not client.endpoint.confirmed and now - client.opened > \
                    self.config.frame_timeout:
                reason = 'no_hello' if client.endpoint.session is None else 'unconfirmed'
                self._count(f'rejected_{reason}')
                self._close(client, reason)
        if self.config.mode == 'realtime' and self.hold.check(now):
            self.hold.trip()
            self._held_changed(now)
            _log(f'fail-safe: no command for {self.config.failsafe_timeout} s: thrust zeroed')
        if self.active is not None and now >= self._next_heartbeat:
            self._next_heartbeat = now + self.config.heartbeat_period
            self._send(self.active, 'heartbeat', {'sent_ns': time.time_ns(), 'echo_ns': None})
        if self._next_tick is not None and now >= self._next_tick:
            self._tick(now)

    def _tick(self, now: float) -> None:
        now_ns = time.time_ns()
        advance_in_periods(self.plant, self.hold.value,  # a gap over 1.5 periods: late tick
                           self.clock.advance(now_ns), self.period_ns * 1e-9)
        self._next_tick += self.period_ns * 1e-9
        if self._next_tick < now:  # overloaded: do not try to catch up in a burst
            self._next_tick = now + self.period_ns * 1e-9
        self.step += 1
        if self.active is not None:
            self._send_state(self.active, now_ns)


class ControlLines:
    """Splits the control input into lines, however it comes in chunks: a line over
    MAX_CONTROL_LINE bytes is one None (its bytes dropped up to its newline)."""

    def __init__(self) -> None:
        """No input yet."""
        self.pending = bytearray()
        self.skipping = False  # inside a line found too long: drop up to its newline

    def feed(self, data: bytes) -> list:
        """The lines data completes, each with its newline (None for one too long)."""
        self.pending += data
        lines = []
        while True:
            end = self.pending.find(b'\n')
            if end < 0:
                break
            line = bytes(self.pending[:end + 1])
            del self.pending[:end + 1]
            if self.skipping:
                self.skipping = False
                continue
            lines.append(line if len(line) <= MAX_CONTROL_LINE else None)
        if len(self.pending) >= MAX_CONTROL_LINE:  # with its newline it would be too long
            if not self.skipping:
                lines.append(None)
            self.skipping = True
            del self.pending[:]
        return lines


def parse_control_line(line: bytes) -> int:
    """The origin [ns] of a control line `time_origin SECONDS` (ASCII, one newline at its
    end, at most MAX_CONTROL_LINE bytes, SECONDS finite within [0, 1e10]); ValueError
    naming what is wrong."""
    if len(line) > MAX_CONTROL_LINE or not line.endswith(b'\n'):
        raise ValueError(f'a control line is at most {MAX_CONTROL_LINE} bytes ending in a '
                         'newline')
    try:
        words = line[:-1].decode('ascii').split(' ')
    except UnicodeDecodeError:
        raise ValueError('a control line is ASCII') from None
    if len(words) != 2 or words[0] != 'time_origin':
        raise ValueError("the one control line is 'time_origin SECONDS'")
    if not re.fullmatch(r'[0-9]+(\.[0-9]*)?([eE][-+]?[0-9]{1,3})?', words[1]):
        raise ValueError(f'time_origin: not a decimal number of seconds: {words[1][:40]!r}')
    seconds = float(words[1])
    if seconds > 1e10:
        raise ValueError(f'time_origin must be within [0, 1e10] s, got {words[1][:40]}')
    return round(seconds * 1e9)


def _address(peer) -> str:
    host, port = peer[:2]
    return f'[{host}]:{port}' if ':' in host else f'{host}:{port}'


def _log(message: str) -> None:
    print(f'{PROGRAM}: {message}', file=sys.stderr, flush=True)


def build_parser() -> argparse.ArgumentParser:
    """The uwr_station_emulator argument parser."""
    parser = argparse.ArgumentParser(
        prog=PROGRAM, formatter_class=HelpFormatter,
        description='The robot side of the station protocol, on the UWR plant model.')
    parser.add_argument('--key-file', required=True,
                        help='pre-shared key file: 64 to 256 hex digits, owned by you, '
                        'mode 600')
    parser.add_argument('--host', default='127.0.0.1', help='address to listen on')
    parser.add_argument('--port', type=int, default=DEFAULT_PORT, help='TCP port; 0: any')
    parser.add_argument('--port-file', help='write the port listened on here once bound '
                        '(with --port 0: the one picked)')
    parser.add_argument('--stats', help='write counters and latency as JSON here on exit')
    parser.add_argument('--control-stdin', action='store_true',
                        help="read 'time_origin SECONDS' lines on stdin: eq. (29)'s time 0 "
                        'moves there while it has not come (answered on stdout)')
    add_settings_options(parser, EmulatorConfig, choices={'mode': contract.MODES})
    add_settings_options(parser, PlantConfig)
    return parser


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Entry point: serve until SIGINT/SIGTERM (exit 0); one line and exit 2 on bad input."""
    args = build_parser().parse_args(argv)
    stop = early_signals.STOP  # set already if a signal came while the emulator started

    def body() -> int:
        try:
            key = load_key(args.key_file)
        except KeyFileError as error:
            raise ValueError(str(error)) from None
        emulator = StationEmulator(key, settings_from_args(args, PlantConfig),
                                   settings_from_args(args, EmulatorConfig), args.host,
                                   args.port)
        early_signals.install()
        if args.port_file:
            partial = args.port_file + '.partial'
            with open(partial, 'w') as stream:
                stream.write(f'{emulator.port}\n')
            os.replace(partial, args.port_file)  # whole or absent for a reader
        _log(f'listening on {args.host}:{emulator.port} ({emulator.config.mode})')
        emulator.serve(stop, sys.stdin.fileno() if args.control_stdin else None)
        stats = emulator.stats()
        if args.stats:
            with open(args.stats, 'w') as stream:
                json.dump(stats, stream, indent=2, sort_keys=True)
        _log(f'stopped after {emulator.step} steps; {json.dumps(stats)}')
        return 0

    return run_cli(PROGRAM, body)


if __name__ == '__main__':
    sys.exit(main())
