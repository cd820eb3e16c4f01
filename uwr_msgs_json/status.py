"""The JSON document on /uwr/controller/status: schema, encoder and strict decoder."""

import json
import math
from typing import Any, Dict

from uwr_msgs_json.errors import ContractError

__all__ = ['SCHEMA', 'VERSION', 'READABLE_VERSIONS', 'FIELDS', 'encode_status',
           'decode_status']

SCHEMA = 'uwr.controller_status'
VERSION = 3  # 2 added solver_status and solver_failures; 3 the state answered, x and xdot
#: Versions decode_status reads (a bag recorded before a bump stays readable).
READABLE_VERSIONS = (2, 3)

#: Every field and its type; numbers in SI units (u-like fields in rad^2/s^2).
FIELDS: Dict[str, type] = {
    'schema': str,
    'version': int,
    'stamp_ns': int,  # stamp of the state sample answered
    'x': float,  # that sample's x [m]
    'xdot': float,  # and xdot [m/s]
    'controller': str,  # rnpc | npc | smc | pi | nmpc | rnpc_ct
    'e': float,  # x - x_d [m]
    'edot': float,  # xdot - xdot_d [m/s]
    'omega_ref': float,  # command [rad/s]
    'u': float,  # Omega_ref|Omega_ref| [rad^2/s^2]
    'u_c': float,
    'u_s': float,
    's': float,
    'bound': float,
    'saturated': bool,
    'x_d': float,  # the reference used [m]
    'xdot_d': float,  # [m/s]
    'xddot_d': float,  # [m/s^2]
    'compute_time_s': float,  # wall time of the control law [s]
    'solver_status': str,  # nmpc: 'ok' or 'failed: <IPOPT status>'; '' for the others
    'solver_failures': int,  # nmpc: failed solves so far; 0 for the others
}


#: Fields a version lacks (decode_status fills them with None).
ADDED_IN = {'x': 3, 'xdot': 3}


def _fields(version: Any) -> Dict[str, type]:
    if version not in READABLE_VERSIONS:
        raise ContractError(f'controller status: version must be one of '
                            f'{list(READABLE_VERSIONS)}, got {version!r}')
    return {name: kind for name, kind in FIELDS.items() if ADDED_IN.get(name, 0) <= version}


def _check(document: Dict[str, Any]) -> Dict[str, Any]:
    fields = _fields(document.get('version'))
    missing = sorted(set(fields) - set(document))
    extra = sorted(set(document) - set(fields))
    if missing:
        raise ContractError(f'controller status: missing fields {missing}')
    if extra:
        raise ContractError(f'controller status: unknown fields {extra}')
    for name, kind in fields.items():
        value = document[name]
        if kind is float:
            ok = isinstance(value, (int, float)) and not isinstance(value, bool)
            if ok and not math.isfinite(value):
                raise ContractError(f'controller status: {name} must be finite')
        elif kind is int:
            ok = isinstance(value, int) and not isinstance(value, bool)
        else:
            ok = isinstance(value, kind)
        if not ok:
            raise ContractError(f'controller status: {name} must be {kind.__name__}, '
                                f'got {type(value).__name__}')
    if document['schema'] != SCHEMA:
        raise ContractError(f'controller status: schema must be {SCHEMA!r}, '
                            f'got {document["schema"]!r}')
    return {**{name: None for name in FIELDS if name not in fields}, **document}


def encode_status(**fields: Any) -> str:
    """Return the status JSON (sorted keys); schema and version are added here."""
    document = {'schema': SCHEMA, 'version': VERSION, **fields}
    return json.dumps(_check(document), sort_keys=True, allow_nan=False)


def decode_status(text: str) -> Dict[str, Any]:
    """Parse and validate a status JSON document (a version-2 one has x and xdot None)."""
    try:
        document = json.loads(text)
    except json.JSONDecodeError as error:
        raise ContractError(f'controller status: not JSON: {error}') from None
    if not isinstance(document, dict):
        raise ContractError('controller status: must be a JSON object')
    return _check(document)
