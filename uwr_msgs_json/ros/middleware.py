"""Every workaround of a middleware defect, in one place, each tagged with the version it was
seen in and its symptom: when the middleware is fixed, its function and its callers' one
call go. No rclpy here (the tests' domain reservation cleans shared memory too).

- FASTDDS_DELETE_DEADLOCK (Fast DDS 2.14.5, rmw_fastrtps_cpp 8.4.3): deleting a participant
  while a discovery callback runs (a peer's reader going away at the same moment) can
  deadlock: the deleting thread spins at 100 % CPU for ever holding the mutex that callback
  waits for (seen with seven nodes stopped together). A node process that is ending
  destroys only its endpoints (`destroy_endpoints_only`: peers unmatch them at once), then
  ends without deleting the participant (`end_process_keeping_participant`), unlinking the
  shared-memory segment the deletion would have.
- FASTDDS_UNFINISHED_SEGMENT (Fast DDS 2.14.5): a process killed while it creates a
  shared-memory segment in /dev/shm leaves it unfinished (empty, or sized with
  boost.interprocess's state word still "initialising"); the next participant that opens
  it (the same port; participants of every domain try the same low SHM ports) spins in
  `SharedMemGlobal::open_port_internal` for ever (seen: a launcher and an in-process node
  hung on an empty `fastrtps_port62163`; a series of runs hung in 19 tests on a sized
  `fastrtps_port7006` whose word stayed 1). Fast DDS creates and initialises a segment
  within microseconds, so one unfinished for seconds is such a leftover:
  `remove_unfinished_segments` before a participant is made.
- FASTDDS_ZOMBIE_SEGMENTS (Fast DDS 2.14.5): segments of SIGKILLed processes stay for ever
  (8204 files, 3165 zombie segments after a day of test runs); `remove_zombie_segments`
  does what `fastdds shm clean` does.
- RCLPY_EVENTS_EXECUTOR_MESSAGE_INFO (rclpy 7.1.6): the EventsExecutor fails on
  subscription callbacks that take the message info, and ignores callback groups: a node
  that needs either spins `EXECUTOR_WITH_MESSAGE_INFO` (the recorder).
- RCLPY_EVENTS_EXECUTOR_THREAD (rclpy 7.1.6): the EventsExecutor's spin() in a thread never
  runs the timers of a node on a non-default context; `executors.BackgroundSpinner` spins it
  a spin_once at a time.
- RCLPY_LIFECYCLE_KEEPS_NODE (rclpy 7.1.6): a lifecycle node's state machine holds the rcl
  node, and destroy_node leaves it, so the rcl node (its lifecycle services, its /rosout
  publisher) lives until the Python object is collected; a node of the same name made
  later in the process ("Publisher already registered for node name") logs over the old
  one's /rosout publisher, and its lines are lost once the old one goes (a refusal's reason
  missing in an in-process test). `destroy_lifecycle_state_machine` after destroy_node.
- FASTDDS_RESTART_TAKEOVER (Fast DDS 2.14, eProsima/Fast-DDS#5053): a process restarted
  after a SIGKILL that gets the killed one's participant id takes over its shared-memory
  port and never hears its peers; the reliability tests give each restarted node a
  participant id of its own (docs/reliability.md).
"""

import fcntl
import os
import sys
import time
from typing import List

__all__ = ['SHM_FOLDER', 'remove_unfinished_segments', 'remove_zombie_segments',
           'remove_own_shm_segments', 'end_process_keeping_participant',
           'destroy_endpoints_only', 'EXECUTOR_WITH_MESSAGE_INFO',
           'destroy_lifecycle_state_machine']

SHM_FOLDER = '/dev/shm'
#: boost.interprocess's state word at the start of a managed segment: 0 uninitialised, 1
#: being initialised (2 initialised, 3 corrupted); an opener spins while it reads 0 or 1.
UNFINISHED = (0, 1)
#: RCLPY_EVENTS_EXECUTOR_MESSAGE_INFO: the executor (executors.EXECUTORS) of a node whose
#: callbacks take the message info or rely on callback groups.
EXECUTOR_WITH_MESSAGE_INFO = 'single'


def remove_unfinished_segments(min_age_s: float = 10.0, folder: str = SHM_FOLDER) -> List[str]:
    """FASTDDS_UNFINISHED_SEGMENT: remove the Fast DDS segment files in folder that were
    never initialised and are older than min_age_s: empty, shorter than boost's 4-byte
    state word, or with that word still 0 (uninitialised) or 1 (initialising); their lock
    files `*_el` and semaphores `sem.*` are left alone. Returns their names."""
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
    """FASTDDS_ZOMBIE_SEGMENTS: remove the segments of processes that are gone, as
    `fastdds shm clean` does:
    a live owner holds an exclusive flock on the segment's `<name>_el` file; one older than
    min_age_s that nobody holds is a zombie's (a SIGKILL leaves them), so the segment, its
    port mutex `sem.<name>_mutex` and the lock file go. Returns the segments removed."""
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


def remove_own_shm_segments() -> None:
    """FASTDDS_DELETE_DEADLOCK: unlink the Fast DDS shared-memory segment this process
    created, as deleting its participant would: the segment whose lock file (<segment>_el)
    the process holds open. Peers keep what they mapped; the shared port files stay (reused
    by port number)."""
    for fd in os.listdir('/proc/self/fd'):
        try:
            target = os.readlink(f'/proc/self/fd/{fd}')
        except OSError:
            continue
        folder, name = os.path.split(target)
        if folder == '/dev/shm' and name.startswith('fastrtps_') and name.endswith('_el') \
                and not name.startswith('fastrtps_port'):
            for path in (target, target[:-len('_el')]):
                try:
                    os.unlink(path)
                except OSError:
                    pass


def end_process_keeping_participant(code: int) -> None:
    """FASTDDS_DELETE_DEADLOCK: end this process now, without deleting its DDS participant,
    having unlinked its shared-memory segment."""
    remove_own_shm_segments()
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)


def destroy_endpoints_only(node) -> None:
    """FASTDDS_DELETE_DEADLOCK: destroy an rclpy node's endpoints, timers and services but
    not its participant (the process ends next, with end_process_keeping_participant)."""
    for entities, destroy in ((node.publishers, node.destroy_publisher),
                              (node.subscriptions, node.destroy_subscription),
                              (node.clients, node.destroy_client),
                              (node.services, node.destroy_service),
                              (node.timers, node.destroy_timer)):
        for entity in list(entities):
            destroy(entity)


def destroy_lifecycle_state_machine(node) -> None:
    """RCLPY_LIFECYCLE_KEEPS_NODE: destroy an rclpy lifecycle node's state machine (its
    lifecycle services and transition_event publisher), which lets the rcl node go."""
    node._state_machine.destroy_when_not_in_use()
