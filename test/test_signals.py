"""early_signals.STOP: the flag SIGINT and SIGTERM set, waited on by the console scripts."""

import json
import os
import random
import selectors
import signal
import subprocess
import sys
import threading
import time

import pytest

from uwr_msgs_json.early_signals import StopFlag

# Waits on STOP in a tight loop and says how many signals it has seen: a signal handler that
# took a lock the interrupted wait holds would leave it silent (threading.Event: within the
# first 5 signals in each of 10 runs here).
WAITER = """
from uwr_msgs_json import early_signals
early_signals.install()
seen = 0
print(seen, flush=True)
while True:
    # every other signal lands in a spin of wait(0), the others mostly inside a poll
    timeout = 0.0005 if seen % 2 else 0
    while not early_signals.STOP.wait(timeout):
        pass
    early_signals.STOP.clear()
    seen += 1
    print(seen, flush=True)
"""


def test_signals_during_waits_on_stop_are_all_seen_and_never_hang_the_waiter():
    """2000 SIGINTs, each sent once the last was seen, land at random points of the waits."""
    signals = 2000
    delays = random.Random(14)
    waiter = subprocess.Popen([sys.executable, '-c', WAITER], stdout=subprocess.PIPE,
                              text=True, cwd=os.path.dirname(os.path.dirname(__file__)))
    lines = selectors.DefaultSelector()
    lines.register(waiter.stdout, selectors.EVENT_READ)
    try:
        for sent in range(signals + 1):
            assert lines.select(timeout=10), f'the waiter hung after {sent - 1} signals'
            assert int(waiter.stdout.readline()) == sent
            if sent < signals:
                time.sleep(delays.uniform(0, 0.001))  # anywhere in the 0.5 ms waits
                waiter.send_signal(signal.SIGINT)
    finally:
        waiter.kill()
        waiter.wait()


def test_wait_returns_when_set_from_another_thread_and_is_false_on_its_timeout():
    flag = StopFlag()
    started = time.monotonic()
    assert flag.wait(0.05) is False
    assert time.monotonic() - started >= 0.05
    setter = threading.Timer(0.05, flag.set)
    setter.start()
    assert flag.wait() is True and flag.is_set()
    setter.join()
    assert flag.wait(0) is True


def test_clear_takes_the_flag_and_its_wake_ups_every_waiting_thread_wakes():
    flag = StopFlag()
    for _ in range(3):
        flag.set()
    flag.clear()
    assert not flag.is_set() and flag.wait(0.02) is False
    woken = []
    waiters = [threading.Thread(target=lambda: woken.append(flag.wait(10))) for _ in range(4)]
    for waiter in waiters:
        waiter.start()
    flag.set()
    for waiter in waiters:
        waiter.join(10)
    assert woken == [True] * 4


@pytest.mark.parametrize('sets', [1, 100_000])
def test_set_never_blocks_even_once_the_wake_up_pipe_is_full(sets):
    flag = StopFlag()
    for _ in range(sets):
        flag.set()
    assert flag.wait(0) is True
    flag.clear()
    assert flag.wait(0) is False


# A module a console script could enter: what the process holds once numpy is imported.
BLAS_PROBE = """
import json, os
import numpy
print(json.dumps({'threads': len(os.listdir('/proc/self/task')),
                  'setting': os.environ.get('OPENBLAS_NUM_THREADS')}))
def main():
    return 0
"""


@pytest.mark.skipif(os.cpu_count() < 2, reason='OpenBLAS starts no thread on one core')
@pytest.mark.parametrize('given, threads', [(None, 1), ('2', 2)])
def test_a_node_entry_starts_no_blas_threads_unless_told(tmp_path, given, threads):
    """run_entry holds numpy's OpenBLAS to the process's own thread (it starts one per core,
    which spin at load: ~80 ms of CPU every node start); an explicit setting is kept."""
    (tmp_path / 'blas_probe.py').write_text(BLAS_PROBE)
    env = {key: value for key, value in os.environ.items() if key != 'OPENBLAS_NUM_THREADS'}
    if given is not None:
        env['OPENBLAS_NUM_THREADS'] = given
    env['PYTHONPATH'] = os.pathsep.join(filter(None, [str(tmp_path), env.get('PYTHONPATH')]))
    done = subprocess.run([sys.executable, '-c', 'import sys\n'
                           'from uwr_msgs_json import early_signals\n'
                           'sys.exit(early_signals.run_entry("blas_probe"))'],
                          env=env, capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    assert json.loads(done.stdout) == {'threads': threads, 'setting': given or '1'}
