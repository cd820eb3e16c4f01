"""The suite's own helpers for the processes tests start: none is left running."""

import subprocess
import sys

from ros_helpers import stop_processes

ENDS_ON_SIGINT = 'import sys, time\nprint(flush=True)\ntry:\n    time.sleep(60)\n' \
                 'except KeyboardInterrupt:\n    sys.exit(0)'
DEAF_TO_SIGINT = 'import signal, time\nsignal.signal(signal.SIGINT, signal.SIG_IGN)\n' \
                 'print(flush=True)\ntime.sleep(60)'


def test_a_process_deaf_to_sigint_is_killed_and_reported_the_others_end_cleanly():
    processes = {name: subprocess.Popen([sys.executable, '-c', code], stdout=subprocess.PIPE)
                 for name, code in (('clean', ENDS_ON_SIGINT), ('deaf', DEAF_TO_SIGINT))}
    for process in processes.values():
        process.stdout.readline()  # its handler is in place
    codes = stop_processes(processes, timeout=2.0)
    assert codes == {'clean': 0, 'deaf': 'SIGKILLed: still running 2 s after SIGINT'}
    assert all(process.poll() is not None for process in processes.values())
    for process in processes.values():
        process.stdout.close()
