"""The SROS2 policy of the loop, written from the contract: which enclave may publish,
subscribe, call or serve what (config/sros2/policy.xml is this module's output).

Only the controller's enclave may publish thruster commands; only the operator's may publish
the e-stop (its stop and its release) and call the lifecycle services; the Foxglove server may
call the controller's parameter services. Everything else is denied (the DDS permissions'
default). Pure: no rclpy. The policy format is sros2's (policy version 0.2.0): profiles per
node, topic and service names relative to the profile's namespace, `~` the node's own.
"""

from typing import Dict, Iterable, List, NamedTuple, Tuple
from xml.sax.saxutils import escape

from uwr_msgs_json import contract

__all__ = ['Grant', 'GRANTS', 'LIFECYCLE_SERVICES', 'PARAMETER_SERVICES', 'policy_xml',
           'GUARDED']

#: The standard services every node serves (rclpy's parameter services).
PARAMETER_SERVICES = ('describe_parameters', 'get_parameter_types', 'get_parameters',
                      'list_parameters', 'set_parameters', 'set_parameters_atomically',
                      'get_type_description')
#: The services of a managed node.
LIFECYCLE_SERVICES = ('change_state', 'get_available_states', 'get_available_transitions',
                      'get_state', 'get_transition_graph')
#: The nodes that run an e-stop guard (a node of their own: `<node>_estop`).
GUARDED = ('uwr_controller_node', 'uwr_sim_node', 'uwr_station_bridge')
MANAGED = ('uwr_controller_node', 'uwr_station_bridge')


def _relative(spec: contract.TopicSpec) -> str:
    return spec.endpoint_name


STATE, COMMAND, REFERENCE = (_relative(s) for s in (contract.STATE, contract.COMMAND,
                                                    contract.REFERENCE))
THRUSTER_STATE, THRUST = _relative(contract.THRUSTER_STATE), _relative(contract.THRUST)
STATUS, ESTOP = _relative(contract.CONTROLLER_STATUS), _relative(contract.ESTOP)
CLOCK, DIAGNOSTICS = contract.CLOCK.name, contract.DIAGNOSTICS.name
EVERY_TOPIC = tuple(_relative(spec) for spec in contract.ALL_TOPICS.values())


class Grant(NamedTuple):
    """What one node may do: topics it publishes and subscribes, services it calls."""

    publish: Tuple[str, ...] = ()
    subscribe: Tuple[str, ...] = ()
    call: Tuple[str, ...] = ()


def _lifecycle_calls(node: str) -> Tuple[str, ...]:
    return tuple(f'{node}/{service}' for service in LIFECYCLE_SERVICES)


#: enclave -> node -> grant (besides what every node gets: rosout, parameter events, its own
#: parameter services, /clock; a managed node its lifecycle services and transition events).
GRANTS: Dict[str, Dict[str, Grant]] = {
    contract.ENCLAVES['uwr_controller_node']: {
        'uwr_controller_node': Grant(publish=(COMMAND, STATUS, DIAGNOSTICS),
                                     subscribe=(STATE, REFERENCE))},
    contract.ENCLAVES['uwr_sim_node']: {
        'uwr_sim_node': Grant(publish=(STATE, THRUSTER_STATE, THRUST, CLOCK, DIAGNOSTICS),
                              subscribe=(COMMAND,))},
    contract.ENCLAVES['uwr_station_bridge']: {
        'uwr_station_bridge': Grant(publish=(STATE, THRUSTER_STATE, THRUST, CLOCK,
                                             DIAGNOSTICS), subscribe=(COMMAND,))},
    contract.ENCLAVES['uwr_trajectory_node']: {
        'uwr_trajectory_node': Grant(publish=(REFERENCE, DIAGNOSTICS))},
    contract.ENCLAVES['uwr_recorder']: {
        'uwr_recorder': Grant(publish=(DIAGNOSTICS,), subscribe=EVERY_TOPIC)},
    contract.ENCLAVES['uwr_foxglove']: {
        'uwr_foxglove': Grant(publish=(DIAGNOSTICS,), subscribe=EVERY_TOPIC,
                              call=('uwr_controller_node/get_parameters',
                                    'uwr_controller_node/set_parameters'))},
    contract.OPERATOR_ENCLAVE: {  # (ros2 param set from an operator's shell too)
        name: Grant(publish=(ESTOP,), subscribe=(*EVERY_TOPIC, '/rosout'),  # (/rosout: the
                    # reason a node gives for a refused transition)
                    call=tuple(call for node in MANAGED for call in (
                        *_lifecycle_calls(node),
                        *(f'{node}/{service}' for service in PARAMETER_SERVICES))))
        for name in ('uwr_estop', 'uwr_lifecycle', 'uwr_closed_loop_monitor')},
}


def _rules(element: str, attribute: str, names: Iterable[str]) -> List[str]:
    names = list(names)
    if not names:
        return []
    kind = 'topic' if element == 'topics' else 'service'
    return [f'          <{element} {attribute}="ALLOW">',
            *(f'            <{kind}>{escape(name)}</{kind}>' for name in names),
            f'          </{element}>']


def _profile(namespace: str, node: str, grant: Grant) -> List[str]:
    own = [f'~/{service}' for service in PARAMETER_SERVICES]
    subscribe = [CLOCK, '/parameter_events', *grant.subscribe]
    publish = ['/rosout', '/parameter_events', *grant.publish]
    if node in MANAGED:
        own += [f'~/{service}' for service in LIFECYCLE_SERVICES]
        publish.append('~/transition_event')
    lines = [f'        <profile ns="{namespace}" node="{node}">',
             *_rules('topics', 'publish', publish),
             *_rules('topics', 'subscribe', subscribe),
             *_rules('services', 'reply', own)]
    calls = [call if call.startswith('/') else f'/{call}' if namespace == '/'
             else f'{namespace}/{call}' for call in grant.call]
    lines += _rules('services', 'request', calls)
    lines.append('        </profile>')
    return lines


def _guard_profile(namespace: str, node: str) -> List[str]:
    return [f'        <profile ns="{namespace}" node="{node}_estop">',
            *_rules('topics', 'publish', ['/rosout', '/parameter_events', DIAGNOSTICS]),
            *_rules('topics', 'subscribe', [CLOCK, '/parameter_events', ESTOP]),
            '        </profile>']


def policy_xml(namespace: str = '/') -> str:
    """The sros2 policy of the loop's nodes in namespace (`/`: the root one)."""
    lines = ['<?xml version="1.0" encoding="UTF-8"?>',
             '<!-- Written by uwr_msgs_json.security.policy_xml: edit that, not this file. -->',
             '<policy version="0.2.0">', '  <enclaves>']
    for enclave, nodes in GRANTS.items():
        lines += [f'    <enclave path="{enclave}">', '      <profiles>']
        for node, grant in nodes.items():
            lines += _profile(namespace, node, grant)
            if node in GUARDED:
                lines += _guard_profile(namespace, node)
        lines += ['      </profiles>', '    </enclave>']
    lines += ['  </enclaves>', '</policy>', '']
    return '\n'.join(lines)
