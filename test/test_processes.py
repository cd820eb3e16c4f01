"""uwr_msgs_json.processes: SIGINT until a process ends, then its stacks, then SIGKILL."""

import os
import signal
import subprocess
import sys

import pytest
from ros_helpers import stop_processes as stop_in_a_test

from uwr_msgs_json.processes import Stopped, stop_processes

# Each child installs its own SIGINT disposition first: one started in the background by a
# shell without job control (a CI runner's) inherits SIGINT ignored.
ENDS_ON_SIGINT = ('import signal, sys, time\n'
                  'signal.signal(signal.SIGINT, signal.default_int_handler)\n'
                  'try:\n    print(flush=True)\n    time.sleep(60)\n'
                  'except KeyboardInterrupt:\n'
                  '    signal.signal(signal.SIGINT, signal.SIG_IGN)\n    sys.exit(0)')
# Ignores the first SIGINT, as a node does that is still importing under uwr_closed_loop.
ENDS_ON_SECOND_SIGINT = ('import signal, sys, time\n'
                         'seen = []\n'
                         'def second(*_):\n'
                         '    seen.append(1)\n'
                         '    if len(seen) == 2:\n'
                         '        signal.signal(signal.SIGINT, signal.SIG_IGN)\n'
                         '        sys.exit(3)\n'
                         'signal.signal(signal.SIGINT, second)\n'
                         'print(flush=True)\n'
                         'while True:\n    time.sleep(60)')
DEAF_TO_SIGINT = ('import signal, time\nsignal.signal(signal.SIGINT, signal.SIG_IGN)\n'
                  'print(flush=True)\ntime.sleep(60)')
DEAF_TO_SIGINT_AND_SIGABRT = ('import signal, time\n'
                              'signal.signal(signal.SIGINT, signal.SIG_IGN)\n'
                              'signal.signal(signal.SIGABRT, signal.SIG_IGN)\n'
                              'print(flush=True)\ntime.sleep(60)')


def _started(code: str) -> subprocess.Popen:
    """A Python child running code, once its handlers are in place; its stderr kept."""
    process = subprocess.Popen([sys.executable, '-c', code], stdout=subprocess.PIPE,
                               stderr=subprocess.PIPE, text=True,
                               env={**os.environ, 'PYTHONFAULTHANDLER': '1'})
    assert process.stdout.readline() == '\n'
    process.stdout.close()
    return process


def _errors(process: subprocess.Popen) -> str:
    """What the ended child wrote to stderr."""
    with process.stderr:
        return process.stderr.read()


def test_processes_that_end_on_sigint_are_waited_for_not_killed():
    processes = {name: _started(ENDS_ON_SIGINT) for name in ('first', 'second')}
    assert stop_processes(processes, timeout=60.0) == Stopped({'first': 0, 'second': 0}, ())
    assert all(_errors(process) == '' for process in processes.values())


def test_sigint_is_sent_again_until_the_process_ends():
    child = _started(ENDS_ON_SECOND_SIGINT)
    assert stop_processes({'child': child}, timeout=60.0, resend_s=0.05) == \
        Stopped({'child': 3}, ())


def test_one_deaf_to_sigint_prints_its_stacks_and_is_reported_killed():
    deaf = _started(DEAF_TO_SIGINT)
    stopped = stop_processes({'deaf': deaf, 'done': _started(ENDS_ON_SIGINT)}, timeout=0.5)
    assert stopped == Stopped({'deaf': -signal.SIGABRT, 'done': 0}, ('deaf',))
    errors = _errors(deaf)
    assert 'Fatal Python error: Aborted' in errors
    assert 'File "<string>", line 4' in errors  # where it was: the sleep


def test_one_deaf_to_sigabrt_too_is_sigkilled():
    stopped = stop_processes({'deaf': _started(DEAF_TO_SIGINT_AND_SIGABRT)}, timeout=0.2)
    assert stopped == Stopped({'deaf': -signal.SIGKILL}, ('deaf',))


def test_a_process_that_already_ended_gets_no_signal():
    done = subprocess.Popen([sys.executable, '-c', 'raise SystemExit(7)'])
    done.wait()
    assert stop_processes({'done': done}, timeout=0.0) == Stopped({'done': 7}, ())


@pytest.mark.parametrize('timeout, resend_s', [(-1.0, 0.5), (1.0, 0.0)])
def test_a_negative_timeout_or_no_resend_period_is_refused(timeout, resend_s):
    with pytest.raises(ValueError, match='timeout must be >= 0 and resend_s > 0'):
        stop_processes({}, timeout, resend_s)


def test_the_suites_stop_says_which_it_killed_so_an_all_zero_check_fails():
    codes = stop_in_a_test({'deaf': _started(DEAF_TO_SIGINT), 'done': _started(ENDS_ON_SIGINT)},
                           timeout=0.5)
    assert codes == {'deaf': 'killed: still running 0.5 s after SIGINT', 'done': 0}
