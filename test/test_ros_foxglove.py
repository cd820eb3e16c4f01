"""uwr_foxglove over real DDS and a real WebSocket: a client written here (foxglove_client,
on websocket-client) speaks the Foxglove protocol to the real node and the real loop."""

import json
import os
import re
import signal
import socket
import subprocess
import sys
import time
from typing import NamedTuple

from conftest import REPO, console_script, wait_for
from foxglove_client import SUBPROTOCOL, FoxgloveClient, served_port
import pytest
from ros_helpers import next_domain_id, run_closed_loop, stop_processes
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
import websocket

from uwr_bag.foxglove import CONTROLLER_PARAMETERS
from uwr_bag.foxglove_gate import LEGACY_SUBPROTOCOL as LEGACY
from uwr_bag.msgdefs import message_definition
from uwr_bag.reader import BagReader
from uwr_msgs_json import contract
from uwr_msgs_json.status import decode_status
from uwr_sim.closed_loop import ExperimentConfig, run_experiment

LAYOUT = os.path.join(REPO, 'config', 'foxglove', 'uwr_loop.json')

# one worker runs the module: the live loop below is started once
pytestmark = [pytest.mark.ros, pytest.mark.xdist_group('ros_foxglove')]

LOOP_TOPICS = [name for name in contract.TOPICS if name != contract.DIAGNOSTICS.name]


def _env(domain_id: int) -> dict:
    return {**os.environ, 'ROS_DOMAIN_ID': str(domain_id),
            'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST'}


class Server:
    """uwr_foxglove as a process on a domain, with its log in a file."""

    def __init__(self, tmp_path, domain_id: int, *parameters: str) -> None:
        """Start it with port 0 and parameters (name:=value) and wait for its port."""
        self.log = tmp_path / 'uwr_foxglove.log'
        arguments = ['--ros-args', '-p', 'port:=0']
        for parameter in parameters:
            arguments += ['-p', parameter]
        with open(self.log, 'w') as stream:
            self.process = subprocess.Popen([console_script('uwr_foxglove'), *arguments],
                                            stdout=stream, stderr=subprocess.STDOUT,
                                            env=_env(domain_id))
        self.port = served_port(self.log, self.process)

    def stop(self):
        """SIGINT; its exit code (stop_processes': killed and said so if it did not end)."""
        return stop_processes({'uwr_foxglove': self.process}, 20)['uwr_foxglove']


def _holds(client: FoxgloveClient, topic: str, count: int):
    """A predicate: client holds at least count messages of topic."""
    return lambda: client.count(topic) >= count


def _more_statuses(client: FoxgloveClient, count: int):
    """A predicate: client has received more than count status messages."""
    return lambda: len(client.statuses) > count


def _connected(port: int, topics, **options) -> FoxgloveClient:
    client = FoxgloveClient(port, **options)
    assert client.wait(lambda: set(topics) <= set(client.topics())), client.topics()
    return client


def _stamp(store, topic: str, payload: bytes):
    """A message's stamp: its header's (or the clock's), the status's stamp_ns, or its value."""
    name = contract.ALL_TOPICS[topic].type_name
    message = store.deserialize_cdr(payload, name)
    if hasattr(message, 'header'):
        return message.header.stamp.sec * 10**9 + message.header.stamp.nanosec
    if name == 'rosgraph_msgs/msg/Clock':
        return message.clock.sec * 10**9 + message.clock.nanosec
    if name == 'std_msgs/msg/String':
        return decode_status(message.data)['stamp_ns']
    return message.data


def _publish_estop_cleared(domain: int) -> None:
    """Publish /uwr/estop false (latched: transient-local) from a process of its own."""
    script = ('import rclpy, time\nfrom std_msgs.msg import Bool\n'
              'from uwr_msgs_json import contract\n'
              'from uwr_msgs_json.ros.qos import qos_profile\n'
              'rclpy.init()\nnode = rclpy.create_node("estop_clear")\n'
              'publisher = node.create_publisher(Bool, contract.ESTOP.endpoint_name, '
              'qos_profile(contract.ESTOP))\n'
              'deadline = time.monotonic() + 20\n'
              'while publisher.get_subscription_count() == 0 and time.monotonic() < deadline:\n'
              '    time.sleep(0.01)\n'
              'publisher.publish(Bool(data=False))\n'
              'assert publisher.wait_for_all_acked(rclpy.duration.Duration(seconds=10))\n')
    done = subprocess.run([sys.executable, '-c', script], env=_env(domain), timeout=60,
                          capture_output=True, text=True)
    assert done.returncode == 0, done.stderr


def _reports(client: FoxgloveClient, store) -> list:
    """uwr_foxglove's own diagnostics values, as they came over the WebSocket."""
    found = []
    for _, payload in client.messages[contract.DIAGNOSTICS.name]:
        message = store.deserialize_cdr(payload, contract.DIAGNOSTICS.type_name)
        for status in message.status:
            if status.name == contract.DIAGNOSTIC_NAMES['uwr_foxglove']:
                found.append({value.key: value.value for value in status.values})
    return found


def _sent(report: dict, topic: str) -> dict:
    """client id -> messages the server says it gave that client on topic."""
    pattern = re.compile(rf'client (\d+) sent {re.escape(topic)}$')
    return {int(match.group(1)): int(value) for key, value in report.items()
            if (match := pattern.match(key))}


FILL_STATUS = 'test: filler'


def _kernel_send_buffer_max() -> int:
    """The most a TCP socket's send buffer grows to on this machine [bytes]."""
    with open('/proc/sys/net/ipv4/tcp_wmem') as stream:
        return int(stream.read().split()[2])


def _fill(domain: int, readers, chunk: int = 1_048_576) -> None:
    """Send more /diagnostics (chunk bytes each, status FILL_STATUS) through the server than
    the kernel buffers on its side of a connection, and wait until the readers have them: a
    client that does not read then holds the server's queue for it with the rest."""
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
    import rclpy
    from rclpy.context import Context

    from uwr_msgs_json.ros.qos import qos_profile
    context = Context()
    rclpy.init(context=context, domain_id=domain)
    try:
        node = rclpy.create_node('filler', context=context)
        publisher = node.create_publisher(DiagnosticArray, contract.DIAGNOSTICS.name,
                                          qos_profile(contract.DIAGNOSTICS))
        assert wait_for(lambda: publisher.get_subscription_count() > 0, 30.0)
        before = [reader.count(contract.DIAGNOSTICS.name) for reader in readers]
        count = _kernel_send_buffer_max() // chunk + 2
        for _ in range(count):
            publisher.publish(DiagnosticArray(status=[DiagnosticStatus(
                name=FILL_STATUS, values=[KeyValue(key='fill', value='x' * chunk)])]))
        assert publisher.wait_for_all_acked(rclpy.duration.Duration(seconds=30))
        for reader, had in zip(readers, before):
            assert reader.wait(_holds(reader, contract.DIAGNOSTICS.name, had + count), 30.0)
        node.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)


def _schemas(client: FoxgloveClient):
    """A typestore of nothing but the schemas the server advertised to client."""
    store = get_typestore(Stores.EMPTY)
    for channel in client.channels.values():
        store.register(get_types_from_msg(channel['schema'], channel['schemaName']))
    return store


def test_two_clients_get_every_topic_as_the_recorder_recorded_it(tmp_path):
    """Two clients, subscribed before the loop starts, get every message of every loop topic:
    byte for byte what the bag holds for the same stamp, decoded with nothing but the schema
    the server advertised; /diagnostics and /uwr/estop come too. (A lockstep loop sends in
    bursts of ~5000 messages/s: the server keeps up to 100 000 per client here, so that what
    is measured is what was served, not how fast this process reads.)"""
    domain = next_domain_id()
    server = Server(tmp_path, domain, 'message_backlog:=100000')
    clients = []
    try:
        everything = list(contract.ALL_TOPICS)
        clients = [_connected(server.port, everything) for _ in range(2)]
        first = clients[0]
        assert first.ws.subprotocol == SUBPROTOCOL
        assert first.server_info['supportedEncodings'] == ['cdr']
        for channel in first.channels.values():
            type_name = contract.ALL_TOPICS[channel['topic']].type_name
            assert (channel['encoding'], channel['schemaEncoding']) == ('cdr', 'ros2msg')
            assert (channel['schemaName'], channel['schema'].encode()) == \
                message_definition(type_name)
        for client in clients:
            client.subscribe(everything)
        _publish_estop_cleared(domain)
        # 2000 steps, ~2.5 s of wall time: however late in the run the server matches a
        # writer, that writer's transient-local history (5000) still holds all of it (a 200
        # step run once ended before the server had matched the sim: 0 states reached it)
        done, metrics, out = run_closed_loop(tmp_path, '--duration', '20', '--domain-id',
                                             str(domain))
        assert done.returncode == 0, done.stderr
        assert metrics == run_experiment(ExperimentConfig(duration=20.0)).metrics
        recorded = {}
        for message in BagReader(str(next(out.glob('bag-*')))).messages():
            recorded.setdefault(message.topic, []).append(message.data)
        store = _schemas(first)
        for client in clients:
            for topic in LOOP_TOPICS:
                assert client.wait(_holds(client, topic, len(recorded[topic]))), {
                    name: (client.count(name), len(recorded[name])) for name in LOOP_TOPICS}
                received = [payload for _, payload in client.messages[topic]]
                by_stamp = {}
                for payload in recorded[topic]:
                    by_stamp.setdefault(_stamp(store, topic, payload), []).append(payload)
                for payload in received:
                    assert payload in by_stamp[_stamp(store, topic, payload)], topic
                assert sorted(received) == sorted(recorded[topic]), topic
            assert client.wait(_holds(client, contract.ESTOP.name, 1))
            assert client.count(contract.ESTOP.name) == 1
            assert _stamp(store, contract.ESTOP.name,
                          client.messages[contract.ESTOP.name][0][1]) is False
            assert any(payload in recorded[contract.DIAGNOSTICS.name]
                       for _, payload in client.messages[contract.DIAGNOSTICS.name])
        assert server.stop() == 0
    finally:
        for client in clients:
            client.close()
        if server.process.poll() is None:
            server.process.kill()


def test_a_client_that_stops_reading_slows_neither_the_loop_nor_the_other_client(tmp_path):
    """A client stops reading, its socket buffers already full, through a realtime 100 Hz
    loop: the loop answers every step it ticked, the other client gets every message, and
    what the stalled one lost is the server's count of what it was given less what it
    received (the server keeps its default 1024 messages per client)."""
    domain = next_domain_id()
    server = Server(tmp_path, domain)
    clients = []
    try:
        reader = _connected(server.port, LOOP_TOPICS)
        stalled = _connected(server.port, LOOP_TOPICS, receive_buffer=4096)
        clients = [reader, stalled]
        for client in clients:
            client.subscribe([*LOOP_TOPICS, contract.DIAGNOSTICS.name])
        stalled.reading.clear()
        _fill(domain, [reader])
        done, metrics, out = run_closed_loop(tmp_path, '--mode', 'realtime', '--duration', '3',
                                             '--domain-id', str(domain))
        assert done.returncode == 0, done.stderr
        run = json.loads((out / 'run.json').read_text())
        sim = run['diagnostics'][contract.DIAGNOSTIC_NAMES['uwr_sim_node']]
        # 300 periods; fewer steps only by the periods the host stalled the sim for
        assert metrics['steps'] + int(sim.get('late_periods', 0)) > 285, (metrics, sim)
        recorded = {}
        for message in BagReader(str(next(out.glob('bag-*')))).messages():
            recorded[message.topic] = recorded.get(message.topic, 0) + 1
        store = _schemas(reader)
        # a report made after the run: its counts no longer change
        since = len(_reports(reader, store))
        assert reader.wait(lambda: len(_reports(reader, store)) > since + 1, 10.0)
        report = _reports(reader, store)[-1]
        resumed_ns = time.time_ns()
        stalled.reading.set()
        # the server's queue for it is in order: once a report made after it resumed is in,
        # everything it still had for it is too
        assert stalled.wait(lambda: any(log_time > resumed_ns for log_time, _ in
                                        stalled.messages[contract.DIAGNOSTICS.name]), 20.0)
        lost = 0
        for topic in LOOP_TOPICS:
            if topic == contract.CLOCK.name:  # realtime: no /clock
                continue
            sent = _sent(report, topic)
            assert len(sent) == 2 and set(sent.values()) == {recorded[topic]}, (topic, sent)
            assert reader.count(topic) == recorded[topic], topic
            lost += recorded[topic] - stalled.count(topic)
        assert lost > 0, 'the stalled client lost nothing: the test did not stall it'
    finally:
        for client in clients:
            client.close()
        if server.process.poll() is None:
            server.stop()


class LiveLoop(NamedTuple):
    """A realtime loop run by uwr_closed_loop --foxglove-port 0, and its server's port."""

    process: subprocess.Popen
    out: object
    port: int


@pytest.fixture(scope='module')
def live_loop(tmp_path_factory):
    """A realtime loop with uwr_foxglove beside it for as long as the tests need it; then
    SIGINT: the launcher stops every node and ends with 0, the server's log clean."""
    out = tmp_path_factory.mktemp('live') / 'run'
    process = subprocess.Popen(
        [console_script('uwr_closed_loop'), '--out', str(out), '--quiet', '--domain-id',
         str(next_domain_id()), '--mode', 'realtime', '--duration', '600', '--no-record',
         '--foxglove-port', '0', '--foxglove-tuning'], stdout=subprocess.PIPE,
        stderr=subprocess.PIPE, text=True,
        env={**os.environ, 'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST'})
    log = out / 'logs' / 'uwr_foxglove.log'
    try:
        port = served_port(log, process, 60.0)
        yield LiveLoop(process, out, port)
        assert process.poll() is None, process.communicate()
        process.send_signal(signal.SIGINT)
        _, errors = process.communicate(timeout=60)
        assert process.returncode == 0 and 'interrupted; nodes stopped' in errors, errors
        # the URL to open, printed (not only in the server's log), the port it chose, and
        # the layout of this run's topics
        assert (f'uwr_closed_loop: Foxglove: ws://127.0.0.1:{port} (Open connection -> '
                f'Foxglove WebSocket; layout: {out / "foxglove_layout.json"})') in errors, errors
        assert json.loads((out / 'foxglove_layout.json').read_text()) == \
            json.loads(open(LAYOUT).read())  # the root namespace: the shipped layout
        assert 'Traceback' not in log.read_text()
    finally:
        if process.poll() is None:
            process.kill()
            process.communicate()


def _controllers(client: FoxgloveClient, store) -> list:
    """(log time, controller) of each /uwr/controller/status received, in order."""
    return [(log_time, decode_status(store.deserialize_cdr(
        payload, contract.CONTROLLER_STATUS.type_name).data)['controller'])
        for log_time, payload in list(client.messages[contract.CONTROLLER_STATUS.name])]


def _last_controller(client: FoxgloveClient, store):
    """A predicate: the controller the latest status received names."""
    def latest() -> str:
        received = client.messages[contract.CONTROLLER_STATUS.name]
        return decode_status(store.deserialize_cdr(
            received[-1][1], contract.CONTROLLER_STATUS.type_name).data)['controller']
    return latest


def test_the_parameter_panel_sets_the_running_controller_through_its_own_validation(
        live_loop):
    """uwr_closed_loop --foxglove-port: a client reads the controller's parameters, sets one
    (the next steps use it, none after them the old one), and bad values are refused with the
    controller's reason while nothing changes; unsubscribing stops a topic, and a client that
    reconnects is served again."""
    port = live_loop.port
    clients = []
    try:
        client = _connected(port, [contract.CONTROLLER_STATUS.name])
        clients.append(client)
        status_id = client.subscribe([contract.CONTROLLER_STATUS.name,
                                      contract.DIAGNOSTICS.name])[contract.CONTROLLER_STATUS.name]
        assert client.wait(_holds(client, contract.CONTROLLER_STATUS.name, 10), 30.0)
        store = _schemas(client)
        latest = _last_controller(client, store)
        shown = {parameter['name']: parameter['value'] for parameter in client.get_parameters()}
        assert set(shown) == {f'uwr_controller_node.{name}' for name in CONTROLLER_PARAMETERS}
        assert shown['uwr_controller_node.controller'] == 'rnpc'
        asked_ns = time.time_ns()
        answer = client.set_parameters({'uwr_controller_node.controller': 'pi'})
        assert answer == [{'name': 'uwr_controller_node.controller', 'value': 'pi'}]
        assert client.wait(lambda: latest() == 'pi', 10.0)
        laws = [law for _, law in _controllers(client, store)]
        switch = laws.index('pi')
        assert set(laws[:switch]) == {'rnpc'} and set(laws[switch:]) == {'pi'}, laws
        assert _controllers(client, store)[switch][0] > asked_ns
        for name, value, reason in (('h', -1.0, 'out of range'), ('h', 'abc', 'expected float'),
                                    ('controller', 'lqr', 'controller must be one of')):
            before = [parameter['value'] for parameter in
                      client.get_parameters([f'uwr_controller_node.{name}'])]
            errors = len(client.statuses)
            answer = client.set_parameters({f'uwr_controller_node.{name}': value})
            assert [parameter['value'] for parameter in answer] == before, answer
            assert client.wait(_more_statuses(client, errors))
            assert client.statuses[-1]['level'] == 2 and reason in \
                client.statuses[-1]['message'], client.statuses[-1]
        for name in ('uwr_sim_node.control_period', 'uwr_controller_node.no_such'):
            errors = len(client.statuses)
            assert client.set_parameters({name: 1.0}) == []
            assert client.wait(_more_statuses(client, errors))
            assert 'refused' in client.statuses[-1]['message']
        assert latest() == 'pi'
        log = (live_loop.out / 'logs' / 'uwr_foxglove.log').read_text()
        assert re.search(r"parameter change from client \d+ \(127\.0\.0\.1:\d+\): "
                         r"uwr_controller_node\.controller='pi'", log), log[-2000:]
        # unsubscribed: nothing more for it once two later reports are in
        client.unsubscribe([status_id])
        had = client.count(contract.CONTROLLER_STATUS.name)
        reports = client.count(contract.DIAGNOSTICS.name)
        assert client.wait(_holds(client, contract.DIAGNOSTICS.name, reports + 3), 10.0)
        assert client.count(contract.CONTROLLER_STATUS.name) == had
        stray = client.stray
        reports = client.count(contract.DIAGNOSTICS.name)
        assert client.wait(_holds(client, contract.DIAGNOSTICS.name, reports + 2), 10.0)
        assert client.stray == stray
        client.close()
        again = _connected(port, [contract.CONTROLLER_STATUS.name])
        clients.append(again)
        again.subscribe([contract.CONTROLLER_STATUS.name])
        assert again.wait(_holds(again, contract.CONTROLLER_STATUS.name, 5), 10.0)
        assert _last_controller(again, store)() == 'pi'
    finally:
        for client in clients:
            client.close()


HOSTILE_TEXT = [
    'not json', '[]', '"op"', '{}', '{"op": 7}', '{"op": "no_such_op"}',
    '{"op": "subscribe"}', '{"op": "subscribe", "subscriptions": "all"}',
    '{"op": "subscribe", "subscriptions": [{"id": -1, "channelId": 99999}]}',
    '{"op": "subscribe", "subscriptions": [{"id": 1, "channelId": 1}, {"id": 1, '
    '"channelId": 2}]}',
    '{"op": "unsubscribe", "subscriptionIds": [424242, "x"]}',
    '{"op": "getParameters", "parameterNames": "h"}',
    '{"op": "getParameters", "parameterNames": [1, null], "id": "a"}',
    '{"op": "getParameters", "parameterNames": ["h", "uwr_controller_node.", ""], "id": "b"}',
    '{"op": "setParameters", "parameters": [{"name": "uwr_controller_node.h", "value": '
    '{"nested": [1, 2]}}], "id": "c"}',
    '{"op": "setParameters", "parameters": [{"name": "uwr_controller_node.h", "value": '
    '[1.0, 2.0]}], "id": "d"}',
    '{"op": "setParameters", "parameters": [{"name": "uwr_controller_node.controller", '
    '"value": "' + 'x' * 1_000_000 + '"}], "id": "e"}',
    '{"op": "setParameters", "parameters": [{"name": "uwr_controller_node.h", "value": 1e999}]}',
    '{"op": "setParameters", "parameters": [{"name": "uwr_controller_node.h"}], "id": "f"}',
    '{"op": "setParameters", "parameters": [{"value": 1.0}], "id": "g"}',
    '{"op": "subscribeParameterUpdates", "parameterNames": ["uwr_controller_node.h"]}',
    '{"op": "subscribeConnectionGraph"}',
]
HOSTILE_BINARY = [b'', b'\x01', b'\x01' + b'\xff' * 12, b'\x02garbage', b'\xfe' * 70_000]


def test_hostile_clients_are_refused_and_the_server_serves_on(live_loop):
    """Whatever a client sends (bad JSON, bad ops, bad subscriptions, parameters of every
    wrong shape, junk binary frames, raw bytes instead of a handshake, a connection that says
    nothing), the node stays up, logs no traceback, and serves the next client: its topics
    and the controller's parameters."""
    port, log = live_loop.port, live_loop.out / 'logs' / 'uwr_foxglove.log'
    clients = []
    try:
        silent = socket.create_connection(('127.0.0.1', port))  # never sends a byte
        raw = socket.create_connection(('127.0.0.1', port))
        raw.sendall(b'GET / HTTP/1.1\r\n\r\n' + bytes(range(256)) * 64)
        raw.close()
        for frame in HOSTILE_TEXT + HOSTILE_BINARY:
            try:  # a connection the server drops for one frame does not stop the rest
                hostile = FoxgloveClient(port)
                clients.append(hostile)
                if isinstance(frame, bytes):
                    hostile.ws.send_binary(frame)
                else:
                    hostile.ws.send(frame)
            except (OSError, websocket.WebSocketException):
                pass
        good = _connected(port, [contract.CONTROLLER_STATUS.name])
        clients.append(good)
        good.subscribe([contract.CONTROLLER_STATUS.name])
        assert good.wait(_holds(good, contract.CONTROLLER_STATUS.name, 5), 30.0)
        assert good.set_parameters({'uwr_controller_node.s_lim': 1e-5}) == [
            {'name': 'uwr_controller_node.s_lim', 'value': 1e-5, 'type': 'float64'}]
        silent.close()
        assert live_loop.process.poll() is None
        assert 'Traceback' not in log.read_text()
    finally:
        for client in clients:
            client.close()


def test_a_port_taken_or_a_bad_address_is_one_line_and_exit_2(tmp_path):
    """The node, and the launcher before it starts anything."""
    taken = socket.socket()
    taken.bind(('127.0.0.1', 0))
    taken.listen()
    try:
        for parameter, reason in ((f'port:={taken.getsockname()[1]}', 'Address already in use'),
                                  ('address:=localhost', 'address must be an IP address'),
                                  ('address:=10.255.255.1', 'cannot listen on 10.255.255.1'),
                                  ('topics:=[/tf]', 'not contract topics')):
            done = subprocess.run([console_script('uwr_foxglove'), '--ros-args', '-p',
                                   parameter], capture_output=True, text=True, timeout=60,
                                  env=_env(next_domain_id()))
            assert done.returncode == 2 and 'Traceback' not in done.stderr, done.stderr
            lines = done.stderr.strip().splitlines()
            assert len(lines) == 1 and reason in lines[0], lines
    finally:
        taken.close()
    out = tmp_path / 'out'
    done = subprocess.run([console_script('uwr_closed_loop'), '--foxglove-port', '70000',
                           '--out', str(out)], capture_output=True, text=True, timeout=60)
    assert done.returncode == 2
    assert done.stderr.strip().splitlines() == [
        'uwr_closed_loop: error: --foxglove-port must be within [0, 65535], got 70000']
    assert not out.exists()


def _refused(port: int, **handshake) -> str:
    """The handshake's refusal (the gate's 403)."""
    with pytest.raises(websocket.WebSocketBadStatusException) as refusal:
        FoxgloveClient(port, **handshake)
    return str(refusal.value)


def test_another_origin_or_host_is_refused_and_tuning_is_off_unless_asked(tmp_path):
    """A web page in the operator's browser reached 127.0.0.1 (Origin: http://evil.example,
    or DNS rebinding: Host: attacker.example) and set h = 0.001 on the armed controller."""
    domain = next_domain_id()
    server = Server(tmp_path, domain)
    clients = []
    try:
        for handshake in ({'origin': 'http://evil.example'},
                          {'host': 'attacker.example', 'origin': 'http://attacker.example'},
                          {'host': f'attacker.example:{server.port}'},
                          {'origin': 'https://app.foxglove.dev.evil.example'}):
            assert '403' in _refused(server.port, **handshake), handshake
        for handshake in ({}, {'origin': 'https://app.foxglove.dev'},
                          {'origin': 'http://localhost:3000', 'host': 'localhost'}):
            client = FoxgloveClient(server.port, **handshake)  # let in, served
            clients.append(client)
            assert client.wait(lambda c=client: c.server_info, 10.0), handshake
        # what Foxglove apps offer: current ones both names (the SDK's is taken), older ones
        # and Lichtblick only the legacy one (served under it: the same protocol)
        for offered, taken in (([SUBPROTOCOL, LEGACY], SUBPROTOCOL), ([LEGACY, SUBPROTOCOL],
                                                                    SUBPROTOCOL),
                               ([LEGACY], LEGACY)):
            client = FoxgloveClient(server.port, subprotocols=offered)
            clients.append(client)
            assert client.ws.subprotocol == taken, offered
            assert client.wait(lambda c=client: c.server_info and c.channels, 10.0), offered
        with pytest.raises(websocket.WebSocketBadStatusException, match='400'):
            FoxgloveClient(server.port, subprotocols=['foxglove.websocket.v2'])
        errors = len(client.statuses)
        assert client.set_parameters({'uwr_controller_node.h': 0.001}) == []
        assert client.wait(_more_statuses(client, errors))
        assert 'parameter setting is off' in client.statuses[-1]['message']
    finally:
        for client in clients:
            client.close()
        assert server.stop() == 0
    log = server.log.read_text()
    # (the first refusal; the gate logs at most one a second, counting the rest)
    assert re.search(r"connection from 127\.0\.0\.1:\d+ refused: Origin 'http://evil\.example' "
                     r'is not allowed', log), log
    assert re.search(r'refused client \d+ \(127\.0\.0\.1:\d+\): uwr_controller_node\.h=0\.001',
                     log), log


@pytest.mark.parametrize('real_robot', [False, True])
def test_tuning_is_never_on_with_the_real_robot_unless_a_second_flag_says_so(tmp_path, real_robot):
    """allow_tuning alone: refused while uwr_station_bridge is on the graph; with
    allow_tuning_real_robot the request goes on to the controller (none runs here: its
    service is not found, which is another refusal)."""
    import rclpy
    from rclpy.context import Context
    domain = next_domain_id()
    context = Context()
    rclpy.init(context=context, domain_id=domain)
    bridge = rclpy.create_node('uwr_station_bridge', context=context)
    server = Server(tmp_path, domain, 'allow_tuning:=true', 'service_timeout:=0.5',
                    *(['allow_tuning_real_robot:=true'] if real_robot else []))
    client = FoxgloveClient(server.port)
    try:
        assert client.wait(lambda: client.server_info, 10.0)
        deadline = time.monotonic() + 20.0
        while True:  # until the server has discovered the bridge
            errors = len(client.statuses)
            client.set_parameters({'uwr_controller_node.h': 0.5})
            assert client.wait(_more_statuses(client, errors))
            message = client.statuses[-1]['message']
            if 'the real robot' in message or real_robot and 'no parameter service' in message:
                break
            assert time.monotonic() < deadline, message
        if real_robot:
            assert 'no parameter service' in message and 'real robot' not in message
        else:
            assert 'parameter setting is off while uwr_station_bridge' in message
    finally:
        client.close()
        server.stop()
        bridge.destroy_node()
        rclpy.try_shutdown(context=context)
