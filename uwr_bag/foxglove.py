"""What uwr_foxglove serves and how: its parameters, its channels and the names under which
Foxglove's parameter panel shows the controller's parameters. No rclpy, no foxglove here."""

from dataclasses import dataclass
import ipaddress
import re
from typing import List, NamedTuple, Tuple

from uwr_bag.foxglove_gate import DEFAULT_ORIGINS, SUBPROTOCOL
from uwr_bag.msgdefs import message_definition
from uwr_control.controllers import ControllerSettings
from uwr_msgs_json import contract
from uwr_msgs_json.parameters import ParameterError, check_ranges, setting

__all__ = ['FoxgloveSettings', 'ChannelSpec', 'channel_specs', 'panel_name', 'node_parameter',
           'CONTROLLER_PARAMETERS', 'SUBPROTOCOL', 'layout_in_namespace']

#: The controller's parameters shown in the parameter panel: its control law's, every one.
CONTROLLER_PARAMETERS: Tuple[str, ...] = ControllerSettings.names()


@dataclass(frozen=True)
class FoxgloveSettings:
    """uwr_foxglove's parameters."""

    address: str = setting('127.0.0.1', 'address to listen on: an IP address of this machine '
                           '(0.0.0.0: every interface; only when asked, the server has no '
                           'authentication)', read_only=True)
    port: int = setting(8765, 'TCP port to listen on (0: any free one, logged and in the '
                        'diagnostics)', 0, 65535, read_only=True)
    topics: Tuple[str, ...] = setting(tuple(contract.ALL_TOPICS), 'contract topics served '
                                      '(default: every one)', read_only=True)
    controller_node: str = setting('uwr_controller_node', 'node whose parameters the '
                                   "parameter panel shows and sets (in this node's "
                                   'namespace)', read_only=True)
    parameters: Tuple[str, ...] = setting(CONTROLLER_PARAMETERS, "the controller node's "
                                          'parameters shown', read_only=True)
    message_backlog: int = setting(1024, 'messages queued per client before its oldest are '
                                   'dropped (a client that stops reading loses those, '
                                   'nothing else slows)', 1, 1_000_000, read_only=True)
    allowed_origins: Tuple[str, ...] = setting(
        DEFAULT_ORIGINS, 'Origins a browser connection may come from (scheme://host, any '
        'port; a connection without Origin, from a program, is let in)', read_only=True)
    allowed_hosts: Tuple[str, ...] = setting(
        ('',), "Host names a connection may ask for besides loopback ones (the 'Host' header; "
        "DNS rebinding gives a web page any other); '': none", read_only=True)
    allow_tuning: bool = setting(False, "let clients set the controller's parameters from "
                                 'the parameter panel (off: they are only shown)',
                                 read_only=True)
    allow_tuning_real_robot: bool = setting(
        False, 'with allow_tuning: also while the plant is the bridge to the real robot '
        '(uwr_station_bridge on the graph)', read_only=True)
    service_timeout: float = setting(2.0, "how long to wait for the controller node's "
                                     'parameter services [s]', 0.01, 60.0, read_only=True)

    def __post_init__(self) -> None:
        """Refuse an address that is not an IP, an unknown topic, an empty node name."""
        check_ranges(self)
        try:
            ipaddress.ip_address(self.address)
        except ValueError:
            raise ParameterError(f'address must be an IP address, got {self.address!r}') \
                from None
        unknown = sorted(set(self.topics) - set(contract.ALL_TOPICS))
        if unknown:
            raise ParameterError(f'topics: not contract topics: {unknown} (known: '
                                 f'{sorted(contract.ALL_TOPICS)})')
        if not self.controller_node.strip('/'):
            raise ParameterError('controller_node must name a node')


class ChannelSpec(NamedTuple):
    """One Foxglove channel: a contract topic with its complete ros2msg schema."""

    topic: str  # contract name (the node serves it as resolved in its namespace)
    schema_name: str  # package/msg/Type
    schema: bytes  # ros2msg text with every dependency, as the recorder writes it


def channel_specs(topics: Tuple[str, ...]) -> List[ChannelSpec]:
    """The channels of the given contract topics, in their order."""
    specs = []
    for topic in topics:
        name, text = message_definition(contract.ALL_TOPICS[topic].type_name)
        specs.append(ChannelSpec(topic, name, text))
    return specs


def panel_name(node: str, parameter: str) -> str:
    """The name Foxglove shows for a node's parameter: node.parameter."""
    return f'{node}.{parameter}'


def node_parameter(name: str, node: str) -> str:
    """The parameter of node that panel name names; ParameterError for another node's."""
    prefix = node + '.'
    if not name.startswith(prefix) or len(name) == len(prefix):
        raise ParameterError(f'{name!r}: not a parameter of {node} (names are '
                             f'{node}.<parameter>)')
    return name[len(prefix):]


def layout_in_namespace(layout: dict, namespace: str) -> dict:
    """A Foxglove layout (config/foxglove/uwr_loop.json) with every contract topic it names
    as a loop in namespace has it: /robot1/uwr/state, /robot1/diagnostics ('': as it is).
    Its user scripts' topics too; their own outputs (/studio_script/...) stay."""
    space = namespace.strip('/')
    names = sorted(contract.ALL_TOPICS, key=len, reverse=True)

    def moved(text: str) -> str:
        if space:
            for name in names:
                if text == name or text.startswith((name + '.', name + '[')):
                    return f'/{space}{text}'
        return text

    def walk(value):
        if isinstance(value, dict):
            return {key: (re.sub(r'"(/[^"]*)"', lambda found: f'"{moved(found.group(1))}"',
                                 item) if key == 'sourceCode' else walk(item))
                    for key, item in value.items()}
        if isinstance(value, list):
            return [walk(item) for item in value]
        return moved(value) if isinstance(value, str) else value
    return walk(layout)
