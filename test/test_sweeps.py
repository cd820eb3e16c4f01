"""Sweeps run serial or on Dask with the same numbers to the last bit; faults and interrupts."""

import contextlib
import io
import json
import os
import signal
import socket
import subprocess
import threading
import time

from conftest import REPO, console_script
import psutil
import pytest

from uwr_control.controllers import BATCH_CONTROLLERS, ControllerSettings
from uwr_sim.batch import _METRICS, BatchResult, RunNoise, run_batches
from uwr_sim.identification_study import NOISE_LEVELS, noise_monte_carlo
from uwr_sim.montecarlo import (
    MIN_SPLIT_LANES,
    MIN_TASK_STEPS,
    UncertaintyModel,
    batch_chunks,
    draw,
    monte_carlo,
)
from uwr_sim.sweeps import Progress, SerialRunner, open_runner

#: The batch Monte Carlo of the CLI tests: two tasks on two workers.
BATCH_MC = ['--monte-carlo', '400', '--duration', '2', '--mc-time-varying', '1',
            '--mc-current-max', '3', '--mc-noise-std-x', '2e-4', '--mc-noise-std-xdot', '1e-3',
            '--json']
NMPC_UNCERTAINTY = UncertaintyModel(time_varying=1)


@contextlib.contextmanager
def socket_port():
    """A TCP port on 127.0.0.1 that nothing listens on once the block ends."""
    with socket.socket() as probe:
        probe.bind(('127.0.0.1', 0))
        yield probe.getsockname()[1]


def raw(report):
    """Every per-run array of a monte_carlo report, as bytes (NaN included)."""
    return {(result.controller, name): getattr(result, name).tobytes()
            for result in report['results'] for name in _METRICS}


def sigint_as_a_terminal_gives_it():
    """Popen's preexec_fn: SIGINT at its default in the child, as a shell in the foreground
    starts a command. A child inherits SIGINT ignored from a CI runner that started the suite
    in the background (POSIX: `cmd &` ignores it), and then Ctrl-C could not reach it."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def experiment(*args, timeout=120):
    """uwr_experiment with args; the finished process."""
    return subprocess.run([console_script('uwr_experiment'), *args], capture_output=True,
                          text=True, timeout=timeout)


def test_a_runs_numbers_do_not_depend_on_which_runs_share_its_task():
    """Runs cut into tasks of any size give, joined, what one pass gives: the noise is a
    stream per run (seed, run index) and numpy's arithmetic is per element."""
    batch = draw(UncertaintyModel(time_varying=1, current_max=5.0), 203, seed=3)
    laws = [ControllerSettings(controller=name) for name in BATCH_CONTROLLERS]
    whole = run_batches(batch, laws, steps=300, noise=RunNoise(1e-4, 1e-3, 1, 0, 203))
    cuts = [0, 1, 8, 77, 150, 203]
    parts = [run_batches(batch.part(a, b), laws, steps=300, noise=RunNoise(1e-4, 1e-3, 1, a,
                                                                           b - a))
             for a, b in zip(cuts, cuts[1:])]
    for index in range(len(laws)):
        joined = BatchResult.joined([part[index] for part in parts])
        for name in _METRICS:
            assert getattr(joined, name).tobytes() == getattr(whole[index], name).tobytes()
    shifted = run_batches(batch.part(1, 8), laws[:1], steps=300,
                          noise=RunNoise(1e-4, 1e-3, 1, 0, 7))  # the streams of runs 0-6
    assert shifted[0].rms_error_m.tobytes() != parts[1][0].rms_error_m.tobytes()


@pytest.mark.parametrize('runs, laws, steps, workers, tasks', [
    (1000, 5, 2000, 2, 2), (1000, 5, 2000, 8, 8), (200, 5, 200, 2, 2), (7, 200, 2000, 16, 7),
    (1, 5, 2000, 4, 1), (999, 5, 2000, 1, 1), (1000, 5, 100, 2, 1), (100, 5, 2000, 2, 1),
    (10_000, 5, 2000, 3, 3)])
def test_batch_tasks_cover_every_run_once_a_task_a_worker(runs, laws, steps, workers, tasks):
    """A task per worker, as even as can be, unless too few steps or lanes pay for a cut."""
    chunks = batch_chunks(runs, laws, steps, workers)
    assert len(chunks) == tasks
    assert [run for start, stop in chunks for run in range(start, stop)] == list(range(runs))
    sizes = [stop - start for start, stop in chunks]
    assert max(sizes) - min(sizes) <= 1
    assert (tasks == 1) == (workers == 1 or runs == 1 or steps < MIN_TASK_STEPS
                            or runs * laws < MIN_SPLIT_LANES)


def test_progress_says_done_of_total_the_rate_and_the_time_left():
    """Quiet for the first 2 s; then a line every 5 s and one at the end."""
    now = [0.0]
    stream = io.StringIO()
    progress = Progress('batch Monte Carlo', 10, stream, clock=lambda: now[0])
    for second in (0.5, 1.0, 2.5, 3.0, 8.0, 9.0, 9.5, 9.6, 9.7, 10.0):
        now[0] = second
        progress.advance()
    lines = stream.getvalue().splitlines()
    assert lines == ['batch Monte Carlo: 3/10 tasks, 1.20 tasks/s, 2 s so far, ~6 s left',
                     'batch Monte Carlo: 5/10 tasks, 0.62 tasks/s, 8 s so far, ~8 s left',
                     'batch Monte Carlo: 10/10 tasks, 1.00 tasks/s, 10 s so far, ~0 s left']
    quick = io.StringIO()
    short = Progress('sweep', 3, quick, clock=lambda: 1.0)
    for _ in range(3):
        short.advance()
    assert quick.getvalue() == ''


def test_the_batch_monte_carlo_and_a_sweep_are_the_same_serial_and_on_two_workers(tmp_path):
    """uwr_experiment --workers 2 prints, to the last digit, what --serial prints (only the
    speed differs), for the Monte Carlo and for a robustness map (two tasks each)."""
    serial = experiment(*BATCH_MC, '--serial')
    local = experiment(*BATCH_MC, '--workers', '2')
    assert serial.returncode == local.returncode == 0, serial.stderr + local.stderr
    assert 'sweeps run on a local cluster of 2 worker processes' in local.stderr
    assert 'sweeps run on' not in serial.stderr
    one, two = json.loads(serial.stdout), json.loads(local.stdout)
    assert one.pop('steps_per_s').keys() == two.pop('steps_per_s').keys()
    assert one == two and one['runs'] == 400 and len(batch_chunks(400, 5, 200, 2)) == 2
    assert len(batch_chunks(300, 4, 200, 2)) == 2
    grid = ['--sweep', 'h=0.5,1', 's_lim=1e-4,1e-3', '--monte-carlo', '300',
            '--duration', '2', '--mc-time-varying', '1', '--json']
    maps = [experiment(*grid, '--sweep-out', str(tmp_path / name), *where)
            for name, where in (('serial', ['--serial']), ('local', ['--workers', '2']))]
    assert [done.returncode for done in maps] == [0, 0], maps[0].stderr + maps[1].stderr
    rows = [json.loads(done.stdout)['sweep'] for done in maps]
    assert rows[0] == rows[1] and len(rows[0]) == 4
    assert (tmp_path / 'serial' / 'sweep.csv').read_bytes() == \
        (tmp_path / 'local' / 'sweep.csv').read_bytes()


def test_an_nmpc_and_an_identification_monte_carlo_are_the_same_serial_and_on_two_workers():
    """The scalar path (a plant a task) and uwr_identify's noise Monte Carlo (a plant at a
    level a task) on a local cluster of two: the same arrays and rows."""
    serial = monte_carlo(['nmpc', 'rnpc'], 3, 4, NMPC_UNCERTAINTY, steps=150,
                         runner=SerialRunner())
    identified = noise_monte_carlo(NOISE_LEVELS[:3], runs=3, duration=8.0)
    with open_runner(workers=2, stream=io.StringIO()) as runner:
        assert runner.workers == 2
        spread = monte_carlo(['nmpc', 'rnpc'], 3, 4, NMPC_UNCERTAINTY, steps=150,
                             runner=runner)
        assert noise_monte_carlo(NOISE_LEVELS[:3], runs=3, duration=8.0,
                                 runner=runner) == identified
    assert raw(spread) == raw(serial)
    assert serial['summary'] == spread['summary'] and not serial['results'][0].failed.any()


def test_a_worker_killed_mid_sweep_has_its_task_run_again_with_the_same_result():
    """SIGKILL the worker process running an NMPC plant: Dask runs that task again and the
    Monte Carlo is what it is serial, to the last bit."""
    serial = monte_carlo(['nmpc'], 4, 9, NMPC_UNCERTAINTY, steps=150, runner=SerialRunner())
    killed = {}
    with open_runner(workers=2, stream=io.StringIO()) as runner:
        client = runner.client
        pids = client.run(os.getpid)

        def kill_a_busy_worker():
            deadline = time.monotonic() + 60.0
            while time.monotonic() < deadline and not killed:
                for worker, keys in client.processing().items():
                    if keys:
                        killed['worker'], killed['keys'] = worker, list(keys)
                        os.kill(pids[worker], signal.SIGKILL)
                        return
                time.sleep(0.01)

        killer = threading.Thread(target=kill_a_busy_worker)
        killer.start()
        spread = monte_carlo(['nmpc'], 4, 9, NMPC_UNCERTAINTY, steps=150, runner=runner)
        killer.join()
        assert not psutil.pid_exists(pids[killed['worker']]) or \
            psutil.Process(pids[killed['worker']]).status() == psutil.STATUS_ZOMBIE
        assert set(client.run(os.getpid).values()) != set(pids.values())  # a new worker
    assert killed['keys'], 'the killed worker was running a task'
    assert raw(spread) == raw(serial)


def test_a_scheduler_that_cannot_be_reached_or_has_no_worker_gets_one_line_and_exit_2():
    """--scheduler at a closed port, at a scheme Dask does not know, or at a scheduler with no
    worker: one line, exit 2, within the timeout."""
    from distributed import LocalCluster
    with socket_port() as port:
        closed = f'tcp://127.0.0.1:{port}'
    started = time.monotonic()
    done = experiment('--monte-carlo', '10', '--duration', '1', '--scheduler', closed,
                      '--scheduler-timeout', '1')
    assert done.returncode == 2 and done.stdout == ''
    assert done.stderr.splitlines() == [
        f'uwr_experiment: error: cannot reach the Dask scheduler at {closed} within 1 s '
        f'(OSError: Timed out trying to connect to {closed} after 1 s)']
    assert time.monotonic() - started < 30.0
    odd = experiment('--monte-carlo', '10', '--scheduler', 'udp://host:1',
                     '--scheduler-timeout', '1')
    assert odd.returncode == 2 and len(odd.stderr.splitlines()) == 1
    assert "unknown address scheme 'udp'" in odd.stderr
    with LocalCluster(n_workers=0, protocol='tcp://', host='127.0.0.1',
                      dashboard_address='127.0.0.1:0') as empty:
        idle = experiment('--monte-carlo', '10', '--scheduler', empty.scheduler_address,
                          '--scheduler-timeout', '1')
    assert idle.returncode == 2
    assert idle.stderr.splitlines() == [
        f'uwr_experiment: error: the Dask scheduler at {empty.scheduler_address} has no worker '
        f'after 1 s: start one with `dask worker {empty.scheduler_address}`']
    bad = experiment('--monte-carlo', '10', '--workers', '0')
    assert bad.returncode == 2 and bad.stderr.splitlines() == [
        'uwr_experiment: error: --workers must be at least 1, got 0']


def test_ctrl_c_cancels_the_sweep_stops_the_workers_and_writes_nothing(tmp_path):
    """SIGINT to the process group (a terminal's Ctrl-C) mid-sweep: exit 130 within seconds,
    no traceback from the workers, no sweep.csv or sweep.png, no worker process left."""
    out = tmp_path / 'sweep'
    process = subprocess.Popen(
        [console_script('uwr_experiment'), '--controller', 'nmpc', '--monte-carlo', '4',
         '--sweep', 'h=0.5,1', '--sweep-out', str(out), '--workers', '2'],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True,
        preexec_fn=sigint_as_a_terminal_gives_it)
    try:
        assert 'sweeps run on' in process.stderr.readline()
        time.sleep(1.0)  # the tasks are on the workers
        workers = psutil.Process(process.pid).children(recursive=True)
        assert len([w for w in workers if 'python' in w.name()]) >= 2
        os.killpg(process.pid, signal.SIGINT)
        started = time.monotonic()
        assert process.wait(timeout=30) == 130
        assert time.monotonic() - started < 15.0
    finally:
        if process.poll() is None:
            os.killpg(process.pid, signal.SIGKILL)
        _, errors = process.communicate()
    assert 'Traceback' not in errors, errors
    assert not out.exists() or list(out.iterdir()) == []
    gone, alive = psutil.wait_procs(workers, timeout=10)
    assert alive == []


def test_ctrl_c_on_a_shared_cluster_cancels_every_task_of_the_sweep_there():
    """With --scheduler, the cluster outlives the sweep: after the interrupt none of the
    sweep's tasks is left on it, queued or running."""
    from distributed import Client, LocalCluster
    with LocalCluster(n_workers=1, threads_per_worker=1, protocol='tcp://', host='127.0.0.1',
                      dashboard_address='127.0.0.1:0') as cluster, Client(cluster) as client:
        process = subprocess.Popen(
            [console_script('uwr_experiment'), '--mc-controllers', 'nmpc', '--monte-carlo', '6',
             '--scheduler', cluster.scheduler_address], stdout=subprocess.PIPE,
            stderr=subprocess.PIPE, text=True, start_new_session=True,
            preexec_fn=sigint_as_a_terminal_gives_it)
        try:
            assert 'sweeps run on ' + cluster.scheduler_address in process.stderr.readline()
            deadline = time.monotonic() + 30.0
            while not any(client.processing().values()) and time.monotonic() < deadline:
                time.sleep(0.05)
            assert any(client.processing().values()), 'the sweep reached the cluster'
            os.kill(process.pid, signal.SIGINT)
            assert process.wait(timeout=30) == 130
        finally:
            if process.poll() is None:
                os.killpg(process.pid, signal.SIGKILL)
            process.communicate()
        left = client.run_on_scheduler(lambda dask_scheduler: len(dask_scheduler.tasks))
        deadline = time.monotonic() + 10.0
        while left and time.monotonic() < deadline:
            time.sleep(0.1)
            left = client.run_on_scheduler(lambda dask_scheduler: len(dask_scheduler.tasks))
        assert left == 0


def test_the_sweep_benchmark_quick_measures_every_figure():
    """benchmarks/bench_sweeps.py --quick: each sweep on the workers equal (by digest) to the
    serial one, and every figure docs/sweeps.md shows measured (the speeds are not judged
    here: the parallel suite shares the cores)."""
    import sys
    done = subprocess.run([sys.executable, os.path.join(REPO, 'benchmarks', 'bench_sweeps.py'),
                           '--quick', '--json'], capture_output=True, text=True, timeout=240)
    assert done.returncode == 0, done.stderr[-3000:]
    figures = json.loads(done.stdout)
    assert figures['workers'] == 2 and figures['repeats'] == 1
    assert figures['nmpc']['speedup'] > 0 and figures['nmpc']['plants'] == 4
    assert sorted(figures['batch']) == ['100', '1000']
    assert [figures['batch'][n]['tasks'] for n in ('100', '1000')] == [1, 2]
    assert figures['batch_step']['fixed_ms'] > 0 and figures['batch_step']['per_lane_us'] > 0
    assert 0 < figures['overhead']['per_task_ms'] < 1000
    assert figures['worker_rss_mib'] > 0
