"""Fast DDS shared-memory segments a killed process left empty, which hang the next one.

A process killed between creating a segment file in /dev/shm and sizing it leaves the file
empty; the next participant that opens it (the same port: often the same domain) spins in
boost.interprocess waiting for it to be initialised, for ever (seen in a test run: a
launcher and an in-process node each hung in `SharedMemGlobal::open_port_internal` on an
empty `fastrtps_port62163`). Fast DDS creates and sizes a segment within microseconds, so
one empty for seconds is such a leftover: removing it is what `fastdds shm clean` would do
for it. No rclpy here (the tests' domain reservation calls it too).
"""

import fcntl
import os
import time
from typing import List

__all__ = ['SHM_FOLDER', 'remove_empty_segments', 'remove_zombie_segments']

SHM_FOLDER = '/dev/shm'


def remove_empty_segments(min_age_s: float = 10.0, folder: str = SHM_FOLDER) -> List[str]:
    """Remove the Fast DDS segment files in folder that are empty and older than min_age_s
    (their lock files `*_el` and semaphores `sem.*` are left alone); return their names."""
    try:
        names = os.listdir(folder)
    except OSError:
        return []
    removed = []
    now = time.time()
    for name in names:
        if not name.startswith('fastrtps_') or name.endswith('_el'):
            continue
        path = os.path.join(folder, name)
        try:
            status = os.stat(path)
            if status.st_size == 0 and now - status.st_mtime > min_age_s:
                os.unlink(path)
                removed.append(name)
        except OSError:  # gone already, or not ours to remove
            continue
    return removed


def remove_zombie_segments(min_age_s: float = 60.0, folder: str = SHM_FOLDER) -> List[str]:
    """Remove the Fast DDS segments of processes that are gone, as `fastdds shm clean` does:
    a live owner holds an exclusive flock on the segment's `<name>_el` file; one older than
    min_age_s that nobody holds is a zombie's (a SIGKILL leaves them), so the segment, its
    port mutex `sem.<name>_mutex` and the lock file go. Returns the segments removed.

    A machine that runs the suite again and again collects thousands of them (8204 files
    after a day here), and a participant created among them hung in its creation."""
    try:
        names = os.listdir(folder)
    except OSError:
        return []
    removed = []
    now = time.time()
    for name in names:
        if not name.startswith('fastrtps_') or not name.endswith('_el'):
            continue
        lock_path = os.path.join(folder, name)
        segment = name[:-len('_el')]
        try:
            if now - os.stat(lock_path).st_mtime <= min_age_s:
                continue
            descriptor = os.open(lock_path, os.O_RDONLY)
        except OSError:
            continue
        try:
            fcntl.flock(descriptor, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:  # held: its owner lives
            os.close(descriptor)
            continue
        try:  # held by us now: no participant can take it while it goes
            for path in (os.path.join(folder, segment),
                         os.path.join(folder, f'sem.{segment}_mutex'), lock_path):
                try:
                    os.unlink(path)
                except FileNotFoundError:
                    pass
            removed.append(segment)
        except OSError:  # not ours to remove
            pass
        finally:
            os.close(descriptor)
    return removed
