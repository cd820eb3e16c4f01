"""The SROS2 policy: the file is what the contract gives, and by sros2's naming rules (its
permissions.xsl, reproduced here) only the controller's enclave may publish commands, only
the operator's the e-stop and the lifecycle calls. (scripts/check_sros2_policy validates it
with sros2's own schemas and stylesheet where sros2 is installed: docs/ros.md.)"""

import os
import xml.etree.ElementTree as ElementTree

from conftest import REPO
import pytest

from uwr_msgs_json import contract
from uwr_msgs_json.security import GRANTS, policy_xml
from uwr_sim.launch.plan import MONITOR
from uwr_sim.launch.processes import node_arguments
from uwr_sim.node_set import loop_nodes

POLICY = os.path.join(REPO, 'config', 'sros2', 'policy.xml')


def test_the_policy_file_is_the_contracts():
    assert open(POLICY).read() == policy_xml()


def _resolve(name: str, ns: str, node: str) -> str:
    """A profile's topic or service name as sros2's permissions.xsl resolves it."""
    space = ns if ns.endswith('/') else ns + '/'
    if name.startswith('/'):
        return name
    if name.startswith('~'):
        return space + node + name[1:]
    return space + name


def dds_permissions(text: str) -> dict:
    """enclave -> (DDS topics it may publish, DDS topics it may subscribe), as sros2 writes
    them: rt<topic>; a service request rq<service>Request (published by the caller), its
    reply rr<service>Reply (published by the server)."""
    grants = {}
    for enclave in ElementTree.fromstring(text).iter('enclave'):
        publish, subscribe = set(), set()
        for profile in enclave.iter('profile'):
            ns, node = profile.get('ns'), profile.get('node')
            for rules in profile:
                names = [_resolve(item.text, ns, node) for item in rules]
                if rules.tag == 'topics':
                    if rules.get('publish') == 'ALLOW':
                        publish |= {'rt' + name for name in names}
                    if rules.get('subscribe') == 'ALLOW':
                        subscribe |= {'rt' + name for name in names}
                elif rules.get('request') == 'ALLOW':
                    publish |= {f'rq{name}Request' for name in names}
                    subscribe |= {f'rr{name}Reply' for name in names}
                elif rules.get('reply') == 'ALLOW':
                    publish |= {f'rr{name}Reply' for name in names}
                    subscribe |= {f'rq{name}Request' for name in names}
        grants[enclave.get('path')] = (publish, subscribe)
    return grants


def _publishers(grants: dict, topic: str) -> set:
    return {enclave for enclave, (publish, _) in grants.items() if topic in publish}


@pytest.mark.parametrize('namespace, prefix', [('/', ''), ('/robot1', '/robot1')])
def test_only_the_controller_commands_and_only_the_operator_stops_and_arms(namespace, prefix):
    grants = dds_permissions(policy_xml(namespace))
    assert _publishers(grants, f'rt{prefix}/uwr/thruster/command') == {'/uwr/controller'}
    assert _publishers(grants, f'rt{prefix}/uwr/estop') == {'/uwr/operator'}
    for node in ('uwr_controller_node', 'uwr_station_bridge'):
        for service in ('change_state', 'set_parameters'):
            callers = _publishers(grants, f'rq{prefix}/{node}/{service}Request')
            assert callers <= {'/uwr/operator', '/uwr/foxglove'}
            assert '/uwr/operator' in callers
        assert _publishers(grants, f'rr{prefix}/{node}/change_stateReply') == {
            contract.ENCLAVES[node]}
    # the viewer may set the controller's parameters (allow_tuning decides), never arm
    assert _publishers(grants, f'rq{prefix}/uwr_controller_node/change_stateRequest') == {
        '/uwr/operator'}
    # each plant takes commands and the e-stop; the controller's guard hears the stop
    sim_publish, sim_subscribe = grants['/uwr/sim']
    assert f'rt{prefix}/uwr/thruster/command' in sim_subscribe
    assert f'rt{prefix}/uwr/estop' in grants['/uwr/controller'][1]


def test_every_process_the_loop_starts_runs_in_an_enclave_the_policy_grants():
    nodes = loop_nodes(controller='rnpc', mode='lockstep', plant='bridge', record=True,
                       duration=1.0, control_period=0.01, foxglove_port=0)
    for node in nodes:
        assert node.enclave in GRANTS
        line = node_arguments([], node.parameters, '', node.enclave)
        assert line[-2:] == ['--enclave', contract.ENCLAVES[node.executable]]
    assert contract.OPERATOR_ARGUMENTS[-1] in GRANTS
    assert MONITOR in GRANTS[contract.OPERATOR_ENCLAVE]  # the launcher's own node
