"""slots: the machine's test slots, held from a test's setup to its teardown."""

import os
import subprocess
import sys
import threading

from conftest import wait_for
import pytest
import slots


def test_this_test_holds_one_of_the_machines_slots():
    index = slots.current()
    assert index is not None and 0 <= index < slots.SLOTS
    assert slots.try_acquire(index) is None  # held: by this process, through conftest
    assert slots.holders()[index] == os.getpid()


def test_no_more_than_the_slots_at_once_and_a_waiter_gets_the_first_given_back(tmp_path):
    folder = str(tmp_path)
    first = [slots.acquire(2, folder) for _ in range(2)]
    assert sorted(index for index, _ in first) == [0, 1]
    assert all(slots.try_acquire(index, folder) is None for index in (0, 1))
    got = []
    waiter = threading.Thread(target=lambda: got.append(slots.acquire(2, folder)))
    waiter.start()
    try:
        assert not got  # every slot is held: it cannot have one
        index, descriptor = first.pop()
        os.close(descriptor)
        waiter.join(timeout=60)
        assert not waiter.is_alive() and got[0][0] == index
    finally:
        for _, descriptor in first + got:
            os.close(descriptor)


def test_a_slot_is_given_back_after_the_block_and_on_an_exception(tmp_path):
    folder = str(tmp_path)
    with pytest.raises(RuntimeError):
        with slots.held(1, folder) as index:
            assert index == 0 and slots.try_acquire(0, folder) is None
            raise RuntimeError
    descriptor = slots.try_acquire(0, folder)
    assert descriptor is not None
    os.close(descriptor)


def test_no_slot_at_all_is_refused(tmp_path):
    with pytest.raises(ValueError, match='UWR_TEST_SLOTS must be at least 1, got 0'):
        slots.acquire(0, str(tmp_path))


def test_the_lock_goes_with_the_process(tmp_path):
    """A worker that dies holding a slot gives it back (the kernel drops its flock)."""
    child = subprocess.run(
        [sys.executable, '-c', 'import sys, slots\n'
         'assert slots.try_acquire(0, sys.argv[1]) is not None\nprint("held")', str(tmp_path)],
        capture_output=True, text=True, timeout=60,
        env={**os.environ, 'PYTHONPATH': os.path.dirname(os.path.abspath(__file__))})
    assert child.returncode == 0 and child.stdout == 'held\n', child.stderr
    descriptor = slots.try_acquire(0, str(tmp_path))
    assert descriptor is not None
    os.close(descriptor)


def test_a_long_wait_names_the_holders(tmp_path, monkeypatch, capsys):
    folder = str(tmp_path)
    monkeypatch.setattr(slots, 'WAIT_REPORT_S', 0.01)
    index, descriptor = slots.acquire(1, folder)
    got = []
    waiter = threading.Thread(target=lambda: got.append(slots.acquire(1, folder)))
    waiter.start()
    said = []
    try:
        assert wait_for(lambda: said.append(capsys.readouterr().err)
                        or 'waits for a test slot' in ''.join(said), 60)
        assert f'held by pids [{os.getpid()}]' in ''.join(said), said
    finally:
        os.close(descriptor)
        waiter.join(timeout=60)
    assert not waiter.is_alive()
    os.close(got[0][1])


def test_a_run_a_test_starts_runs_in_that_tests_slot(tmp_path):
    """As colcon test runs part of the suite from test_package: with its own wait it would
    queue behind the outer run's workers (83 s for 3 quick tests in a fresh-clone run) or,
    every slot held, for ever. Here the nested run's only slot is held: it must not wait."""
    folder = tmp_path / 'slots'
    index, descriptor = slots.acquire(1, str(folder))
    (tmp_path / 'test_nested.py').write_text(
        'import os\nimport slots\n\n\ndef test_nested():\n'
        f'    assert slots.current() == int(os.environ[{slots.HELD_ENV!r}])\n')
    try:
        done = subprocess.run(
            [sys.executable, '-m', 'pytest', '-p', 'conftest', '-p', 'no:xdist', '-p',
             'no:cacheprovider', '-q', str(tmp_path / 'test_nested.py')],
            capture_output=True, text=True, timeout=60, cwd=tmp_path,
            # (colcon test hands the outer run's --pytest-args down in PYTEST_ADDOPTS)
            env={**{k: v for k, v in os.environ.items() if k != 'PYTEST_ADDOPTS'},
                 'UWR_TEST_SLOTS': '1', 'UWR_TEST_SLOT_DIR': str(folder),
                 'PYTHONPATH': os.pathsep.join(filter(None, [
                     os.path.dirname(os.path.abspath(__file__)),
                     os.environ.get('PYTHONPATH')]))})
    finally:
        os.close(descriptor)
    assert os.environ[slots.HELD_ENV] == str(slots.current())  # what the nested run got
    assert done.returncode == 0 and '1 passed' in done.stdout, done.stdout + done.stderr
