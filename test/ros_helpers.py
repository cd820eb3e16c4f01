"""Helpers for tests over real rclpy and DDS: isolated contexts, spinning, collecting."""

import contextlib
import itertools
import json
import os
import signal
import subprocess
import time

from conftest import console_script, wait_for
import domains
from nav_msgs.msg import Odometry
import rclpy
from rclpy.context import Context
from rclpy.node import Node
from sensor_msgs.msg import JointState

from uwr_msgs_json import contract
from uwr_msgs_json.errors import ContractError
from uwr_msgs_json.processes import stop_processes as stop_all
from uwr_msgs_json.ros.executors import BackgroundSpinner
from uwr_msgs_json.ros.messages import decode_command, decode_state
from uwr_msgs_json.ros.qos import qos_profile

os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'

def run_reporting_stacks(command, timeout: float, env: dict) -> subprocess.CompletedProcess:
    """subprocess.run(command) that, past timeout, has the process print its Python stacks
    (SIGABRT with PYTHONFAULTHANDLER) and fails with them: a hang says where it was."""
    process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                               text=True, env={**env, 'PYTHONFAULTHANDLER': '1'})
    try:
        output, errors = process.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        process.send_signal(signal.SIGABRT)
        try:
            output, errors = process.communicate(timeout=10)
        except subprocess.TimeoutExpired:
            process.kill()
            output, errors = process.communicate()
        raise AssertionError(f'{command[0]} did not end within {timeout:.0f} s; where it '
                             f'was:\n{errors[-8000:]}') from None
    return subprocess.CompletedProcess(command, process.returncode, output, errors)


def run_closed_loop(tmp_path, *arguments, timeout=240, plot=False):
    """Run uwr_closed_loop on a domain of its own; return (process, metrics or None, out).
    Its plot (matplotlib, ~1 s of CPU) only with plot=True."""
    out = tmp_path / 'run'
    done = run_reporting_stacks(
        [console_script('uwr_closed_loop'), '--out', str(out), '--quiet', '--domain-id',
         str(next_domain_id()), *([] if plot else ['--no-plot']), *arguments], timeout,
        {**os.environ, 'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST'})
    metrics = json.loads(done.stdout) if done.returncode == 0 else None
    return done, metrics, out


def interrupt(process, timeout: float = 30.0) -> None:
    """SIGINT a DDS process and wait for it; SIGKILL only one that does not end. A process
    killed while it holds a Fast DDS shared-memory port can hang processes of any domain
    (docs/reliability.md): no test kills one it does not mean to."""
    stop_processes({'process': process}, timeout)


def stop_processes(processes: dict, timeout: float = 30.0) -> dict:
    """Stop every process of {name: Popen} as uwr_closed_loop stops its nodes
    (uwr_msgs_json.processes); their exit codes by name, where one it had to kill (so no
    test leaves a node running) says so, failing a test that asserts every code is 0."""
    stopped = stop_all(processes, timeout)
    return {**stopped.codes, **{name: f'killed: still running {timeout:g} s after SIGINT'
                                for name in stopped.killed}}


def next_domain_id() -> int:
    """A ROS domain id no other process holds, until the end of the test (domains.py)."""
    return domains.reserve()


class RosContext:
    """An rclpy Context on a domain of its own, shut down by close()."""

    def __init__(self) -> None:
        """Initialise rclpy in a new context."""
        self.domain_id = next_domain_id()
        self.context = Context()
        rclpy.init(context=self.context, domain_id=self.domain_id)

    def close(self) -> None:
        """Shut the context down."""
        rclpy.try_shutdown(context=self.context)


class SpinningExecutor(BackgroundSpinner):
    """The package's BackgroundSpinner, with the suite's wait_for."""

    def wait_for(self, predicate, timeout: float) -> bool:
        """Wait until predicate() holds or timeout [s] passes; return whether it holds."""
        return wait_for(predicate, timeout)

    def stop(self, timeout: float = 5.0) -> None:
        """As BackgroundSpinner.stop; a MultiThreadedExecutor's callbacks in flight end first.
        rclpy 7.1.6's shutdown neither waits for them nor for its thread pool (ros2/rclpy#1309
        came after): one running later triggers the guard condition shutdown destroyed, and
        its task prints "exception was never retrieved"."""
        from rclpy.executors import MultiThreadedExecutor
        if isinstance(self.executor, MultiThreadedExecutor):
            self._stop.set()
            self._thread.join(timeout=timeout)
            self.executor._executor.shutdown(wait=True)
        super().stop(timeout)


@contextlib.contextmanager
def spinning(context, *nodes):
    """nodes spun in a thread while the block runs (its SpinningExecutor), destroyed after
    the executor stopped."""
    from rclpy.executors import SingleThreadedExecutor
    executor = SingleThreadedExecutor(context=context)
    for node in nodes:
        executor.add_node(node)
    spinner = SpinningExecutor(executor)
    try:
        yield spinner
    finally:
        spinner.stop()
        for node in nodes:
            node.destroy_node()


def armed(node):
    """node (a managed node built in the test) configured and activated, as a lifecycle
    manager would leave it before a run."""
    from rclpy.lifecycle import TransitionCallbackReturn
    assert node.trigger_configure() == TransitionCallbackReturn.SUCCESS
    assert node.trigger_activate() == TransitionCallbackReturn.SUCCESS
    return node


def bring_up(lifecycle, *names: str, timeout: float = 30.0) -> None:
    """Configure and activate the managed nodes names (processes) over their lifecycle
    services, with a LifecycleClient made on a node the test spins."""
    for name in names:
        assert lifecycle.wait_for_services(name, timeout), f'{name}: no lifecycle services'
        lifecycle.change(name, 'configure', timeout)
        lifecycle.change(name, 'activate', timeout)


@contextlib.contextmanager
def lifecycle_manager(context, *names: str):
    """A LifecycleClient for names on a node of its own, spun while the block runs."""
    from rclpy.executors import SingleThreadedExecutor

    from uwr_msgs_json.ros.lifecycle import LifecycleClient
    node = Node(f'uwr_test_lifecycle_manager_{next(_MANAGERS)}', context=context)
    client = LifecycleClient(node, names)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    spinner = SpinningExecutor(executor)
    try:
        yield client
    finally:
        spinner.stop()
        node.destroy_node()


_MANAGERS = itertools.count()


def serve_emulator(key_path, **config):
    """A fresh key file at key_path and a StationEmulator (EmulatorConfig(**config), the
    default plant) serving on a free port in a thread; (emulator, stop): stop() ends it."""
    import threading

    from uwr_msgs_json.station import create_key_file, load_key
    from uwr_sim.closed_loop import PlantConfig
    from uwr_sim.station_emulator import EmulatorConfig, StationEmulator
    create_key_file(str(key_path))
    emulator = StationEmulator(load_key(str(key_path)), PlantConfig(), EmulatorConfig(**config),
                               port=0)
    done = threading.Event()
    serving = threading.Thread(target=emulator.serve, args=(done,), daemon=True)
    serving.start()

    def stop() -> None:
        done.set()
        serving.join(timeout=5)
    return emulator, stop


def own_shm_segments(pid: int) -> list:
    """The Fast DDS segments process pid created: it holds their lock files open."""
    found = []
    for fd in os.listdir(f'/proc/{pid}/fd'):
        try:
            target = os.readlink(f'/proc/{pid}/fd/{fd}')
        except OSError:
            continue
        name = os.path.basename(target)
        if (target.startswith('/dev/shm/fastrtps_') and name.endswith('_el')
                and not name.startswith('fastrtps_port')):
            found.append(target[:-len('_el')])
    return found


def spin_until(executor, predicate, timeout: float) -> bool:
    """Spin executor in a thread until predicate() holds or timeout [s] passes."""
    spinner = SpinningExecutor(executor)
    try:
        return spinner.wait_for(predicate, timeout)
    finally:
        spinner.stop()


def publishers_matched(node: Node, topic: str) -> int:
    """How many publishers are matched to node's subscription(s) on topic."""
    return sum(subscription.get_publisher_count() for subscription in node.subscriptions
               if subscription.topic_name == topic)


class LoopProbe(Node):
    """Collects every /uwr/state and /uwr/thruster/command by stamp."""

    def __init__(self, context: Context) -> None:
        """Subscribe to state and command with the contract's QoS."""
        super().__init__('uwr_test_probe', context=context)
        self.states = {}
        self.state_arrivals = []
        self.commands = {}
        self.watchdog_commands = []
        self.refused = 0
        self._commands = self.create_subscription(
            JointState, contract.COMMAND.name, self._on_command,
            qos_profile(contract.COMMAND, 'observer'))
        # Subscribe to the state (which starts a lockstep sim) once commands can reach us.
        self._arm_timer = self.create_timer(0.01, self._arm)

    def _arm(self) -> None:
        if self._commands.get_publisher_count() >= 1:
            self._arm_timer.cancel()
            self.create_subscription(Odometry, contract.STATE.name, self._on_state,
                                     qos_profile(contract.STATE, 'observer'))

    def _on_state(self, message) -> None:
        try:
            sample = decode_state(message)
        except ContractError:
            self.refused += 1
            return
        self.state_arrivals.append(time.monotonic())
        self.states.setdefault(sample.stamp_ns, sample)

    def _on_command(self, message) -> None:
        try:
            sample = decode_command(message)
        except ContractError:
            self.refused += 1
            return
        if message.header.frame_id in contract.ZERO_FRAME_IDS:
            self.watchdog_commands.append((time.monotonic(), sample))
        else:
            self.commands.setdefault(sample.stamp_ns, sample)

