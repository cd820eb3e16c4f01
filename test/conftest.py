"""Shared test helpers."""

import os
import sys
import time

import domains
import pytest

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
BIN = os.path.dirname(sys.executable)
# What the launcher gives its nodes (uwr_msgs_json.ros.support.discovery_environment), for
# every process a test starts: Fast DDS announcing every 0.5 s (config/fastdds.xml says why)
os.environ.setdefault('FASTRTPS_DEFAULT_PROFILES_FILE', os.path.join(REPO, 'config',
                                                                      'fastdds.xml'))


@pytest.fixture
def repo_root() -> str:
    """The repository root."""
    return REPO


def console_script(name: str) -> str:
    """Path of an installed console script of the venv running the tests."""
    return os.path.join(BIN, name)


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


@pytest.fixture
def ros():
    """An rclpy context on a domain of its own (rclpy is imported only by tests using it)."""
    from ros_helpers import RosContext
    context = RosContext()
    yield context
    context.close()
