"""Shared test helpers."""

import os
import sys
import time

import domains
import pytest
import slots

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
BIN = os.path.dirname(sys.executable)
# What the launcher gives its nodes (uwr_msgs_json.ros.environment.discovery_environment), for
# every process a test starts: Fast DDS announcing every 0.5 s (config/fastdds.xml says why)
os.environ.setdefault('FASTRTPS_DEFAULT_PROFILES_FILE', os.path.join(REPO, 'config',
                                                                      'fastdds.xml'))
# and, as the launcher gives its nodes, stacks on SIGABRT: a process the suite stops after a
# hang (stop_processes' SIGABRT) says where it hung instead of dying silent with -6
os.environ.setdefault('PYTHONFAULTHANDLER', '1')


def pytest_sessionstart(session) -> None:
    """Once per run (not per xdist worker): the Fast DDS segments that killed processes of
    earlier runs left behind go, as `fastdds shm clean` removes them (a day of runs on one
    machine left 8204 files, and participants created among them hung at creation)."""
    if not hasattr(session.config, 'workerinput'):
        from uwr_msgs_json.ros.middleware import remove_zombie_segments
        remove_zombie_segments()


def pytest_collection_modifyitems(config, items) -> None:
    """The long tests first (marked slow, or of an xdist_group, whose module fixture is a
    live loop), the rest after in their order: the workers end together, short tests filling
    in, instead of one worker ending the run alone on a test of 10 s it got last."""
    def short(item) -> bool:
        return not (item.get_closest_marker('slow') or item.get_closest_marker('xdist_group'))
    items.sort(key=short)


@pytest.hookimpl(wrapper=True)
def pytest_runtest_protocol(item, nextitem):
    """Each test (setup to teardown) holds one of the machine's test slots (slots.py), so
    two runs at once load the cores no more than one does; the wait is in no test's time.
    A run a test starts (colcon test) runs in that test's slot."""
    with slots.held_by_test():
        return (yield)


@pytest.fixture
def repo_root() -> str:
    """The repository root."""
    return REPO


def console_script(name: str) -> str:
    """Path of an installed executable of uwr: the venv's running the tests, else the one
    the ament index knows (`colcon test` on an install space), else PATH's."""
    from uwr_msgs_json.ros.executables import find_executable
    try:
        return find_executable(name, 'the tests', interpreter_first=True)
    except ValueError:
        return os.path.join(BIN, name)  # (a test of a missing one says so itself)


def wait_for(predicate, timeout: float) -> bool:
    """Poll predicate until it holds or timeout [s] passes; return whether it holds."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.005)
    return predicate()


@pytest.fixture(autouse=True)
def _release_domain_ids():
    """ROS domain ids a test reserved are its own until it ends (after its fixtures)."""
    yield
    domains.release_all()


@pytest.fixture(autouse=True)
def _one_worker_per_group(request, tmp_path_factory):
    """Fail a test of an xdist_group that another worker already ran a test of: its module
    fixtures (a live loop) would run twice at once. (pytest-xdist 3.8 under pytest 9.2
    grouped nothing, silently: two live loops, and a launcher met the other's controller.)"""
    mark = request.node.get_closest_marker('xdist_group')
    worker = os.environ.get('PYTEST_XDIST_WORKER')
    if mark is None or worker is None or not getattr(request.config.option, 'loadgroup', False):
        return
    group = mark.args[0] if mark.args else mark.kwargs.get('name', 'default')
    folder = tmp_path_factory.getbasetemp().parent / 'xdist-groups'  # shared by the workers
    folder.mkdir(exist_ok=True)
    claim = folder / f'{group}.{worker}'
    claim.write_text(worker)
    try:
        os.link(claim, folder / group)  # atomic: the first worker's name, whole
    except FileExistsError:
        first = (folder / group).read_text()
        if first != worker:
            pytest.fail(f'xdist_group {group!r}: {first} ran its tests and now {worker} does: '
                        '--dist loadgroup is not grouping (this pytest-xdist and pytest?)')


@pytest.fixture
def ros():
    """An rclpy context on a domain of its own (rclpy is imported only by tests using it)."""
    from ros_helpers import RosContext
    context = RosContext()
    yield context
    context.close()
