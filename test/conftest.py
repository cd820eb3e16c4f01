"""Shared test helpers."""

import os
import sys

import pytest

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
BIN = os.path.dirname(sys.executable)


@pytest.fixture
def repo_root() -> str:
    """The repository root."""
    return REPO


def console_script(name: str) -> str:
    """Path of an installed console script of the venv running the tests."""
    return os.path.join(BIN, name)
