"""The executor the uwr processes spin, and spinning one in a thread."""

import os
import threading
from typing import Optional

from rclpy.context import Context
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.experimental import EventsExecutor

__all__ = ['EXECUTORS', 'make_executor', 'BackgroundSpinner']


#: Executors run_node can spin a node with (environment variable UWR_EXECUTOR).
EXECUTORS = ('events', 'single')



def make_executor(context: Optional[Context] = None, choice: Optional[str] = None):
    """The executor the uwr processes spin: rclpy's EventsExecutor unless UWR_EXECUTOR=single.

    The EventsExecutor dispatches from C++ without rebuilding a wait set per callback: on
    the lockstep loop it gives about 1.6x the steps per second of the SingleThreadedExecutor
    and a fifth of its 100 Hz latency p99 (benchmarks/bench_ros.py). choice overrides the
    environment (middleware.RCLPY_EVENTS_EXECUTOR_MESSAGE_INFO).
    """
    choice = choice or os.environ.get('UWR_EXECUTOR') or 'events'
    if choice not in EXECUTORS:
        raise ValueError(f'UWR_EXECUTOR must be one of {", ".join(EXECUTORS)}, got {choice!r}')
    if choice == 'single':
        return SingleThreadedExecutor(context=context)
    return EventsExecutor(context=context)



class BackgroundSpinner:
    """Spins an executor in a daemon thread, a spin_once at a time, until stop().

    (middleware.RCLPY_EVENTS_EXECUTOR_THREAD: a spin_once loop, not the executor's spin.)
    """

    def __init__(self, executor) -> None:
        """Start spinning executor."""
        self.executor = executor
        self.error: Optional[BaseException] = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        try:
            while not self._stop.is_set():
                self.executor.spin_once(timeout_sec=0.05)
        except ExternalShutdownException:
            pass
        except Exception as error:  # noqa: BLE001 (a callback's error: stop() raises it)
            if self.executor.context.ok():  # else: the context was shut down under it
                self.error = error

    def stop(self, timeout: float = 5.0) -> None:
        """End the thread, shut the executor down; raise what a callback raised, if any."""
        self._stop.set()
        self._thread.join(timeout=timeout)
        self.executor.shutdown(timeout_sec=timeout)
        if self.error is not None:
            raise self.error
