"""Complete ros2msg definitions and RIHS01 type hashes, without ROS installed.

Types come from rosbags' Jazzy typestore; a type it lacks is looked up as a .msg file under
the AMENT_PREFIX_PATH prefixes (share/<package>/msg/<Type>.msg), the way rosbag2 does.
"""

import functools
import os
import sys
from typing import Tuple

import numpy as np
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from uwr_bag.errors import BagError

__all__ = ['typestore', 'message_definition', 'type_hash', 'to_typestore', 'serialize']


@functools.lru_cache(maxsize=1)
def typestore():
    """The shared Jazzy typestore (extended with any .msg type found on demand)."""
    return get_typestore(Stores.ROS2_JAZZY)


def _prefixes():
    paths = os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep)
    return [path for path in [*paths, sys.prefix] if path]


def _register_from_msg_files(type_name: str) -> None:
    store = typestore()
    missing = [type_name]
    while missing:
        name = missing.pop()
        if name in store.fielddefs:
            continue
        package, _, short = name.partition('/msg/')
        for prefix in _prefixes():
            path = os.path.join(prefix, 'share', package, 'msg', short + '.msg')
            if os.path.isfile(path):
                with open(path) as stream:
                    store.register(get_types_from_msg(stream.read(), name))
                break
        else:
            raise BagError(f'no message definition for {name}: not in the Jazzy typestore '
                           f'and no {package}/msg/{short}.msg under AMENT_PREFIX_PATH')
        for _, (kind, detail) in store.fielddefs[name][1]:
            missing.extend(_referenced(kind, detail))


def _referenced(kind, detail):
    if getattr(kind, 'name', '') == 'NAME':
        yield detail
    elif getattr(kind, 'name', '') in ('ARRAY', 'SEQUENCE'):
        yield from _referenced(*detail[0])


def _ensure(type_name: str) -> None:
    if '/msg/' not in type_name:
        raise BagError(f'{type_name!r} is not a message type name (package/msg/Type)')
    if type_name not in typestore().fielddefs:
        _register_from_msg_files(type_name)


@functools.lru_cache(maxsize=None)
def message_definition(type_name: str) -> Tuple[str, bytes]:
    """(schema name, ros2msg text with every dependency) of a package/msg/Type."""
    _ensure(type_name)
    text, _ = typestore().generate_msgdef(type_name, ros_version=2)
    return type_name, text.encode()


@functools.lru_cache(maxsize=None)
def type_hash(type_name: str) -> str:
    """The RIHS01 type hash of a package/msg/Type, as rosbag2 writes it."""
    _ensure(type_name)
    return typestore().hash_rihs01(type_name)


_NUMPY = {'float64': np.float64, 'float32': np.float32, 'int8': np.int8, 'uint8': np.uint8,
          'int16': np.int16, 'uint16': np.uint16, 'int32': np.int32, 'uint32': np.uint32,
          'int64': np.int64, 'uint64': np.uint64, 'byte': np.uint8, 'char': np.uint8,
          'bool': np.bool_}


def to_typestore(message, type_name: str):
    """The typestore object of any message with the same fields (an rclpy message, say)."""
    _ensure(type_name)
    store = typestore()
    values = {}
    for name, (kind, detail) in store.fielddefs[type_name][1]:
        value = getattr(message, name)
        if kind.name == 'NAME':
            values[name] = to_typestore(value, detail)
        elif kind.name == 'BASE':
            values[name] = value
        else:
            (element_kind, element), _ = detail
            if element_kind.name == 'NAME':
                values[name] = [to_typestore(item, element) for item in value]
            elif element[0] in _NUMPY:
                values[name] = np.array(value, dtype=_NUMPY[element[0]])
            else:
                values[name] = list(value)
    return store.types[type_name](**values)


def serialize(message, type_name: str) -> bytes:
    """CDR bytes of a message, exactly as DDS carries them.

    (rclpy's serialize_message in these wheels returns a few stray bytes after the end.)
    """
    return typestore().serialize_cdr(to_typestore(message, type_name), type_name).tobytes()
