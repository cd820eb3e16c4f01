"""rclpy plumbing shared by the uwr nodes: QoS, parameters from settings dataclasses,
diagnostics, and a main that exits 0 on SIGINT/SIGTERM. The only rclpy-importing module here.
"""

import collections
import contextlib
import dataclasses
import functools
import gc
import os
import re
import signal
import sys
import tempfile
import threading
import time
from typing import Callable, Dict, Iterable, Optional, Sequence

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import (
    FloatingPointRange,
    IntegerRange,
    ParameterDescriptor,
    SetParametersResult,
)
import rclpy
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.clock import Clock, ClockType
from rclpy.context import Context
from rclpy.duration import Duration
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.experimental import EventsExecutor
from rclpy.impl.implementation_singleton import rclpy_implementation
from rclpy.lifecycle import LifecycleNodeMixin, TransitionCallbackReturn
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions

from uwr_msgs_json import contract, early_signals
from uwr_msgs_json.contract import QosSpec, TopicSpec
from uwr_msgs_json.dependencies import missing_module_message
from uwr_msgs_json.errors import ParameterError
from uwr_msgs_json.ros.estop_guard import EstopGuard
from uwr_msgs_json.ros.shm import remove_unfinished_segments

__all__ = ['serialized', 'SerializedNode', 'ManagedNode', 'TransitionCallbackReturn',
           'CountedPublisher', 'ACK_TIMEOUT_S', 'qos_profile',
           'declare_settings', 'declare_parameter', 'settings_from_node', 'parameter_values',
           'diagnostic_array', 'LEVELS', 'EXECUTORS', 'make_executor', 'BackgroundSpinner',
           'REALTIME_PRIORITY', 'declare_realtime_priority', 'use_fifo_scheduling', 'run_node',
           'end_process_keeping_participant', 'config_file', 'discovery_environment',
           'SetParametersResult', 'time_origin_callback']

#: How often an e-stopped managed node checks that it has left active [s] (its zero went out
#: when the stop came, from the e-stop guard's thread).
LEAVE_ACTIVE_PERIOD_S = 0.05
#: How long a stopping node waits in all for its subscribers to acknowledge its messages [s].
ACK_TIMEOUT_S = 5.0  # a recorder behind a 1 kHz lockstep loop needs more than 1 s
RCLError = rclpy_implementation.RCLError
LEVELS = {'OK': DiagnosticStatus.OK, 'WARN': DiagnosticStatus.WARN,
          'ERROR': DiagnosticStatus.ERROR, 'STALE': DiagnosticStatus.STALE}


def serialized(method):
    """Run a SerializedNode callback under the node's callback lock."""
    @functools.wraps(method)
    def wrapper(self, *args):
        with self.callback_lock:
            return method(self, *args)
    return wrapper


class SerializedNode(Node):
    """A Node whose @serialized callbacks never run at the same time, whatever the executor.

    Each callback gets a callback group of its own, so a multi-threaded executor never finds
    a ready entity behind a busy group (rclpy then skips it until the next wake-up); the
    node's lock keeps its state consistent instead.
    """

    def __init__(self, *args, **kwargs) -> None:
        """Create the node and its callback lock."""
        self.callback_lock = threading.RLock()
        self.published: Dict[str, int] = collections.Counter()
        self._counted: list = []
        self._warned: Dict[str, list] = {}  # site -> [next time to log, held back since]
        #: destroy_node leaves the DDS participant alone (run_node ends the process next)
        self.keep_participant = False
        #: held for a publish that only an armed node may make, and by what disarms it
        self.command_gate = threading.RLock()
        self.estop_guard: Optional[EstopGuard] = None  # a node that acts on the e-stop
        super().__init__(*args, **kwargs)

    def warn_throttled(self, site: str, text: str, period_s: float = 1.0) -> None:
        """Log a warning at most once per period_s for site, saying how many were held back.

        rclpy's throttle_duration_sec inspects the caller's frame and source file on every
        call, ~0.3 ms here even when it prints nothing: too slow for a flood of bad messages.
        """
        now = time.monotonic()
        entry = self._warned.setdefault(site, [now, 0])
        if now < entry[0]:
            entry[1] += 1
            return
        held = f' ({entry[1]} more like it in the last {period_s:g} s)' if entry[1] else ''
        self.get_logger().warning(text + held)
        entry[0], entry[1] = now + period_s, 0

    def publisher(self, message_type: type, topic: TopicSpec) -> 'CountedPublisher':
        """A publisher on a contract topic, with its QoS, counting what it publishes."""
        publisher = CountedPublisher(
            self.create_publisher(message_type, topic.endpoint_name, qos_profile(topic)),
            topic.name, self.published)
        self._counted.append(publisher)
        return publisher

    def report(self) -> None:
        """Publish this node's diagnostics (nodes override it); also called at shutdown."""

    def destroy_node(self) -> None:
        """Publish a last report, let subscribers acknowledge what is out, then destroy.

        With keep_participant (set by run_node when it ends a node's own process) only the
        endpoints are destroyed (peers unmatch them at once) and the process then ends,
        because Fast DDS 2.14 can deadlock deleting a
        participant while a discovery callback runs (a peer's reader going away at the same
        moment): the deleting thread spins at 100 % CPU for ever, holding the mutex that
        callback waits for. Seen with seven nodes stopped together.
        """
        with self.callback_lock:
            if self.context.ok():
                self.report()
                deadline = time.monotonic() + ACK_TIMEOUT_S
                for publisher in self._counted:
                    left = max(0.0, deadline - time.monotonic())
                    publisher.wait_for_all_acked(Duration(nanoseconds=int(left * 1e9)))
        if self.estop_guard is not None:
            self.estop_guard.stop(destroy_node=not self.keep_participant)
        if not self.keep_participant:
            super().destroy_node()
            return
        for entities, destroy in ((self.publishers, self.destroy_publisher),
                                  (self.subscriptions, self.destroy_subscription),
                                  (self.clients, self.destroy_client),
                                  (self.services, self.destroy_service),
                                  (self.timers, self.destroy_timer)):
            for entity in list(entities):
                destroy(entity)

    def subscribe(self, message_type: type, topic: TopicSpec, callback: Callable,
                  raw: bool = False):
        """A consumer's subscription to a contract topic, in a callback group of its own.

        raw: the callback gets the CDR bytes (decode them with uwr_msgs_json.cdr).
        """
        return self.create_subscription(message_type, topic.endpoint_name, callback,
                                        qos_profile(topic, 'consumer'),
                                        callback_group=MutuallyExclusiveCallbackGroup(),
                                        raw=raw)

    def every(self, period: float, callback: Callable, steady: bool = False):
        """A timer of its own callback group, on the ROS clock or (steady) on wall time."""
        return self.create_timer(period, callback, callback_group=MutuallyExclusiveCallbackGroup(),
                                 clock=Clock(clock_type=ClockType.STEADY_TIME) if steady else None)


class ManagedNode(LifecycleNodeMixin, SerializedNode):
    """A SerializedNode that is a managed (lifecycle) node: it starts unconfigured and serves
    change_state, get_state, get_available_states, get_available_transitions and
    get_transition_graph under ~/, and publishes ~/transition_event, as rclcpp's do.

    It is armed only while active and not e-stopped: arm() from on_activate, disarm() from
    on_deactivate; true on /uwr/estop (watch_estop: any QoS, in a thread of its own) disarms it
    at once, deactivates it and refuses activation until false comes. Subclasses override
    on_configure, ... (run under the callback lock) and on_disarmed (what zero means for
    them), and publish what only an armed node may send through send_if_armed.
    """

    def __init__(self, node_name: str, **kwargs) -> None:
        """Create the node, then its state machine and lifecycle services; disarmed."""
        SerializedNode.__init__(self, node_name, **kwargs)
        LifecycleNodeMixin.__init__(self, enable_communication_interface=True)
        service = self._service_change_state
        service.callback = functools.partial(self._refusing_invalid, service.callback)
        self.armed = False  # active and not e-stopped: only then does it command
        self.estop = False  # latched by true on /uwr/estop, cleared by false
        # disarmed by a stop while active: leave active even if a release comes first
        self._stopped_while_armed = False
        self._disarmed_s = 0.0  # [s] since first armed, up to the last re-arm
        self._disarmed_at: Optional[float] = None  # [monotonic s] disarmed after being armed

    def disarmed_seconds(self) -> float:
        """Time [s] disarmed since the node was first armed (deactivated, e-stopped)."""
        now = time.monotonic()
        return self._disarmed_s + (now - self._disarmed_at if self._disarmed_at else 0.0)

    @property
    def estops(self) -> int:
        """E-stops taken (each that latched it)."""
        return self.estop_guard.stops if self.estop_guard is not None else 0

    def watch_estop(self, leave_active_timer: bool = True) -> None:
        """Hear /uwr/estop from any publisher, in the guard's thread (call it last in
        __init__: a stop published earlier is taken at once). The node leaves active on its
        own executor: every LEAVE_ACTIVE_PERIOD_S, or (leave_active_timer False) from a timer
        of the subclass's that calls leave_active_if_stopped (rclpy's EventsExecutor has no
        guard conditions)."""
        if leave_active_timer:
            self.every(LEAVE_ACTIVE_PERIOD_S, self._leave_active_now, steady=True)
        self.estop_guard = EstopGuard(self, self._on_estop, self._on_estop_release,
                                      lambda: self.armed)

    def send_if_armed(self, send: Callable[[], object]) -> bool:
        """Call send() only while armed, under the command gate: once an e-stop or a disarm
        has sent its zero, nothing this node sends after it is anything but zero."""
        with self.command_gate:
            if not self.armed:
                return False
            send()
            return True

    def arm(self) -> bool:
        """Arm (from on_activate); False, logged, while the e-stop is latched."""
        with self.command_gate:
            if self.estop:
                self.get_logger().error('activate refused: the e-stop is latched (publish '
                                        f'false on {contract.ESTOP.name} first)')
                return False
            self.armed = True
            self._stopped_while_armed = False
            if self._disarmed_at is not None:
                self._disarmed_s += time.monotonic() - self._disarmed_at
                self._disarmed_at = None
            return True

    def disarm(self) -> None:
        """Disarm; on_disarmed() when it was armed."""
        with self.command_gate:
            was_armed, self.armed = self.armed, False
            if was_armed:
                self._disarmed_at = time.monotonic()
                self.on_disarmed()

    def on_disarmed(self) -> None:
        """What the node does the moment it is disarmed (send zero)."""

    def _on_estop(self, first: bool) -> None:
        """The guard's thread: latch, disarm (its zero goes out now), then leave active on
        the node's own executor."""
        with self.command_gate:
            self.estop = True
            if self.armed:
                self._stopped_while_armed = True
            self.disarm()
        if first:
            self.get_logger().error('e-stop: disarmed')

    def _on_estop_release(self) -> None:
        with self.command_gate:
            self.estop = False
        self.get_logger().warning('e-stop released: activate to arm again')

    @serialized
    def _leave_active_now(self) -> None:
        self.leave_active_if_stopped()

    def leave_active_if_stopped(self) -> None:
        """Deactivate while the e-stop holds (also when it came while activating), or once
        a stop disarmed it, even when the release came before this ran (a busy executor):
        never active and disarmed, which a later activate would take for armed."""
        if (self.estop or self._stopped_while_armed) and self.lifecycle_state == 'active':
            self.trigger_deactivate()
        if self.lifecycle_state != 'active':
            self._stopped_while_armed = False

    def arming_values(self) -> Dict[str, object]:
        """The diagnostics values of the lifecycle and the e-stop."""
        return {'lifecycle': self.lifecycle_state, 'armed': str(self.armed).lower(),
                'estop': str(self.estop).lower(), 'estops': self.estops,
                'disarmed_s': round(self.disarmed_seconds(), 3)}

    def _refusing_invalid(self, change_state, request, response):
        """rclpy's change_state raises on a transition the current state has not (cleanup
        while active): the executor then ends the process. Refuse it, as rclcpp does."""
        try:
            return change_state(request, response)
        except (RCLError, RuntimeError) as error:
            self.get_logger().warning(f'transition {request.transition.id} '
                                      f'{request.transition.label!r} refused in state '
                                      f'{self.lifecycle_state}: {error}')
            response.success = False
            return response

    @property
    def lifecycle_state(self) -> str:
        """The label of the current lifecycle state (unconfigured, inactive, active, ...)."""
        return self._state_machine.current_state[1]


class CountedPublisher:
    """An rclpy publisher that counts its messages in a node-wide Counter by topic."""

    def __init__(self, publisher, topic: str, counter: Dict[str, int]) -> None:
        """Wrap publisher."""
        self.inner = publisher
        self._topic = topic
        self._counter = counter

    def publish(self, message) -> None:
        """Publish and count."""
        self.inner.publish(message)
        self._counter[self._topic] += 1

    def __getattr__(self, name: str):
        """Everything else is the rclpy publisher's."""
        return getattr(self.inner, name)


ROLES = ('publisher', 'consumer', 'observer')


def qos_profile(spec, role: str = 'publisher') -> QoSProfile:
    """The rclpy QoSProfile of a contract QosSpec (or TopicSpec) for a role in ROLES."""
    if isinstance(spec, TopicSpec):
        spec = spec.qos
    assert isinstance(spec, QosSpec) and role in ROLES
    history = spec.transient_local and (role != 'consumer' or spec.consumer_history)
    depth = spec.consumer_depth if role == 'consumer' and spec.consumer_depth else spec.depth
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST, depth=depth,
        reliability=ReliabilityPolicy.RELIABLE if spec.reliable
        else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if history else DurabilityPolicy.VOLATILE)


def declare_parameter(node: Node, name: str, default, description: str,
                      low=None, high=None, read_only: bool = False) -> None:
    """Declare one parameter with its description and, for numbers, its inclusive range."""
    descriptor = ParameterDescriptor(name=name, description=description, read_only=read_only)
    if isinstance(default, bool) or isinstance(default, str):
        pass
    elif isinstance(default, int):
        descriptor.integer_range = [IntegerRange(
            from_value=int(low if low is not None else -2 ** 62),
            to_value=int(high if high is not None else 2 ** 62), step=1)]
    elif isinstance(default, float):
        descriptor.floating_point_range = [FloatingPointRange(
            from_value=float(low if low is not None else -1e300),
            to_value=float(high if high is not None else 1e300), step=0.0)]
    node.declare_parameter(name, default, descriptor)


def declare_settings(node: Node, settings_type: type, prefix: str = '',
                     skip: Sequence[str] = (), read_only: bool = False) -> None:
    """Declare a parameter per field of a settings dataclass, from its metadata (a field's
    own read_only, or read_only for all); a tuple default is declared as a list."""
    for spec in dataclasses.fields(settings_type):
        if spec.name in skip or 'description' not in spec.metadata:
            continue
        low, high = spec.metadata.get('range', (None, None))
        default = float(spec.default) if spec.type is float else spec.default
        if isinstance(default, tuple):
            default = list(default)
        declare_parameter(node, prefix + spec.name, default, spec.metadata['description'],
                          low, high, read_only or spec.metadata.get('read_only', False))


def parameter_values(node: Node, names: Iterable[str],
                     changes: Sequence = ()) -> Dict[str, object]:
    """Current values of names, with pending changes (rclpy Parameters) applied."""
    values = {name: node.get_parameter(name).value for name in names}
    values.update({change.name: change.value for change in changes if change.name in values})
    return values


def settings_from_node(node: Node, settings_type: type, prefix: str = '',
                       changes: Sequence = (), **overrides):
    """Build settings_type from the node's parameters (plus pending changes)."""
    names = [prefix + spec.name for spec in dataclasses.fields(settings_type)
             if node.has_parameter(prefix + spec.name)]
    values = parameter_values(node, names, changes)
    kwargs = {name[len(prefix):]: value for name, value in values.items()}
    kwargs.update(overrides)
    return settings_type(**kwargs)


def time_origin_callback(node: Node, move: Callable[[int], None]):
    """A set-parameters callback giving a new time_origin to move (in ns of ROS time).

    move raises ParameterError to refuse; its message is the service's reason. The node
    logs every accepted move.
    """
    def on_set_parameters(changes) -> SetParametersResult:
        for change in changes:
            if change.name != 'time_origin':
                continue
            origin_ns = round(change.value * 1e9)
            try:
                move(origin_ns)
            except ParameterError as error:
                return SetParametersResult(successful=False, reason=str(error))
            node.get_logger().info(f'time origin moved to {origin_ns * 1e-9:.3f} s')
        return SetParametersResult(successful=True)
    return on_set_parameters


def diagnostic_array(node: Node, name: str, level: str, message: str,
                     values: Dict[str, object]) -> DiagnosticArray:
    """One DiagnosticStatus for this node, stamped with its clock.

    A SerializedNode's values also get `published <topic>`: messages it published so far
    (not counting this one).
    """
    status = DiagnosticStatus(level=LEVELS[level], name=name, message=message,
                              hardware_id=node.get_name())
    values = {**values, **{f'published {topic}': count
                           for topic, count in sorted(getattr(node, 'published', {}).items())}}
    status.values = [KeyValue(key=key, value=str(value)) for key, value in values.items()]
    array = DiagnosticArray()
    array.header.stamp = node.get_clock().now().to_msg()
    array.status = [status]
    return array


#: Executors run_node can spin a node with (environment variable UWR_EXECUTOR).
EXECUTORS = ('events', 'single')


def make_executor(context: Optional[Context] = None, choice: Optional[str] = None):
    """The executor the uwr processes spin: rclpy's EventsExecutor unless UWR_EXECUTOR=single.

    The EventsExecutor dispatches from C++ without rebuilding a wait set per callback: on
    the lockstep loop it gives about 1.6x the steps per second of the SingleThreadedExecutor
    and a fifth of its 100 Hz latency p99 (benchmarks/bench_ros.py). choice overrides the
    environment (rclpy 7.1.6's EventsExecutor fails on subscription callbacks that take the
    message info: the recorder asks for 'single').
    """
    choice = choice or os.environ.get('UWR_EXECUTOR') or 'events'
    if choice not in EXECUTORS:
        raise ValueError(f'UWR_EXECUTOR must be one of {", ".join(EXECUTORS)}, got {choice!r}')
    if choice == 'single':
        return SingleThreadedExecutor(context=context)
    return EventsExecutor(context=context)


class BackgroundSpinner:
    """Spins an executor in a daemon thread, a spin_once at a time, until stop().

    (The EventsExecutor's own spin() in a thread never runs the timers of a node on a
    non-default context; a spin_once loop does.)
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


#: The parameter by which a loop node asks for real-time scheduling (applied by run_node).
REALTIME_PRIORITY = 'realtime_priority'


def declare_realtime_priority(node: Node) -> None:
    """Declare realtime_priority: SCHED_FIFO for the whole process, as ros2_control offers."""
    declare_parameter(node, REALTIME_PRIORITY, 0,
                      'SCHED_FIFO priority of every thread of the process, DDS threads '
                      'included (1-99; 0: normal scheduling); needs root, CAP_SYS_NICE or an '
                      'rtprio limit, else a warning and normal scheduling', 0, 99,
                      read_only=True)


def use_fifo_scheduling(priority: int) -> int:
    """Put every thread of this process under SCHED_FIFO at priority (threads started later
    inherit it); the number of threads. PermissionError if the OS refuses."""
    tids = [int(tid) for tid in os.listdir('/proc/self/task')]
    for tid in tids:
        os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(priority))
    return len(tids)


def _apply_realtime_priority(node: Node) -> None:
    if not node.has_parameter(REALTIME_PRIORITY):
        return
    priority = node.get_parameter(REALTIME_PRIORITY).value
    if priority == 0:
        return
    try:
        threads = use_fifo_scheduling(priority)
    except PermissionError:
        node.get_logger().warning(
            f'{REALTIME_PRIORITY} {priority}: SCHED_FIFO not permitted (needs root, '
            f'CAP_SYS_NICE or an rtprio limit in /etc/security/limits.conf); running with '
            f'normal scheduling')
        return
    node.get_logger().info(f'SCHED_FIFO priority {priority} for the {threads} threads of '
                           f'this process')


def _remove_own_shm_segments() -> None:
    """Unlink the Fast DDS shared-memory segment this process created, as deleting its
    participant would: the segment whose lock file (<segment>_el) the process holds open.
    Peers keep what they mapped; the shared port files stay (reused by port number)."""
    for fd in os.listdir('/proc/self/fd'):
        try:
            target = os.readlink(f'/proc/self/fd/{fd}')
        except OSError:
            continue
        folder, name = os.path.split(target)
        if folder == '/dev/shm' and name.startswith('fastrtps_') and name.endswith('_el') \
                and not name.startswith('fastrtps_port'):
            for path in (target, target[:-len('_el')]):
                try:
                    os.unlink(path)
                except OSError:
                    pass


def end_process_keeping_participant(code: int) -> None:
    """End this process now, without deleting its DDS participant (the Fast DDS 2.14
    deadlock: see SerializedNode.destroy_node), having unlinked its shared-memory segment."""
    _remove_own_shm_segments()
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)


def config_file(name: str) -> str:
    """config/<name> of the source tree, else of the installed package's share; ValueError
    when neither has it."""
    source_tree = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    here = os.path.join(source_tree, 'config', name)
    if os.path.isfile(here):
        return here
    from ament_index_python.packages import get_package_share_directory
    try:
        return os.path.join(get_package_share_directory('uwr'), 'config', name)
    except (LookupError, ValueError, OSError) as error:
        raise ValueError(f'no config/{name} beside the source and no installed uwr package '
                         f'({error})') from None


def discovery_environment(env: Dict[str, str]) -> Dict[str, str]:
    """env with the discovery settings of the uwr processes, where it has none of its own:
    ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST and config/fastdds.xml as the Fast DDS profile
    (announcements every 0.5 s: a participant started next to running ones is found in
    about that, not in their 3 s default period)."""
    env = dict(env)
    env.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    if 'FASTRTPS_DEFAULT_PROFILES_FILE' not in env:
        try:
            env['FASTRTPS_DEFAULT_PROFILES_FILE'] = config_file('fastdds.xml')
        except ValueError:
            pass  # an install without it: Fast DDS's defaults
    return env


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
    remove_unfinished_segments()  # one a killed node left would hang this one's participant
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
            _apply_realtime_priority(node)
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
        if leave_process:  # without deleting the DDS participant: see SerializedNode
            end_process_keeping_participant(code)
        rclpy.try_shutdown()
        for signum, handler in previous.items():
            signal.signal(signum, handler)
        stop.clear()
    return code
