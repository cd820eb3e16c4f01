"""The controller status JSON: strict fields and types, version 3 carries the state answered,
version 2 documents (older bags) stay readable."""

import json
import math

import pytest

from uwr_msgs_json.errors import ContractError
from uwr_msgs_json.status import FIELDS, READABLE_VERSIONS, VERSION, decode_status, encode_status

VALUES = dict(stamp_ns=10, x=0.25, xdot=-0.5, controller='rnpc', e=0.1, edot=0.2,
              omega_ref=3.0, u=9.0, u_c=1.0, u_s=2.0, s=0.3, bound=1.0, saturated=False,
              x_d=0.15, xdot_d=-0.7, xddot_d=0.3, compute_time_s=1e-6, solver_status='',
              solver_failures=0)


def test_round_trip_with_every_field():
    document = decode_status(encode_status(**VALUES))
    assert document == {'schema': 'uwr.controller_status', 'version': VERSION, **VALUES}
    assert set(document) == set(FIELDS) and VERSION == 3 and READABLE_VERSIONS == (2, 3)


def test_a_version_2_document_reads_with_no_state():
    old = {'schema': 'uwr.controller_status', 'version': 2,
           **{k: v for k, v in VALUES.items() if k not in ('x', 'xdot')}}
    document = decode_status(json.dumps(old))
    assert document['x'] is None and document['xdot'] is None
    assert document['omega_ref'] == 3.0
    with pytest.raises(ContractError, match='unknown fields'):
        decode_status(json.dumps({**old, 'x': 0.1, 'xdot': 0.2}))


@pytest.mark.parametrize('change, match', [
    ({'version': 4}, 'version must be one of'),
    ({'version': '3'}, 'version must be one of'),
    ({'x': math.nan}, 'x must be finite'),
    ({'xdot': 'fast'}, 'xdot must be float'),
    ({'saturated': 1}, 'saturated must be bool'),
    ({'schema': 'other'}, 'schema must be'),
    ({'extra': 1}, 'unknown fields'),
])
def test_bad_documents_are_refused_with_a_reason(change, match):
    document = {'schema': 'uwr.controller_status', 'version': VERSION, **VALUES, **change}
    with pytest.raises(ContractError, match=match):
        decode_status(json.dumps(document))


def test_missing_fields_and_non_json_are_refused():
    document = {'schema': 'uwr.controller_status', 'version': VERSION, **VALUES}
    del document['x']
    with pytest.raises(ContractError, match=r"missing fields \['x'\]"):
        decode_status(json.dumps(document))
    with pytest.raises(ContractError, match='not JSON'):
        decode_status('{')
    with pytest.raises(ContractError, match='JSON object'):
        decode_status('[]')
