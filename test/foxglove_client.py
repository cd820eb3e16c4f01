"""A Foxglove WebSocket client for the tests, on websocket-client: it speaks the protocol
(serverInfo, advertise, subscribe/unsubscribe, message data, get/set parameters, status) the
way the Foxglove app does, and keeps what it receives."""

import collections
import json
import re
import socket
import struct
import threading
import time
from typing import Dict, List, Optional

import websocket

SUBPROTOCOL = 'foxglove.sdk.v1'
MESSAGE_DATA = 0x01  # binary opcode: subscription id (u32), log time (u64), payload
#: What uwr_foxglove logs once serving, with its port.
SERVING = re.compile(r'serving \d+ topics on ws://[\d.]+:(\d+)')


def served_port(log_path, process=None, timeout: float = 30.0) -> int:
    """The port a uwr_foxglove logs once serving (its log file, as it is written);
    RuntimeError if the process exits first or timeout [s] passes."""
    deadline = time.monotonic() + timeout
    while True:
        try:
            match = SERVING.search(open(log_path).read())
        except FileNotFoundError:
            match = None
        if match:
            return int(match.group(1))
        if process is not None and process.poll() is not None:
            raise RuntimeError(f'uwr_foxglove exited {process.returncode}: '
                               f'{open(log_path).read()[-2000:]}')
        if time.monotonic() > deadline:
            raise RuntimeError(f'uwr_foxglove did not log its port in {timeout:g} s')
        time.sleep(0.01)


class FoxgloveClient:
    """One connection; a thread reads it unless paused (a client that stops reading)."""

    def __init__(self, port: int, receive_buffer: Optional[int] = None,
                 subprotocols=(SUBPROTOCOL,), **handshake) -> None:
        """Connect to ws://127.0.0.1:port offering subprotocols; receive_buffer: the socket's
        SO_RCVBUF [bytes]; handshake: websocket-client's header options (origin, host), as a
        browser sets them."""
        options = ([(socket.SOL_SOCKET, socket.SO_RCVBUF, receive_buffer)] if receive_buffer
                   else [])
        self.ws = websocket.create_connection(f'ws://127.0.0.1:{port}',
                                              subprotocols=list(subprotocols), timeout=10,
                                              sockopt=options, **handshake)
        self.server_info: dict = {}
        self.channels: Dict[int, dict] = {}  # channel id -> its advertisement
        self.messages: Dict[str, List[tuple]] = collections.defaultdict(list)  # topic ->
        # [(log time, payload)]
        self.statuses: List[dict] = []
        self.answers: Dict[str, list] = {}  # request id -> parameters
        self._topics: Dict[int, str] = {}  # subscription id -> topic
        self.stray = 0  # messages for a subscription id it has unsubscribed
        self._next = 1
        self._changed = threading.Condition()
        self.reading = threading.Event()
        self.reading.set()
        self.closed = False
        self.error: Optional[BaseException] = None
        self._thread = threading.Thread(target=self._read, daemon=True)
        self._thread.start()

    def _read(self) -> None:
        try:
            while not self.closed:
                self.reading.wait()
                try:
                    opcode, data = self.ws.recv_data()
                except websocket.WebSocketTimeoutException:
                    continue
                if opcode == websocket.ABNF.OPCODE_CLOSE:
                    break
                with self._changed:
                    self._dispatch(opcode, data)
                    self._changed.notify_all()
        except (websocket.WebSocketConnectionClosedException, OSError) as error:
            if not self.closed:
                self.error = error
        with self._changed:
            self._changed.notify_all()

    def _dispatch(self, opcode: int, data: bytes) -> None:
        if opcode == websocket.ABNF.OPCODE_BINARY:
            if data[0] == MESSAGE_DATA:
                subscription, log_time = struct.unpack_from('<IQ', data, 1)
                topic = self._topics.get(subscription)
                if topic is not None:
                    self.messages[topic].append((log_time, bytes(data[13:])))
                else:  # for a subscription it ended
                    self.stray += 1
            return
        if opcode != websocket.ABNF.OPCODE_TEXT:  # a close frame: the reader ends next
            return
        message = json.loads(data)
        operation = message['op']
        if operation == 'serverInfo':
            self.server_info = message
        elif operation == 'advertise':
            self.channels.update({channel['id']: channel for channel in message['channels']})
        elif operation == 'unadvertise':
            for channel in message['channelIds']:
                self.channels.pop(channel, None)
        elif operation == 'status':
            self.statuses.append(message)
        elif operation == 'parameterValues':
            self.answers[message.get('id', '')] = message['parameters']

    def wait(self, predicate, timeout: float = 10.0) -> bool:
        """Wait until predicate() holds (checked whenever something arrives)."""
        deadline = time.monotonic() + timeout
        with self._changed:
            while not predicate():
                left = deadline - time.monotonic()
                if left <= 0 or self.error is not None:
                    return predicate()
                self._changed.wait(min(left, 0.1))
        return True

    def topics(self) -> Dict[str, int]:
        """Advertised topic -> channel id."""
        return {channel['topic']: channel_id for channel_id, channel in self.channels.items()}

    def subscribe(self, topics) -> Dict[str, int]:
        """Subscribe to each advertised topic of topics; topic -> subscription id."""
        ids = self.topics()
        made = {}
        subscriptions = []
        for topic in topics:
            made[topic] = self._next
            self._topics[self._next] = topic
            subscriptions.append({'id': self._next, 'channelId': ids[topic]})
            self._next += 1
        self._send({'op': 'subscribe', 'subscriptions': subscriptions})
        return made

    def unsubscribe(self, subscription_ids) -> None:
        """Unsubscribe; what arrives for them afterwards is no longer kept."""
        self._send({'op': 'unsubscribe', 'subscriptionIds': list(subscription_ids)})
        for subscription in subscription_ids:
            self._topics.pop(subscription, None)

    def get_parameters(self, names=(), timeout: float = 10.0) -> Optional[list]:
        """The server's parameterValues answer to getParameters(names), or None."""
        request = f'get{self._next}'
        self._next += 1
        self._send({'op': 'getParameters', 'parameterNames': list(names), 'id': request})
        return self._answer(request, timeout)

    def set_parameters(self, values: dict, timeout: float = 10.0) -> Optional[list]:
        """setParameters(values) with an id: the values the server says hold afterwards."""
        request = f'set{self._next}'
        self._next += 1
        self._send({'op': 'setParameters', 'id': request,
                    'parameters': [{'name': name, 'value': value}
                                   for name, value in values.items()]})
        return self._answer(request, timeout)

    def _answer(self, request: str, timeout: float) -> Optional[list]:
        self.wait(lambda: request in self.answers, timeout)
        return self.answers.get(request)

    def _send(self, message: dict) -> None:
        self.ws.send(json.dumps(message))

    def count(self, topic: str) -> int:
        """Messages kept for topic so far."""
        with self._changed:
            return len(self.messages[topic])

    def close(self) -> None:
        """Close the connection and end the reading thread."""
        self.closed = True
        self.reading.set()
        try:
            self.ws.close()
        except OSError:
            pass
        self._thread.join(5.0)
