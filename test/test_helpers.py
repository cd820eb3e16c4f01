"""The suite's own helpers for the processes tests start: none is left running."""

import subprocess
import sys

from ros_helpers import stop_processes

# Its own handler, as every node installs one: a process started in the background by a
# shell without job control (a CI runner's, `nohup ... &`) inherits SIGINT ignored.
ENDS_ON_SIGINT = 'import signal, sys, time\n' \
                 'signal.signal(signal.SIGINT, signal.default_int_handler)\n' \
                 'try:\n    print(flush=True)\n    time.sleep(60)\n' \
                 'except KeyboardInterrupt:\n    sys.exit(0)'
DEAF_TO_SIGINT = 'import signal, time\nsignal.signal(signal.SIGINT, signal.SIG_IGN)\n' \
                 'print(flush=True)\ntime.sleep(60)'


def _started(code: str) -> subprocess.Popen:
    process = subprocess.Popen([sys.executable, '-c', code], stdout=subprocess.PIPE)
    process.stdout.readline()  # its handler is in place
    process.stdout.close()
    return process


def test_processes_that_end_on_sigint_are_waited_for_not_killed():
    processes = {name: _started(ENDS_ON_SIGINT) for name in ('first', 'second')}
    assert stop_processes(processes, timeout=60.0) == {'first': 0, 'second': 0}


def test_a_process_deaf_to_sigint_is_killed_and_reported():
    deaf = _started(DEAF_TO_SIGINT)
    codes = stop_processes({'deaf': deaf}, timeout=1.0)
    assert codes == {'deaf': 'SIGKILLed: still running 1 s after SIGINT'}
    assert deaf.poll() == -9
