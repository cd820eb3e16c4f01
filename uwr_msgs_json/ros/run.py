"""A node process's main: rclpy.init, build, spin until a signal or done, end cleanly."""

import contextlib
import gc
import os
import re
import signal
import sys
import tempfile
from typing import Callable, Optional, Sequence

import rclpy
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException
from rclpy.impl.implementation_singleton import rclpy_implementation
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions

from uwr_msgs_json import early_signals
from uwr_msgs_json.dependencies import missing_module_message
from uwr_msgs_json.ros.executors import make_executor
from uwr_msgs_json.ros.middleware import (
    end_process_keeping_participant,
    remove_unfinished_segments,
)
from uwr_msgs_json.ros.scheduling import apply_realtime_priority

__all__ = ['rcl_error_line', 'run_node']

RCLError = rclpy_implementation.RCLError



@contextlib.contextmanager
def _rcl_log_held_back():
    """rcl's own log lines of the block (it logs what it refuses, then raises) held back
    from stderr: written out when the block succeeds, dropped when it raises (the error
    says it in one line)."""
    sys.stderr.flush()
    saved = os.dup(2)
    held = tempfile.TemporaryFile()
    succeeded = False
    try:
        os.dup2(held.fileno(), 2)
        yield
        succeeded = True
    finally:
        os.dup2(saved, 2)
        os.close(saved)
        if succeeded:
            held.seek(0)
            logged = held.read()
            if logged:
                os.write(2, logged)
        held.close()



def rcl_error_line(error: Exception) -> str:
    """An rcl error as one line, without rcl's source locations."""
    text = ' '.join(str(error).split())
    return re.sub(r',? at [^ ]*\.c:\d+', '', text)



def run_node(build: Callable[[], Node], args: Optional[Sequence[str]] = None,
             executor_choice: Optional[str] = None) -> int:
    """rclpy.init, build the node, spin; 0 on SIGINT/SIGTERM or once the node says it is
    done (its `done` attribute), 2 with one line on bad config.

    The signals only set a flag that the spin loop checks between callbacks, so no
    KeyboardInterrupt ever lands inside a callback (where it can leave the executor holding
    the node's handles and destroy_node() waiting for ever).
    """
    remove_unfinished_segments()  # middleware.FASTDDS_UNFINISHED_SEGMENT
    try:
        with _rcl_log_held_back():
            rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    except RCLError as error:  # rcl refused the command line (a params file it cannot read)
        print(f'error: {rcl_error_line(error)}', file=sys.stderr)
        return 2
    stop = early_signals.STOP  # set already if a signal came while the process started
    previous = early_signals.install()
    executor = make_executor(choice=executor_choice)
    node = None
    code = 0
    leave_process = False  # only once the node has ended as it should (not on a crash)
    try:
        try:
            node = build()
            # What exists now (rclpy, numpy, the node) lives as long as the process: keep
            # it out of the collector, whose full pass over it costs ~9 ms here - a missed
            # 100 Hz step.
            gc.collect()
            gc.freeze()
            apply_realtime_priority(node)
            executor.add_node(node)
            while not stop.is_set() and rclpy.ok() and not getattr(node, 'done', False):
                executor.spin_once(timeout_sec=0.1)
        except ExternalShutdownException:
            pass
        except (ValueError, ParameterException) as error:  # a bad parameter: one line
            print(f'error: {error}', file=sys.stderr)
            code = 2
        except ModuleNotFoundError as error:  # e.g. casadi for controller nmpc
            print(f'error: {missing_module_message(error.name)}', file=sys.stderr)
            code = 2
        leave_process = early_signals.PROCESS_ENTRY.is_set()
    finally:
        executor.shutdown()
        if node is not None:
            node.keep_participant = leave_process
            node.destroy_node()
        if leave_process:  # middleware.FASTDDS_DELETE_DEADLOCK
            end_process_keeping_participant(code)
        rclpy.try_shutdown()
        for signum, handler in previous.items():
            signal.signal(signum, handler)
        stop.clear()
    return code
