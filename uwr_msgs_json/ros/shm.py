"""Fast DDS shared-memory segments killed processes left behind, which hang the next one.

A process killed while it creates a segment in /dev/shm leaves it unfinished: empty (killed
before sizing it) or sized with boost.interprocess's state word still "initialising"
(killed before that was done); the next participant that opens it (the same port, and
participants of every domain try the same low SHM ports) spins in boost.interprocess
waiting for it to be initialised, for ever (seen: a launcher and an in-process node each
hung in `SharedMemGlobal::open_port_internal` on an empty `fastrtps_port62163`; a series
of runs hung in 19 tests on a sized `fastrtps_port7006` whose word stayed 1). Fast DDS
creates and initialises a segment within microseconds, so one unfinished for seconds is
such a leftover. Segments whose owner died (nobody holds their lock file) are zombies:
`fastdds shm clean` removes both kinds. No rclpy here (the tests' domain reservation
calls it too).
"""

import fcntl
import os
import time
from typing import List

__all__ = ['SHM_FOLDER', 'remove_unfinished_segments', 'remove_zombie_segments']

SHM_FOLDER = '/dev/shm'
#: boost.interprocess's state word at the start of a managed segment: 0 uninitialised, 1
#: being initialised (2 initialised, 3 corrupted); an opener spins while it reads 0 or 1.
UNFINISHED = (0, 1)


def remove_unfinished_segments(min_age_s: float = 10.0, folder: str = SHM_FOLDER) -> List[str]:
    """Remove the Fast DDS segment files in folder that were never initialised and are older
    than min_age_s: empty, shorter than boost's 4-byte state word, or with that word still
    0 (uninitialised) or 1 (initialising); their lock files `*_el` and semaphores `sem.*`
    are left alone. Returns their names."""
    removed = []
    for name, path in _old_files(folder, min_age_s, lock_files=False):
        try:
            with open(path, 'rb') as stream:
                state = stream.read(4)
            if len(state) == 4 and int.from_bytes(state, 'little') not in UNFINISHED:
                continue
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

    A machine that runs the suite again and again collects thousands of them (8204 files,
    3165 zombie segments, after a day of runs here)."""
    removed = []
    for name, lock_path in _old_files(folder, min_age_s, lock_files=True):
        segment = name[:-len('_el')]
        try:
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


def _old_files(folder: str, min_age_s: float, lock_files: bool):
    """(name, path) of the Fast DDS segment files (lock_files: their `_el` lock files) in
    folder not modified for over min_age_s."""
    try:
        names = os.listdir(folder)
    except OSError:
        return
    now = time.time()
    for name in names:
        if not name.startswith('fastrtps_') or name.endswith('_el') != lock_files:
            continue
        path = os.path.join(folder, name)
        try:
            if now - os.stat(path).st_mtime > min_age_s:
                yield name, path
        except OSError:  # gone already
            continue
