"""Test slots shared by every test run on the machine: no more tests at once than one run has.

A test holds one slot from its setup to its teardown (conftest). Two runs at once (two CI
jobs, a developer's run beside one) then share the slots instead of putting twice the node
processes on the cores: in a pair of suites without them every process start took 20-26 s
and tests waiting 20 s for a recorder to subscribe failed (docs/tests.md). A slot is the
exclusive flock on its file, released with the descriptor (or by the kernel when the worker
dies). A run a test starts (colcon test running part of this suite) takes no slot of its own:
its tests are that test's load, and it would wait for slots the outer run's workers hold
(held_by_test). No rclpy here: conftest imports it.
"""

import contextlib
import os
import random
import sys
import tempfile
import time
from typing import Iterator, Optional

from domains import lock_file

__all__ = ['SLOTS', 'SLOT_DIR', 'HELD_ENV', 'held', 'held_by_test', 'holders', 'try_acquire',
           'acquire', 'current']

#: Tests at once on the machine: one run's three workers on two cores, or one per core + 1.
SLOTS = int(os.environ.get('UWR_TEST_SLOTS') or max(3, (os.cpu_count() or 1) + 1))
SLOT_DIR = os.environ.get('UWR_TEST_SLOT_DIR') or os.path.join(tempfile.gettempdir(),
                                                               'uwr-test-slots')
#: Set while a test holds a slot, to its index: what the test starts inherits it.
HELD_ENV = 'UWR_TEST_SLOT_HELD'
POLL_S = 0.02
WAIT_REPORT_S = 600.0

_current: Optional[int] = None  # the slot this process holds, while it holds one


def try_acquire(index: int, folder: str = SLOT_DIR) -> Optional[int]:
    """The descriptor holding slot index, or None when another holds it."""
    descriptor = lock_file(folder, f'{index}.lock')
    if descriptor is None:
        return None
    os.ftruncate(descriptor, 0)
    os.write(descriptor, f'{os.getpid()}\n'.encode())  # who holds it, for a waiter to name
    return descriptor


def holders(slots: int = SLOTS, folder: str = SLOT_DIR) -> list:
    """The pids the slot files name (the last holder of each; a free slot names its last)."""
    found = []
    for index in range(slots):
        try:
            with open(os.path.join(folder, f'{index}.lock')) as stream:
                found.append(int(stream.read().strip() or 0))
        except (OSError, ValueError):
            found.append(0)
    return found


def acquire(slots: int = SLOTS, folder: str = SLOT_DIR) -> tuple:
    """Wait for a free slot of slots; (its index, the descriptor holding it)."""
    if slots < 1:
        raise ValueError(f'UWR_TEST_SLOTS must be at least 1, got {slots}')
    order = list(range(slots))
    report_at = time.monotonic() + WAIT_REPORT_S
    while True:
        random.shuffle(order)  # waiters do not all try slot 0 first
        for index in order:
            descriptor = try_acquire(index, folder)
            if descriptor is not None:
                return index, descriptor
        if time.monotonic() > report_at:  # every 10 min: who a stuck wait waits for
            print(f'uwr tests: pid {os.getpid()} waits for a test slot of {folder}, held by '
                  f'pids {holders(slots, folder)}', file=sys.stderr, flush=True)
            report_at = time.monotonic() + WAIT_REPORT_S
        time.sleep(POLL_S)


@contextlib.contextmanager
def held(slots: int = SLOTS, folder: str = SLOT_DIR) -> Iterator[int]:
    """Hold a slot (waiting for one) for the block; its index."""
    global _current
    index, descriptor = acquire(slots, folder)
    _current = index
    try:
        yield index
    finally:
        _current = None
        os.close(descriptor)


@contextlib.contextmanager
def held_by_test() -> Iterator[int]:
    """A test's slot for the block: the one of the test that started this run (HELD_ENV
    says which), else one waited for and named in HELD_ENV meanwhile."""
    global _current
    inherited = os.environ.get(HELD_ENV)
    if inherited is not None:
        _current = int(inherited)
        try:
            yield _current
        finally:
            _current = None
        return
    with held() as index:
        os.environ[HELD_ENV] = str(index)
        try:
            yield index
        finally:
            del os.environ[HELD_ENV]


def current() -> Optional[int]:
    """The slot this process holds now, or None."""
    return _current
