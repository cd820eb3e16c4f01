"""Where a sweep's tasks run: here, one after another, or on a Dask cluster.

A sweep is a list of independent tasks (a module-level function and its arguments). Every
runner returns the results in the tasks' order, and a task's result depends on its arguments
only, so a sweep gives the same numbers, to the last bit, serial or on any number of workers.
Dask is imported only when a cluster is asked for.
"""

import argparse
from contextlib import contextmanager
import logging
import os
import sys
import tempfile
import time
from typing import Any, Callable, Iterator, List, Optional, Sequence, TextIO, Tuple

__all__ = ['SweepRunner', 'SerialRunner', 'DaskRunner', 'SchedulerUnreachable', 'Progress',
           'add_runner_arguments', 'open_runner', 'runner_from_args']

#: Seconds to wait for an existing scheduler before giving up on it.
CONNECT_TIMEOUT_S = 10.0
#: A sweep reports its progress once it has run this long, then every PROGRESS_PERIOD_S.
PROGRESS_AFTER_S = 2.0
PROGRESS_PERIOD_S = 5.0

Task = Tuple[Any, ...]
#: Dask settings of the local cluster's workers. Dask starts them with
#: MALLOC_TRIM_THRESHOLD_=65536, which made the NMPC loop's many small allocations 1.4x
#: slower (6x the system time): glibc's default instead. Its statistical profiler and its
#: 20 ms event-loop tick take the GIL from the task's thread: off, and once a second.
LOCAL_WORKER_CONFIG = {'distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_': None,
                       'distributed.worker.profile.enabled': False,
                       'distributed.admin.tick.interval': '1s',
                       'distributed.worker.memory.monitor-interval': '1s',
                       'distributed.admin.system-monitor.interval': '2s'}


class SchedulerUnreachable(OSError):
    """The Dask scheduler named by --scheduler did not answer."""


class Progress:
    """Tasks done of total, rate and time left, on a stream, for sweeps that run long."""

    def __init__(self, label: str, total: int, stream: Optional[TextIO] = None,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.label, self.total, self.done = label, total, 0
        self.stream = stream if stream is not None else sys.stderr
        self.clock = clock
        self.started = clock()
        self.next_report = self.started + PROGRESS_AFTER_S
        self.reported = False

    def advance(self) -> None:
        """One more task done; a line when the last one is PROGRESS_PERIOD_S old."""
        self.done += 1
        now = self.clock()
        if now >= self.next_report or (self.reported and self.done == self.total):
            self.report(now)
            self.next_report = now + PROGRESS_PERIOD_S

    def report(self, now: float) -> None:
        """Print done of total, the rate and the time left."""
        elapsed = max(now - self.started, 1e-9)
        rate = self.done / elapsed
        left = (self.total - self.done) / rate if rate else float('inf')
        print(f'{self.label}: {self.done}/{self.total} tasks, {rate:.2f} tasks/s, '
              f'{elapsed:.0f} s so far, ~{left:.0f} s left', file=self.stream, flush=True)
        self.reported = True


class SweepRunner:
    """Runs a sweep's tasks and returns their results in order."""

    workers = 1

    def map(self, function: Callable, tasks: Sequence[Task], label: str) -> List[Any]:
        """function(*task) for every task, in the tasks' order."""
        raise NotImplementedError


class SerialRunner(SweepRunner):
    """Every task here, one after another (no Dask)."""

    def map(self, function: Callable, tasks: Sequence[Task], label: str) -> List[Any]:
        """function(*task) for every task, in the tasks' order."""
        progress = Progress(label, len(tasks))
        results = []
        for task in tasks:
            results.append(function(*task))
            progress.advance()
        return results


class DaskRunner(SweepRunner):
    """Tasks as Dask futures on a client's cluster; a lost worker's tasks run again elsewhere."""

    def __init__(self, client) -> None:
        self.client = client
        self.workers = max(1, len(client.scheduler_info(n_workers=-1).get('workers', {})))

    def map(self, function: Callable, tasks: Sequence[Task], label: str) -> List[Any]:
        """function(*task) for every task, in the tasks' order; Ctrl-C cancels them all."""
        from distributed import as_completed
        futures = [self.client.submit(function, *task, pure=False) for task in tasks]
        progress = Progress(label, len(tasks))
        try:
            for _ in as_completed(futures):
                progress.advance()
            return self.client.gather(futures)
        except BaseException:
            self.client.cancel(futures)
            raise


def add_runner_arguments(parser: argparse.ArgumentParser) -> None:
    """--scheduler, --workers and --serial: where the sweep's tasks run."""
    group = parser.add_argument_group('where sweeps run (Dask)')
    where = group.add_mutually_exclusive_group()
    where.add_argument('--scheduler', metavar='ADDRESS',
                       help='an existing Dask scheduler, e.g. tcp://host:8786')
    where.add_argument('--workers', type=int, metavar='N',
                       help='a local Dask cluster of N worker processes (default: one per '
                       'core)')
    where.add_argument('--serial', action='store_true',
                       help='no Dask: every task in this process, one after another')
    group.add_argument('--scheduler-timeout', type=float, default=CONNECT_TIMEOUT_S,
                       metavar='SECONDS', help='how long to wait for --scheduler and its '
                       'first worker [s]')


@contextmanager
def runner_from_args(args: argparse.Namespace) -> Iterator[SweepRunner]:
    """The runner the --scheduler / --workers / --serial arguments name, closed after use."""
    with open_runner(scheduler=args.scheduler, workers=args.workers, serial=args.serial,
                     timeout=args.scheduler_timeout) as runner:
        yield runner


@contextmanager
def open_runner(scheduler: Optional[str] = None, workers: Optional[int] = None,
                serial: bool = False, timeout: float = CONNECT_TIMEOUT_S,
                stream: Optional[TextIO] = None) -> Iterator[SweepRunner]:
    """A serial runner, a client of scheduler, or a local cluster of workers processes."""
    stream = stream if stream is not None else sys.stderr
    if not timeout > 0:
        raise ValueError(f'--scheduler-timeout must be > 0 s, got {timeout}')
    if serial:
        yield SerialRunner()
        return
    if workers is not None and workers < 1:
        raise ValueError(f'--workers must be at least 1, got {workers}')
    import dask
    from distributed import Client, LocalCluster
    if scheduler:
        try:
            client = Client(scheduler, timeout=timeout)
        except (OSError, TimeoutError, ValueError) as error:
            raise SchedulerUnreachable(
                f'cannot reach the Dask scheduler at {scheduler} within {timeout:g} s '
                f'({type(error).__name__}: {error})') from None
        cluster = None
    else:
        count = workers or len(os.sched_getaffinity(0))
        scratch = tempfile.TemporaryDirectory(prefix='uwr-dask-', ignore_cleanup_errors=True)
        quiet = _dask_logs_at(logging.ERROR)  # the scheduler and nannies run in this process
        # On 127.0.0.1 only, and its HTTP server (Dask starts one, bokeh or not) on a free
        # port: two sweeps at once do not contend for 8787.
        with dask.config.set(LOCAL_WORKER_CONFIG):
            cluster = LocalCluster(n_workers=count, threads_per_worker=1, processes=True,
                                   host='127.0.0.1', dashboard_address='127.0.0.1:0',
                                   local_directory=scratch.name, silence_logs=logging.ERROR,
                                   preload=[__name__])
        client = Client(cluster)
    try:
        _wait_for_a_worker(client, scheduler, timeout)
        runner = DaskRunner(client)
        where = scheduler or f'a local cluster of {runner.workers} worker processes'
        link = _dashboard_link(client, cluster is not None)
        print(f'sweeps run on {where}' + (f'; dashboard {link}' if link else ''),
              file=stream, flush=True)
        yield runner
    except BaseException:
        if cluster is not None:  # Ctrl-C, an error: its tasks are of no use now
            _dask_logs_at(logging.CRITICAL)  # it logs each worker it loses, with a traceback
            _stop_local_workers(cluster)
        raise
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
            scratch.cleanup()
            quiet()


def dask_setup(worker) -> None:
    """Dask's preload hook in each local worker process: a terminal's Ctrl-C reaches the
    whole process group, and it is the client's to handle (it cancels the sweep and closes the
    cluster), not a traceback of every worker's."""
    import signal
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _dask_logs_at(level: int) -> Callable[[], None]:
    """Dask's loggers at level or above from now (LocalCluster's silence_logs holds only while
    it starts); returns what puts them back."""
    loggers = [logging.getLogger(name) for name in ('distributed', 'tornado')]
    previous = [logger.level for logger in loggers]
    for logger in loggers:
        logger.setLevel(level)

    def restore() -> None:
        for logger, old in zip(loggers, previous):
            logger.setLevel(old)
    return restore


def _stop_local_workers(cluster) -> None:
    """End the local worker processes now: a graceful close waits seconds for a task's
    solve to return."""
    import signal
    for nanny in list(cluster.workers.values()):
        nanny.close_gracefully()  # no restart of the worker it is about to lose
        pid = nanny.pid
        if pid:
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass


def _wait_for_a_worker(client, scheduler: Optional[str], timeout: float) -> None:
    """Refuse a scheduler with no worker within timeout: its sweep would wait forever."""
    try:
        client.wait_for_workers(1, timeout=timeout)
    except TimeoutError:
        raise SchedulerUnreachable(f'the Dask scheduler at {scheduler} has no worker after '
                                   f'{timeout:g} s: start one with `dask worker '
                                   f'{scheduler}`') from None


def _has_dashboard() -> bool:
    """Whether Dask can serve its dashboard here (it needs bokeh, which uwr does not)."""
    import importlib.util
    return importlib.util.find_spec('bokeh') is not None


def _dashboard_link(client, local: bool) -> Optional[str]:
    """The scheduler's dashboard address, when it serves one (here: when bokeh is installed)."""
    if 'dashboard' not in client.scheduler_info(n_workers=0).get('services', {}):
        return None
    if local and not _has_dashboard():
        return None
    return client.dashboard_link
