"""realtime_priority: SCHED_FIFO for every thread of a loop node, or a warning where refused."""

import os
import signal
import subprocess
import sys

from conftest import console_script, wait_for
import pytest
from ros_helpers import next_domain_id
from ros_helpers import run_closed_loop as closed_loop

pytestmark = pytest.mark.ros


def _fifo_permitted() -> bool:
    """Whether this machine lets a process of ours take SCHED_FIFO (root, CAP_SYS_NICE)."""
    probe = 'import os; os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))'
    return subprocess.run([sys.executable, '-c', probe], capture_output=True).returncode == 0


def _policies(pid: int) -> set:
    """{(policy, priority)} over the threads of process pid."""
    found = set()
    for tid in os.listdir(f'/proc/{pid}/task'):
        try:
            found.add((os.sched_getscheduler(int(tid)),
                       os.sched_getparam(int(tid)).sched_priority))
        except ProcessLookupError:  # a thread that ended meanwhile
            pass
    return found


@pytest.mark.parametrize('executable, arguments', [
    ('uwr_controller_node', []),
    ('uwr_sim_node', ['-p', 'mode:=realtime']),
])
def test_realtime_priority_puts_every_thread_under_sched_fifo(executable, arguments, tmp_path):
    log_path = tmp_path / 'node.log'
    env = dict(os.environ, ROS_DOMAIN_ID=str(next_domain_id()),
               ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    with open(log_path, 'w') as log:
        process = subprocess.Popen([console_script(executable), '--ros-args', '-p',
                                    'realtime_priority:=20', *arguments],
                                   env=env, stdout=log, stderr=subprocess.STDOUT)
    try:
        assert wait_for(lambda: 'SCHED_FIFO' in log_path.read_text(), 30), \
            log_path.read_text()
        if _fifo_permitted():
            assert 'SCHED_FIFO priority 20 for the' in log_path.read_text()
            # DDS and executor threads included, and those started after the switch
            assert _policies(process.pid) == {(os.SCHED_FIFO, 20)}
        else:
            assert 'SCHED_FIFO not permitted' in log_path.read_text()
            assert _policies(process.pid) == {(os.SCHED_OTHER, 0)}
    finally:
        process.send_signal(signal.SIGINT)
        process.wait(timeout=30)
    assert process.returncode == 0
    assert 'Traceback' not in log_path.read_text()


@pytest.mark.slow
def test_the_launcher_forwards_realtime_priority_to_plant_and_controller(tmp_path):
    done, metrics, out = closed_loop(tmp_path, '--duration', '0.5', '--no-record',
                                     '--realtime-priority', '10')
    assert done.returncode == 0, done.stderr
    assert metrics['steps'] == 50
    logs = {name: (out / 'logs' / name).read_text() for name in os.listdir(out / 'logs')}
    with_fifo = sorted(name for name, text in logs.items() if 'SCHED_FIFO' in text)
    assert with_fifo == ['uwr_controller_node.log', 'uwr_sim_node.log']


@pytest.mark.parametrize('value', ['-1', '100'])
def test_the_launcher_refuses_a_priority_out_of_range(tmp_path, value):
    done, _, out = closed_loop(tmp_path, '--realtime-priority', value)
    assert done.returncode == 2
    assert done.stderr.strip().splitlines() == [
        f'uwr_closed_loop: error: --realtime-priority must be within [0, 99], got {value}']
    assert not out.exists()
