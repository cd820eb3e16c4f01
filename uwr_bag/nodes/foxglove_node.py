"""uwr_foxglove: the contract topics and the controller's parameters, live, in Foxglove.

Serves the Foxglove WebSocket protocol (foxglove-sdk). Every contract topic is one channel,
`cdr` encoded with its complete `ros2msg` schema (the definitions the recorder writes); the
serialized CDR goes from the raw DDS subscription to the server as it came, never decoded.
The parameter panel shows `<controller_node>.<name>` for the controller's parameters and
sets them through that node's own parameter service, so its validation decides: a refused
value comes back unchanged and its reason is shown as the server's status.
"""

import collections
import os
import threading
from typing import Dict, List

from diagnostic_msgs.msg import DiagnosticArray
import foxglove
from foxglove.websocket import Capability, ServerListener, StatusLevel
from rcl_interfaces.msg import Parameter as ParameterMessage
from rcl_interfaces.msg import ParameterType, ParameterValue
from rcl_interfaces.srv import GetParameters, SetParameters
from rclpy.parameter import parameter_value_to_python

from uwr_bag.foxglove import FoxgloveSettings, channel_specs, node_parameter, panel_name
from uwr_bag.foxglove_gate import Gate
from uwr_msgs_json import contract
from uwr_msgs_json.errors import ParameterError
from uwr_msgs_json.ros.diagnostics import diagnostic_array
from uwr_msgs_json.ros.messages import message_class
from uwr_msgs_json.ros.parameters import declare_settings, settings_from_node
from uwr_msgs_json.ros.qos import qos_profile
from uwr_msgs_json.ros.run import run_node
from uwr_msgs_json.ros.serialized_node import SerializedNode

__all__ = ['FoxgloveNode', 'to_parameter_value', 'main']

DIAGNOSTIC_NAME = contract.DIAGNOSTIC_NAMES['uwr_foxglove']
STATUS_CHARACTERS = 500  # a refusal shown and logged is cut here
#: The plant node that is the real robot (uwr_sim.node_set.BRIDGE; uwr_bag imports no uwr_sim).
BRIDGE_NODE = 'uwr_station_bridge'


def to_parameter_value(value, like: int) -> ParameterValue:
    """An rcl ParameterValue of type like (a ParameterType) from what a client sent; a whole
    number for a double is that double. ParameterError when it cannot be one."""
    message = ParameterValue(type=like)
    kinds = {ParameterType.PARAMETER_BOOL: ('bool_value', bool),
             ParameterType.PARAMETER_INTEGER: ('integer_value', int),
             ParameterType.PARAMETER_DOUBLE: ('double_value', float),
             ParameterType.PARAMETER_STRING: ('string_value', str),
             ParameterType.PARAMETER_BOOL_ARRAY: ('bool_array_value', list),
             ParameterType.PARAMETER_INTEGER_ARRAY: ('integer_array_value', list),
             ParameterType.PARAMETER_DOUBLE_ARRAY: ('double_array_value', list),
             ParameterType.PARAMETER_STRING_ARRAY: ('string_array_value', list)}
    if like not in kinds:
        raise ParameterError(f'parameters of ROS type {like} are not settable here')
    field, kind = kinds[like]
    whole = isinstance(value, int) and not isinstance(value, bool)
    if kind is float and whole:
        value = float(value)
    elif kind is int and isinstance(value, float) and value.is_integer():
        value = int(value)
    if kind is list:
        element = {'bool_array_value': bool, 'integer_array_value': int,
                   'double_array_value': float, 'string_array_value': str}[field]
        if not isinstance(value, list):
            raise ParameterError(f'expected a list, got {value!r}')
        value = [float(item) if element is float and isinstance(item, int)
                 and not isinstance(item, bool) else item for item in value]
        if not all(isinstance(item, element) and (element is bool
                                                  or not isinstance(item, bool))
                   for item in value):
            raise ParameterError(f'expected a list of {element.__name__}, got {value!r}')
    elif not isinstance(value, kind) or (kind is not bool and isinstance(value, bool)):
        raise ParameterError(f'expected {kind.__name__}, got {value!r}')
    setattr(message, field, value)
    return message


class _Listener(ServerListener):
    """The server's callbacks, on its own threads: subscriptions and parameters. Whatever a
    client sent, an error here is a refusal of that request, shown to the client."""

    def __init__(self, node: 'FoxgloveNode') -> None:
        self.node = node

    def on_subscribe(self, client, channel) -> None:
        self.node.subscribed(client.id, channel.topic, True)

    def on_unsubscribe(self, client, channel) -> None:
        self.node.subscribed(client.id, channel.topic, False)

    def on_get_parameters(self, client, param_names, request_id=None) -> list:
        return self._refusing(self.node.get_panel_parameters, param_names)

    def on_set_parameters(self, client, parameters, request_id=None) -> list:
        return self._refusing(self.node.set_panel_parameters, parameters, client.id)

    def _refusing(self, handle, *request) -> list:
        try:
            return handle(*request)
        except Exception as error:  # a request nothing above foresaw: refused, server up
            self.node.refuse(f'refused: {error.__class__.__name__}: {error}')
            return []


class FoxgloveNode(SerializedNode):
    """A Foxglove WebSocket server for the loop's topics and the controller's parameters."""

    def __init__(self, **kwargs) -> None:
        """Declare parameters, start the server, one channel and raw subscription per topic."""
        super().__init__('uwr_foxglove', **kwargs)
        declare_settings(self, FoxgloveSettings)
        self.settings = settings = settings_from_node(self, FoxgloveSettings)
        namespace = self.get_namespace().rstrip('/')
        name = settings.controller_node
        self.controller = name.lstrip('/') if name.startswith('/') else name
        service_prefix = name if name.startswith('/') else f'{namespace}/{name}'
        self._get = self.create_client(GetParameters, f'{service_prefix}/get_parameters')
        self._set = self.create_client(SetParameters, f'{service_prefix}/set_parameters')
        self._lock = threading.Lock()  # the server's threads and the executor's
        self.subscribers: Dict[int, set] = collections.defaultdict(set)  # client -> topics
        self.sent: Dict[int, collections.Counter] = collections.defaultdict(
            collections.Counter)  # client -> topic -> messages given while it subscribed
        self.forwarded = collections.Counter()  # topic -> messages given to the server
        self.refused = 0  # parameter changes the controller refused
        self._types: Dict[str, int] = {}  # controller parameter -> its ROS ParameterType
        self.server = self.gate = None
        try:  # the SDK's server on a loopback port of its own, behind the gate
            self.server = foxglove.start_server(
                name='uwr', host='127.0.0.1', port=0,
                capabilities=[Capability.Parameters], server_listener=_Listener(self),
                supported_encodings=['cdr'], message_backlog_size=settings.message_backlog)
            self.gate = Gate(settings.address, settings.port, self.server.port,
                             settings.allowed_origins,
                             [host for host in settings.allowed_hosts if host]
                             + [settings.address], self._gate_event)
        except (RuntimeError, OSError) as error:  # the port taken, say
            if self.server is not None:
                self.server.stop()
            raise ParameterError(f'cannot listen on {settings.address}:{settings.port}: '
                                 f'{error}') from None
        self.port = self.gate.port
        self.channels = {}
        for spec in channel_specs(settings.topics):
            topic = contract.ALL_TOPICS[spec.topic]
            resolved = self.resolve_topic_name(topic.endpoint_name)
            channel = foxglove.Channel(resolved, message_encoding='cdr', schema=foxglove.Schema(
                name=spec.schema_name, encoding='ros2msg', data=spec.schema))
            self.channels[resolved] = channel
            self.create_subscription(message_class(topic.type_name), topic.endpoint_name,
                                     self._forwarder(resolved, channel),
                                     qos_profile(topic, 'observer'), raw=True)
        self._diagnostics_pub = self.publisher(DiagnosticArray, contract.DIAGNOSTICS)
        self.every(1.0, self.report, steady=True)
        self.get_logger().info(
            f'serving {len(self.channels)} topics on ws://{settings.address}:{self.port} '
            f'(Foxglove: open connection, Foxglove WebSocket; layout: config/foxglove/)')

    def _gate_event(self, text: str) -> None:
        """A connection let in or refused (the gate's thread)."""
        if 'refused' in text:
            self.warn_throttled('gate', text)
        else:
            self.get_logger().info(text)

    def _forwarder(self, topic: str, channel):
        def forward(data: bytes, info: dict) -> None:
            channel.log(data, log_time=info['received_timestamp'])
            with self._lock:
                self.forwarded[topic] += 1
                for client, topics in self.subscribers.items():
                    if topic in topics:
                        self.sent[client][topic] += 1
        return forward

    def subscribed(self, client: int, topic: str, on: bool) -> None:
        """A client subscribed to (on) or unsubscribed from a topic."""
        with self._lock:
            if on:
                self.subscribers[client].add(topic)
            else:
                self.subscribers[client].discard(topic)

    # parameters ---------------------------------------------------------------------------
    def _call(self, client, request):
        """The controller's answer to request, or ParameterError when none comes in time."""
        timeout = self.settings.service_timeout
        if not client.wait_for_service(timeout_sec=timeout):
            raise ParameterError(f'{self.controller}: no parameter service within {timeout} s')
        done = threading.Event()
        future = client.call_async(request)
        future.add_done_callback(lambda _: done.set())
        if not done.wait(timeout) or future.result() is None:
            future.cancel()
            raise ParameterError(f'{self.controller}: no answer within {timeout} s')
        return future.result()

    def _current(self, names: List[str]) -> List[foxglove.Parameter]:
        """The controller's values of names, as panel parameters (types remembered)."""
        answer = self._call(self._get, GetParameters.Request(names=names))
        shown = []
        for name, value in zip(names, answer.values):
            if value.type == ParameterType.PARAMETER_NOT_SET:
                continue
            self._types[name] = value.type
            native = parameter_value_to_python(value)
            kind = (foxglove.ParameterType.Float64 if value.type == ParameterType.PARAMETER_DOUBLE
                    else foxglove.ParameterType.Float64Array
                    if value.type == ParameterType.PARAMETER_DOUBLE_ARRAY else None)
            shown.append(foxglove.Parameter(panel_name(self.controller, name),
                                            value=list(native) if isinstance(native, tuple)
                                            or hasattr(native, 'tolist') else native, type=kind))
        return shown

    def get_panel_parameters(self, names: List[str]) -> list:
        """Parameters for the panel: the ones asked for (all shown when none is named)."""
        try:
            wanted = ([node_parameter(name, self.controller) for name in names] if names
                      else list(self.settings.parameters))
            wanted = [name for name in wanted if name in self.settings.parameters]
            return self._current(wanted) if wanted else []
        except ParameterError as error:
            self._status(str(error), StatusLevel.Warning)
            return []

    def tuning_refusal(self) -> str:
        """Why clients may not set parameters now, or ''."""
        if not self.settings.allow_tuning:
            return 'parameter setting is off (start uwr_foxglove with allow_tuning:=true)'
        if not self.settings.allow_tuning_real_robot and any(
                name == BRIDGE_NODE for name, _ in self.get_node_names_and_namespaces()):
            return (f'parameter setting is off while {BRIDGE_NODE} (the real robot) runs '
                    '(allow_tuning_real_robot:=true to allow it)')
        return ''

    def client_address(self, client: int) -> str:
        """The address of client (the gate lets connections in in the server's id order)."""
        addresses = self.gate.addresses
        return addresses[client - 1] if 0 < client <= len(addresses) else 'unknown address'

    def set_panel_parameters(self, parameters: list, client: int = 0) -> list:
        """Set through the controller's service; what it holds afterwards, refusals shown;
        every request logged with the client's address."""
        asked = ', '.join(f'{parameter.name}={parameter.get_value()!r}'
                          for parameter in parameters)
        who = f'client {client} ({self.client_address(client)})'
        refusal = self.tuning_refusal()
        if refusal:
            self.refuse(f'refused {who}: {asked}: {refusal}', len(parameters))
            return []
        self.get_logger().warning(f'parameter change from {who}: {asked}'[:STATUS_CHARACTERS])
        names, changes, reasons = [], [], []
        for parameter in parameters:
            try:
                name = node_parameter(parameter.name, self.controller)
                if name not in self.settings.parameters:
                    raise ParameterError(f'{parameter.name}: not a parameter shown here')
                if name not in self._types:
                    self._current([name])
                if name not in self._types:
                    raise ParameterError(f'{parameter.name}: the controller has no such '
                                         'parameter')
                names.append(name)  # shown again as it stands, changed or not
                value = to_parameter_value(parameter.get_value(), self._types[name])
                changes.append(ParameterMessage(name=name, value=value))
            except ParameterError as error:
                reasons.append(str(error))
        try:
            if changes:
                answer = self._call(self._set, SetParameters.Request(parameters=changes))
                for change, result in zip(changes, answer.results):
                    if not result.successful:
                        reasons.append(f'{self.controller}.{change.name}: {result.reason}')
            shown = self._current(names) if names else []
        except ParameterError as error:
            reasons.append(str(error))
            shown = []
        if reasons:
            self.refuse('refused: ' + '; '.join(reasons), len(reasons))
        return shown

    def refuse(self, message: str, count: int = 1) -> None:
        """Count a refused parameter request and show why to the clients."""
        with self._lock:
            self.refused += count
        self._status(message, StatusLevel.Error)

    def _status(self, message: str, level) -> None:
        if len(message) > STATUS_CHARACTERS:  # a client's megabyte value, quoted back
            message = message[:STATUS_CHARACTERS] + f'... ({len(message)} characters)'
        self.get_logger().warning(message)
        self.server.publish_status(message, level, id='uwr_parameters')

    # report -------------------------------------------------------------------------------
    def report(self) -> None:
        """Publish what went to the server per topic, and per client what it was given."""
        with self._lock:
            values = {'address': self.settings.address, 'port': self.port,
                      'clients subscribed': sum(1 for topics in self.subscribers.values()
                                                if topics),
                      'parameter changes refused': self.refused,
                      'tuning': self.tuning_refusal() or 'allowed',
                      'connections let in': self.gate.counts['let_in'],
                      'connections refused': self.gate.counts['refused']}
            values.update({f'forwarded {topic}': count
                           for topic, count in sorted(self.forwarded.items())})
            values.update({f'client {client} sent {topic}': count
                           for client, counter in sorted(self.sent.items())
                           for topic, count in sorted(counter.items())})
        self._diagnostics_pub.publish(diagnostic_array(
            self, DIAGNOSTIC_NAME, 'OK', f'serving ws://{self.settings.address}:{self.port}',
            values))

    def destroy_node(self) -> None:
        """Stop the server, then the node."""
        if getattr(self, 'gate', None) is not None:
            self.gate.stop()
        if getattr(self, 'server', None) is not None:
            self.server.stop()
        super().destroy_node()


def main(args=None) -> int:
    """Run uwr_foxglove."""
    os.environ.setdefault('FOXGLOVE_LOG_LEVEL', 'WARNING')
    return run_node(FoxgloveNode, args, executor_choice='single')  # its callbacks take info
