"""Test slots shared by every test run on the machine: no more tests at once than one run has.

A test holds one slot from its setup to its teardown (conftest). Two runs at once (two CI
jobs, a developer's run beside one) then share the slots instead of putting twice the node
processes on the cores: in a pair of suites without them every process start took 20-26 s
and tests waiting 20 s for a recorder to subscribe failed (docs/tests.md). A slot is the
exclusive flock on its file, released with the descriptor (or by the kernel when the worker
dies). No rclpy here: conftest imports it.
"""

import contextlib
import os
import random
import sys
import tempfile
import time
from typing import Iterator, Optional

from domains import lock_file

__all__ = ['SLOTS', 'SLOT_DIR', 'held', 'holders', 'try_acquire', 'acquire', 'current']

#: Tests at once on the machine: one run's three workers on two cores, or one per core + 1.
SLOTS = int(os.environ.get('UWR_TEST_SLOTS') or max(3, (os.cpu_count() or 1) + 1))
SLOT_DIR = os.path.join(tempfile.gettempdir(), 'uwr-test-slots')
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


def current() -> Optional[int]:
    """The slot this process holds now, or None."""
    return _current
