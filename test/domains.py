"""ROS domain ids reserved across processes: a lock file per id, held while a test uses it.

Two test runs on one machine (or two pytest workers) never share a domain: an id is taken
only by the process that holds the exclusive flock on its file, and the lock goes with the
file descriptor (released by release_all(), or by the kernel when the process dies).
A lock given back does not end what ran on its domain: a launcher's nodes still stopping
(SIGTERM from a killed parent), a module fixture's loop past its first test. So an id is
taken only while no other process has it as ROS_DOMAIN_ID or --domain-id (/proc): once
CI's launcher got its configure refused by a leftover controller, "in state active".
No rclpy here: conftest imports it.
"""

import fcntl
import os
import random
import tempfile
from typing import Dict, Set

from uwr_msgs_json.ros.middleware import remove_unfinished_segments

__all__ = ['DOMAIN_IDS', 'in_use', 'lock_file', 'reserve', 'release_all']

# Fast DDS puts domain d on UDP ports 7400 + 250 d + ...: ids up to 101 stay below Linux's
# ephemeral port range (32768-60999), ids from 215 above it, so no client socket takes them.
DOMAIN_IDS = tuple(range(1, 102)) + tuple(range(215, 233))
LOCK_DIR = os.environ.get('UWR_DOMAIN_LOCK_DIR') or os.path.join(tempfile.gettempdir(),
                                                                  'uwr-ros-domain-locks')

_held: Dict[int, int] = {}  # domain id -> descriptor holding its lock
_order = list(DOMAIN_IDS)
random.Random(os.getpid()).shuffle(_order)  # runs started together try different ids first


def lock_file(folder: str, name: str):
    """The descriptor of folder/name (created), flocked exclusively by us; None when another
    open file holds the lock. The lock goes with the descriptor, or with the process."""
    os.makedirs(folder, mode=0o1777, exist_ok=True)
    descriptor = os.open(os.path.join(folder, name),
                         os.O_RDWR | os.O_CREAT | getattr(os, 'O_CLOEXEC', 0), 0o666)
    try:
        fcntl.flock(descriptor, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        os.close(descriptor)
        return None
    return descriptor


def _lock(domain_id: int):
    """The descriptor of domain_id's lock file, locked by us; None when someone holds it."""
    return lock_file(LOCK_DIR, f'{domain_id}.lock')


def _domain_of(environ: bytes, cmdline: bytes) -> Set[int]:
    """The ROS domain ids a process's environment and command line name."""
    found = set()
    for entry in environ.split(b'\0'):
        if entry.startswith(b'ROS_DOMAIN_ID='):
            found.add(entry[len(b'ROS_DOMAIN_ID='):])
    arguments = cmdline.split(b'\0')
    for argument, following in zip(arguments, arguments[1:] + [b'']):
        if argument == b'--domain-id':
            found.add(following)
        elif argument.startswith(b'--domain-id='):
            found.add(argument[len(b'--domain-id='):])
    return {int(value) for value in found if value.strip().isdigit()}


def in_use() -> Set[int]:
    """Domain ids some other live process (one we may read) runs on, as /proc shows."""
    busy = set()
    for pid in os.listdir('/proc'):
        if not pid.isdigit() or int(pid) == os.getpid():
            continue
        try:
            with open(f'/proc/{pid}/environ', 'rb') as stream:
                environ = stream.read()
            with open(f'/proc/{pid}/cmdline', 'rb') as stream:
                cmdline = stream.read()
        except OSError:  # gone, or not ours to read
            continue
        busy |= _domain_of(environ, cmdline)
    return busy


def reserve(count: int = 1) -> int:
    """The first of count consecutive domain ids now held by this process alone (and no
    unfinished shared-memory segment a killed process left to hang its participants)."""
    remove_unfinished_segments()
    for first in _order:
        block = range(first, first + count)
        if any(domain_id not in DOMAIN_IDS or domain_id in _held for domain_id in block):
            continue
        taken = {}
        for domain_id in block:
            descriptor = _lock(domain_id)
            if descriptor is None:
                break
            taken[domain_id] = descriptor
        else:
            # only now, with the locks held, can no new process start on these ids
            if taken.keys() & in_use():
                for descriptor in taken.values():
                    os.close(descriptor)
                continue
            _held.update(taken)
            _order.remove(first)
            _order.append(first)  # used last: the next reservations try others first
            return first
        for descriptor in taken.values():
            os.close(descriptor)
    raise RuntimeError(f'no {count} free consecutive ROS domain ids in {LOCK_DIR}')


def release_all() -> None:
    """Give back every domain id this process holds."""
    for descriptor in _held.values():
        os.close(descriptor)
    _held.clear()
