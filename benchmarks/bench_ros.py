"""Benchmark: the ROS 2 closed loop next to a bare rclpy ping-pong measured in the same run.

Figures: ping-pong round trips/s and RTT p50/p99 between two processes (state-sized
Odometry out, command-sized JointState back; back to back, and paced at 100 Hz for 60 s,
counting round trips longer than the 10 ms period); lockstep control steps/s through
uwr_closed_loop (three node processes); realtime state-to-command latency p50/p99 at 100 Hz
and 1 kHz, missed commands and late sim ticks, as the sim measures them. The ping-pongs and
realtime runs twice: normal scheduling, then SCHED_FIFO (--priority) for the pingers and the
loop nodes alike (skipped, and said, where the OS refuses it, and in --quick). The e-stop
latency: true published on /uwr/estop to the first zero command of an active
uwr_controller_node process fed at 100 Hz, next to one control period plus the ping-pong p99;
the watchdog's: states stop -> its first zero, next to state_timeout plus one period plus
the paced ping-pong's worst round trip.
Usage: python benchmarks/bench_ros.py [--quick] [--json] [--domain-id N] [--priority P]
"""

import argparse
import contextlib
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
import traceback
from typing import List, Optional

import venv_guard  # noqa: F401 - before the rest: without uwr, one line, not a traceback

# isort: split

from uwr_msgs_json.ros.executables import find_executable

PING, PONG = '/uwr_bench/ping', '/uwr_bench/pong'
HANDSHAKE = 900_000_000  # ping numbers of the handshake (a nanosec field: below 1e9)


def _qos():
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    return QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)


def pong(domain_id: int) -> None:
    """The echo side: every Odometry ping is answered by a JointState with its stamp.

    SIGTERM and SIGINT set a flag the spin loop checks, as in the nodes (run_node): rclpy's
    own handlers once left a pong spinning after SIGTERM (a CI run hung on it)."""
    from uwr_msgs_json import early_signals
    early_signals.install()
    from nav_msgs.msg import Odometry
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.signals import SignalHandlerOptions
    from sensor_msgs.msg import JointState
    rclpy.init(domain_id=domain_id, signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node('uwr_bench_pong')
    publisher = node.create_publisher(JointState, PONG, _qos())

    def echo(message):  # the stamp comes back: the ping matches its reply by it
        reply = JointState()
        reply.header.stamp = message.header.stamp
        reply.name = ['main_thruster']
        reply.velocity = [message.pose.pose.position.x]
        publisher.publish(reply)

    node.create_subscription(Odometry, PING, echo, _qos())
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    while not early_signals.STOP.is_set():
        executor.spin_once(timeout_sec=0.1)
    # Deleting the participant while the ping's goes away can deadlock in Fast DDS 2.14 (the
    # nodes leave it to the OS for the same reason)
    from uwr_msgs_json.ros.middleware import end_process_keeping_participant
    end_process_keeping_participant(0)


_contexts: dict = {}  # domain id -> the rclpy context every ping of this process uses


def _ping_context(domain_id: int):
    """This process's rclpy context on domain_id, created once."""
    if domain_id not in _contexts:
        import rclpy
        from rclpy.context import Context
        _contexts[domain_id] = Context()
        rclpy.init(context=_contexts[domain_id], domain_id=domain_id)
    return _contexts[domain_id]


class PingPong:
    """A pong process, matched and answering (after 100 warm-up round trips), and round
    trips against it on demand: a baseline that can be taken between the trials it is for."""

    def __init__(self, domain_id: int) -> None:
        """Start the pong process and match it."""
        from nav_msgs.msg import Odometry
        from rclpy.executors import SingleThreadedExecutor
        from sensor_msgs.msg import JointState
        env = dict(os.environ, ROS_DOMAIN_ID=str(domain_id))
        self.process = subprocess.Popen([sys.executable, __file__, '--pong', '--domain-id',
                                         str(domain_id)], env=env)
        self.node = rclpy_node('uwr_bench_ping', domain_id)
        self.received = set()  # the stamps (ping numbers) of the replies
        self.publisher = self.node.create_publisher(Odometry, PING, _qos())
        self.subscription = self.node.create_subscription(
            JointState, PONG, lambda message: self.received.add(message.header.stamp.nanosec),
            _qos())
        self.executor = SingleThreadedExecutor(context=self.node.context)
        self.executor.add_node(self.node)
        self.message = Odometry()
        self.number = 0
        try:
            self._match()
            self.round_trips(100)
        except BaseException:
            self.close()
            raise

    def _ping(self, number: int) -> None:
        self.message.header.stamp.nanosec = number
        self.publisher.publish(self.message)

    def _wait_reply(self, number: int, timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        while number not in self.received:
            if time.monotonic() > deadline:
                return False
            self.executor.spin_once(timeout_sec=0.05)
        return True

    def _match(self) -> None:
        deadline = time.monotonic() + 30.0
        while (self.publisher.get_subscription_count() < 1
               or self.subscription.get_publisher_count() < 1):
            self.executor.spin_once(timeout_sec=0.05)
            if time.monotonic() > deadline:
                raise RuntimeError('pong never matched')
        # Matched here is not matched there: until a reply comes back the pong's writer may
        # not have matched this reader yet (its reply would be lost), so ping until one does.
        handshake = HANDSHAKE
        self._ping(handshake)
        while not self._wait_reply(handshake, 0.2):
            if time.monotonic() > deadline:
                raise RuntimeError('pong never answered')
            handshake += 1
            self._ping(handshake)

    def round_trips(self, count: int, period_s: float = 0.0) -> List[float]:
        """count round trip times [s]; with period_s, one ping per period (both processes
        idle in between, as in a realtime loop)."""
        rtts = []
        for _ in range(count):
            number, self.number = self.number, self.number + 1
            started = time.perf_counter()
            self._ping(number)
            if not self._wait_reply(number, 10.0):  # reliable and matched: a loss is a fault
                raise RuntimeError(f'no pong for ping {number} in 10 s')
            rtts.append(time.perf_counter() - started)
            if period_s:
                time.sleep(max(0.0, started + period_s - time.perf_counter()))
        return rtts

    def close(self) -> None:
        """Stop the pong process; the node's endpoints go (the context stays: see main)."""
        self.executor.shutdown()
        self.node.destroy_node()
        self.process.terminate()
        try:
            self.process.wait(timeout=10)
        except subprocess.TimeoutExpired:  # never left alive holding our output open
            print('bench_ros: the pong ignored SIGTERM for 10 s: killed', file=sys.stderr)
            self.process.kill()
            self.process.wait()

    def __enter__(self) -> 'PingPong':
        """The matched ping-pong."""
        return self

    def __exit__(self, *_) -> None:
        """close()."""
        self.close()


def rclpy_node(name: str, domain_id: int):
    """A node in this process's context on domain_id."""
    import rclpy
    return rclpy.create_node(name, context=_ping_context(domain_id))


def rtt_figures(rtts: List[float], period_s: float = 0.0) -> dict:
    """Round trips per second, RTT percentiles and maximum [s], and (paced) the round trips
    that took longer than the period (the next ping was due)."""
    missed = sum(rtt > period_s for rtt in rtts) if period_s else 0
    rtts = sorted(rtts)
    return {'round_trips_per_s': len(rtts) / sum(rtts), 'round_trips': len(rtts),
            'rtt_p50_s': rtts[len(rtts) // 2], 'rtt_p99_s': rtts[int(0.99 * len(rtts))],
            'rtt_max_s': rtts[-1], 'missed_deadlines': missed}


def ping_pong(domain_id: int, round_trips: int, period_s: float = 0.0) -> dict:
    """Round trips per second and RTT percentiles against a pong process; with period_s,
    one ping per period (both processes idle in between, as in a realtime loop)."""
    with PingPong(domain_id) as pinger:
        return rtt_figures(pinger.round_trips(round_trips, period_s), period_s)


def closed_loop(domain_id: int, mode: str, duration: float, period: float,
                priority: int = 0, extra: tuple = (), out: Optional[str] = None) -> dict:
    """Run uwr_closed_loop (with extra arguments, into out, or a temporary folder removed
    after) and return its sim's diagnostics and metrics."""
    if out is None:
        with tempfile.TemporaryDirectory(prefix='uwr_bench_') as folder:
            return closed_loop(domain_id, mode, duration, period, priority, extra, folder)
    command = [find_executable('uwr_closed_loop', interpreter_first=True), '--quiet',
               '--mode', mode, '--duration', str(duration), '--control-period', str(period),
               '--out', out, '--domain-id', str(domain_id), '--no-record',
               '--realtime-priority', str(priority), *extra]
    done = subprocess.run(command, capture_output=True, text=True, timeout=600)
    if done.returncode != 0:
        raise RuntimeError(f'uwr_closed_loop {mode} exited {done.returncode}: '
                           f'{done.stderr.strip()[-500:]}')
    with open(os.path.join(out, 'run.json')) as stream:
        run = json.load(stream)
    from uwr_msgs_json.contract import DIAGNOSTIC_NAMES
    sim = run['diagnostics'][DIAGNOSTIC_NAMES['uwr_sim_node']]
    keys = ('steps_per_s', 'latency_p50_s', 'latency_p99_s', 'missed_commands', 'late_ticks',
            'commands', 'states')
    return ({key: float(value) for key, value in sim.items() if key in keys}
            | {'rms_error_m': run['metrics']['rms_error_m']})


#: How an e-stop is published, by who publishes it: uwr_estop's QoS (the contract's: reliable,
#: transient-local), `ros2 topic pub`'s default (its 'default' profile: reliable, volatile),
#: and a best-effort button.
ESTOP_PUBLISHERS = ('uwr_estop', 'ros2_topic_pub', 'best_effort')
#: The NMPC at the heaviest settings its parameter ranges allow.
HEAVIEST_NMPC = ('controller:=nmpc', 'nmpc_steps:=200', 'nmpc_max_iterations:=500')


def _estop_qos(publisher: str):
    from rclpy.qos import QoSPresetProfiles, QoSProfile, ReliabilityPolicy

    from uwr_msgs_json import contract
    from uwr_msgs_json.ros.qos import qos_profile
    if publisher == 'uwr_estop':
        return qos_profile(contract.ESTOP)
    preset = QoSPresetProfiles.get_from_short_key('default')  # ros2 topic pub's (shared)
    return QoSProfile(history=preset.history, depth=preset.depth, durability=preset.durability,
                      reliability=ReliabilityPolicy.BEST_EFFORT if publisher == 'best_effort'
                      else preset.reliability)


class FedController:
    """A uwr_controller_node process (with controller_parameters) fed states at rest and
    references 0.1 m away every period_s (every answer a non-zero command) by an operator
    node that hears its commands as they arrive and drives its lifecycle."""

    def __init__(self, domain_id: int, period_s: float, controller_parameters=(),
                 estop_publisher: Optional[str] = None) -> None:
        """Start the process, the operator node and the feeding thread (stop() ends them)."""
        import threading

        from nav_msgs.msg import Odometry
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from sensor_msgs.msg import JointState
        from std_msgs.msg import Bool
        from trajectory_msgs.msg import JointTrajectory

        from uwr_msgs_json import contract
        from uwr_msgs_json.ros.executors import BackgroundSpinner
        from uwr_msgs_json.ros.lifecycle import LifecycleClient
        from uwr_msgs_json.ros.messages import encode_reference, encode_state
        from uwr_msgs_json.ros.qos import qos_profile
        self.period_s = period_s
        env = dict(os.environ, ROS_DOMAIN_ID=str(domain_id))
        parameters = [argument for value in (f'watchdog_period:={period_s}',
                                             *controller_parameters)
                      for argument in ('-p', value)]
        self.process = subprocess.Popen(
            [find_executable('uwr_controller_node', interpreter_first=True),
             '--ros-args', *parameters], env=env, stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL)
        self.node = rclpy.create_node('uwr_bench_operator', context=_ping_context(domain_id))
        state = self.node.create_publisher(Odometry, contract.STATE.name,
                                           qos_profile(contract.STATE))
        reference = self.node.create_publisher(JointTrajectory, contract.REFERENCE.name,
                                               qos_profile(contract.REFERENCE))
        self.estop = (self.node.create_publisher(Bool, contract.ESTOP.name,
                                                 _estop_qos(estop_publisher))
                      if estop_publisher else None)
        # (perf_counter when the callback ran, frame_id, omega_ref, the middleware's receive
        # time [ns]: stamped as the sample reached this reader, before this process's
        # executor got to it)
        self.arrivals = []
        self.node.create_subscription(JointState, contract.COMMAND.name,
                                      lambda m, info: self.arrivals.append(
                                          (time.perf_counter(), m.header.frame_id,
                                           m.velocity[0], info['received_timestamp'])),
                                      qos_profile(contract.COMMAND, 'observer'))
        self.lifecycle = LifecycleClient(self.node, ['uwr_controller_node'])
        executor = SingleThreadedExecutor(context=self.node.context)
        executor.add_node(self.node)
        self._spinner = BackgroundSpinner(executor)
        self.feeding = threading.Event()  # set: states and references are sent
        self.feeding.set()
        self.last_state = 0.0  # perf_counter of the last state sent
        self._stop = threading.Event()

        def feed() -> None:
            while not self._stop.is_set():
                if self.feeding.is_set():
                    stamp_ns = time.time_ns()
                    reference.publish(encode_reference(stamp_ns, [0], [(0.1, 0.0, 0.0)]))
                    state.publish(encode_state(stamp_ns, 0.0, 0.0))
                    self.last_state = time.perf_counter()
                time.sleep(period_s)
        self._feeder = threading.Thread(target=feed, daemon=True)
        self._feeder.start()

    def bring_up(self) -> None:
        """Wait for the controller (and an e-stop publisher's match); configure it."""
        if not self.lifecycle.wait_for_services('uwr_controller_node', 30.0):
            raise RuntimeError('uwr_controller_node: no lifecycle services')
        if self.estop is not None:  # a volatile publisher: matched before it publishes
            deadline = time.monotonic() + 30.0
            while self.estop.get_subscription_count() < 1 and time.monotonic() < deadline:
                time.sleep(0.01)
        self.lifecycle.change('uwr_controller_node', 'configure')

    def first_after(self, t: float, frames, timeout: float = 30.0) -> float:
        """The arrival time of the first command after t labelled one of frames."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            for arrived, frame, _, _ in list(self.arrivals):
                if arrived > t and frame in frames:
                    return arrived
            time.sleep(0.001)
        raise RuntimeError(f'no {"/".join(frames) or "answer"} command from the controller')

    def stop(self) -> None:
        """End the feeding, the operator node and the process."""
        self._stop.set()
        self._feeder.join(timeout=5)
        self._spinner.stop()
        self.node.destroy_node()
        self.process.terminate()
        try:
            self.process.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.process.kill()
            self.process.wait()


def _percentiles(latencies: List[float]) -> dict:
    latencies = sorted(latencies)
    return {'latency_p50_s': latencies[len(latencies) // 2],
            'latency_p99_s': latencies[int(0.99 * len(latencies))],
            'latency_max_s': latencies[-1]}


def estop_latency(domain_id: int, stops: int, period_s: float = 0.01,
                  publisher: str = 'uwr_estop', controller_parameters=()) -> dict:
    """Stop published -> first disarmed zero command, for stops activations of a controller
    process fed states and references every period_s; its percentiles and maximum [s], and
    the non-zero commands that arrived after a stop's first zero (there must be none)."""
    from std_msgs.msg import Bool

    from uwr_msgs_json import contract
    from uwr_msgs_json.ros.lifecycle import LifecycleError
    fed = FedController(domain_id, period_s, controller_parameters, publisher)
    latencies = []
    after_zero = 0  # non-zero commands that arrived after a stop's first zero
    try:
        fed.bring_up()
        for _ in range(stops):
            for _attempt in range(100):  # the release (a topic) may trail the activation
                try:
                    fed.lifecycle.change('uwr_controller_node', 'activate')
                    break
                except LifecycleError:
                    time.sleep(0.02)
            else:
                raise RuntimeError('uwr_controller_node refused activate for 2 s after the '
                                   'e-stop was released')
            fed.first_after(time.perf_counter(), ('',))
            time.sleep(5 * period_s)
            stopped = time.perf_counter()
            fed.estop.publish(Bool(data=True))
            zero = fed.first_after(stopped, (contract.DISARMED_FRAME_ID,))
            latencies.append(zero - stopped)
            time.sleep(5 * period_s)  # what comes after the zero, before the release
            after_zero += sum(1 for arrived, frame, omega, _ in list(fed.arrivals)
                              if arrived > zero and (frame == '' or omega != 0.0))
            fed.estop.publish(Bool(data=False))
            del fed.arrivals[:]
    finally:
        fed.stop()
    return {'stops': len(latencies), 'control_period_s': period_s, 'publisher': publisher,
            'controller': ' '.join(controller_parameters) or 'rnpc',
            **_percentiles(latencies), 'non_zero_after_stop': after_zero}


def watchdog_latency(domain_id: int, trips: int, period_s: float = 0.01,
                     between=lambda: None) -> dict:
    """States stop coming -> the first watchdog zero at a subscriber, timed from the arrival
    of the last answer (the controller's own last answer time, plus the way), both on the
    middleware's receive stamps (a stall of this process's executor is not the controller's
    lateness), for trips
    pauses of the feeding of an active controller process; the controller's state_timeout
    and watchdog period, the latencies' percentiles and maximum [s], and the non-zero
    commands that arrived after a trip's first zero (there must be none). between() runs
    before each trip (a baseline taken in the same moments)."""
    from uwr_control.control_loop import DEFAULT_STATE_TIMEOUT
    from uwr_msgs_json import contract
    fed = FedController(domain_id, period_s)
    latencies = []
    after_zero = 0
    try:
        fed.bring_up()
        fed.lifecycle.change('uwr_controller_node', 'activate')
        for _ in range(trips):
            between()
            fed.feeding.set()
            fed.first_after(time.perf_counter(), ('',))
            time.sleep(10 * period_s)
            fed.feeding.clear()
            paused = time.perf_counter()
            zero = fed.first_after(paused, (contract.WATCHDOG_FRAME_ID,))
            arrivals = list(fed.arrivals)
            zero_ns = next(received for arrived, frame, _, received in arrivals
                           if arrived == zero and frame == contract.WATCHDOG_FRAME_ID)
            last_answer_ns = max(received for arrived, frame, _, received in arrivals
                                 if frame == '' and arrived < zero)
            latencies.append((zero_ns - last_answer_ns) * 1e-9)
            time.sleep(5 * period_s)
            after_zero += sum(1 for arrived, frame, omega, _ in list(fed.arrivals)
                              if arrived > zero and (frame == '' or omega != 0.0))
            del fed.arrivals[:]
    finally:
        fed.stop()
    return {'trips': len(latencies), 'state_timeout_s': DEFAULT_STATE_TIMEOUT,
            'watchdog_period_s': period_s, **_percentiles(latencies),
            'latencies_s': latencies, 'non_zero_after_trip': after_zero}


def estop_rows(figures: dict) -> List[str]:
    """The e-stop latency rows, one per publisher (and the heaviest NMPC): the worst stop
    against one control period plus the ping-pong p99, and no non-zero command after a
    stop's first zero."""
    ping = figures['ping_pong']
    rows = []
    for stop in figures['estop_cases']:
        allowance = stop['control_period_s'] + ping['rtt_p99_s']
        rows.append(markdown_row(
            f'e-stop: {stop["publisher"]} true → first zero command ({stop["stops"]} stops, '
            f'100 Hz loop, {stop["controller"]})',
            f'p50 {stop["latency_p50_s"] * 1e3:.2f} / max {stop["latency_max_s"] * 1e3:.2f} '
            f'ms, {stop["non_zero_after_stop"]} non-zero after',
            f'period {stop["control_period_s"] * 1e3:.0f} ms + ping-pong p99 '
            f'{ping["rtt_p99_s"] * 1e3:.2f} ms', stop['latency_max_s'] / allowance, '{:.2f}×',
            '≤ period + ping-pong p99, 0 after',
            stop['latency_max_s'] <= allowance and not stop['non_zero_after_stop']))
    return rows


def watchdog_rows(figures: dict) -> List[str]:
    """The watchdog row: the worst trip against state_timeout plus one watchdog period plus
    the worst round trip of the ping-pong paced at 100 Hz between the trips (both sides idle
    before each, as the controller is before its zero; worst against worst: the check's phase
    takes up the whole period in the worst trip), and no non-zero command after a trip's
    first zero."""
    trip = figures['watchdog']
    ping = trip['ping_pong_100hz']
    allowance = trip['state_timeout_s'] + trip['watchdog_period_s'] + ping['rtt_max_s']
    return [markdown_row(
        f'watchdog: states stop → first zero command ({trip["trips"]} trips, 100 Hz loop)',
        f'p50 {trip["latency_p50_s"] * 1e3:.1f} / max {trip["latency_max_s"] * 1e3:.1f} ms, '
        f'{trip["non_zero_after_trip"]} non-zero after',
        f'state_timeout {trip["state_timeout_s"] * 1e3:.0f} ms + period '
        f'{trip["watchdog_period_s"] * 1e3:.0f} ms + paced ping-pong max '
        f'{ping["rtt_max_s"] * 1e3:.2f} ms', trip['latency_max_s'] / allowance,
        '{:.2f}×', '≤ timeout + period + paced ping-pong max, 0 after',
        trip['latency_max_s'] <= allowance and not trip['non_zero_after_trip'])]


@contextlib.contextmanager
def scheduling(priority: int):
    """This process (and what it starts meanwhile) under SCHED_FIFO at priority; 0: as is."""
    if not priority:
        yield
        return
    from uwr_msgs_json.ros.scheduling import use_fifo_scheduling
    try:
        use_fifo_scheduling(priority)
        yield
    finally:
        for tid in os.listdir('/proc/self/task'):
            os.sched_setscheduler(int(tid), os.SCHED_OTHER, os.sched_param(0))


def fifo_refusal() -> Optional[str]:
    """Why SCHED_FIFO is not permitted here, or None when it is."""
    try:
        with scheduling(1):
            return None
    except PermissionError as error:
        return str(error)


def realtime(quick: bool, domain_id: int, priority: int) -> dict:
    """Ping-pong baselines and the realtime loops at 100 Hz and 1 kHz, all under the same
    scheduling (priority 0: normal; else SCHED_FIFO for the loop nodes and both pingers)."""
    with scheduling(priority):
        base = ping_pong(domain_id, 300 if quick else 10_000)  # p99: the 100th worst
        paced = ping_pong(domain_id, 100 if quick else 6000, period_s=0.01)  # 60 s as at_100
    at_100 = closed_loop(domain_id + 2, 'realtime', 3.0 if quick else 60.0, 0.01, priority)
    try:
        at_1k = closed_loop(domain_id + 3, 'realtime', 2.0 if quick else 20.0, 0.001, priority)
    except RuntimeError as error:  # the 1 kHz loop can overload the machine: say so
        at_1k = {'failed': str(error)}
    return {
        'ping_pong': base, 'ping_pong_100hz': paced,
        'realtime_100hz': at_100 | {'p99_ratio_to_ping_pong':
                                    at_100['latency_p99_s'] / base['rtt_p99_s'],
                                    'p99_ratio_to_paced_ping_pong':
                                    at_100['latency_p99_s'] / paced['rtt_p99_s']},
        'realtime_1khz': at_1k if 'failed' in at_1k else at_1k | {
            'p99_ratio_to_ping_pong': at_1k['latency_p99_s'] / base['rtt_p99_s']},
    }


def measure(quick: bool, domain_id: int, priority: int) -> dict:
    """Every figure, with its in-run baseline and ratio: normal scheduling, then SCHED_FIFO."""
    normal = realtime(quick, domain_id, 0)
    lockstep = closed_loop(domain_id + 1, 'lockstep', 1.0 if quick else 20.0, 0.01)
    cases = [estop_latency(domain_id + 1, (20 if index == 0 else 10) if quick else 200,
                           publisher=publisher)
             for index, publisher in enumerate(ESTOP_PUBLISHERS)]
    cases.append(estop_latency(domain_id + 1, 5 if quick else 20, publisher='ros2_topic_pub',
                               controller_parameters=HEAVIEST_NMPC))
    watchdog_rtts: List[float] = []
    with PingPong(domain_id + 1) as pinger:  # paced at 100 Hz, between the trips
        watchdog = watchdog_latency(domain_id + 1, 5 if quick else 50, between=lambda: (
            watchdog_rtts.extend(pinger.round_trips(20 if quick else 120, period_s=0.01))))
    watchdog['ping_pong_100hz'] = rtt_figures(watchdog_rtts, 0.01)
    refusal = fifo_refusal()
    if quick:  # (the same loops with --realtime-priority: bench_foxglove --quick runs those)
        fifo = {'priority': priority, 'skipped': 'not in the quick version'}
    elif refusal:
        fifo = {'priority': priority, 'not_permitted': refusal}
    else:
        fifo = {'priority': priority} | realtime(quick, domain_id, priority)
    return normal | {
        'machine': f'{platform.machine()} {os.cpu_count()} cores, '
                   f'{platform.python_implementation()} {platform.python_version()}',
        'lockstep': lockstep | {'ratio_to_ping_pong': lockstep['steps_per_s']
                                / normal['ping_pong']['round_trips_per_s']},
        'estop': cases[0], 'estop_cases': cases, 'watchdog': watchdog, 'fifo': fifo,
        'quick': quick,
    }


def markdown_row(figure: str, value: str, baseline: str, ratio: Optional[float],
                 ratio_text: str, target: str, met: Optional[bool]) -> str:
    """One row of the figure | value | baseline | ratio | target | met tables."""
    shown = '' if ratio is None else ratio_text.format(ratio)
    verdict = '' if met is None else ('yes' if met else 'no')
    return f'| {figure} | {value} | {baseline} | {shown} | {target} | {verdict} |'


def realtime_rows(figures: dict, scheduling: str) -> List[str]:
    """The rows of one realtime set of bench_ros (its loops next to its own ping-pongs)."""
    ping, paced = figures['ping_pong'], figures['ping_pong_100hz']
    rt100, rt1k = figures['realtime_100hz'], figures['realtime_1khz']
    rows = [
        markdown_row(f'ROS realtime 100 Hz ({scheduling}): state→command p50 / p99',
             f'{rt100["latency_p50_s"] * 1e3:.2f} / {rt100["latency_p99_s"] * 1e3:.2f} ms',
             f'ping-pong RTT p99 {ping["rtt_p99_s"] * 1e3:.2f} ms',
             rt100['latency_p99_s'] / ping['rtt_p99_s'], 'p99 {:.2f}×', '≤ 1.5×',
             rt100['latency_p99_s'] <= 1.5 * ping['rtt_p99_s']),
        markdown_row(f'ROS realtime 100 Hz ({scheduling}): the same p99 next to a ping-pong '
                     f'paced at 100 Hz', f'{rt100["latency_p99_s"] * 1e3:.2f} ms',
                     f'paced RTT p99 {paced["rtt_p99_s"] * 1e3:.2f} ms',
                     rt100['latency_p99_s'] / paced['rtt_p99_s'], 'p99 {:.2f}×', '', None),
        markdown_row(f'ROS realtime 100 Hz ({scheduling}): missed commands',
             f'{rt100.get("missed_commands", 0):.0f} of {rt100["states"]:.0f}',
             f'ping-pong paced at 100 Hz: {paced["missed_deadlines"]} of '
             f'{paced["round_trips"]} over 10 ms', None, '', '0',
             rt100.get('missed_commands', 0) == 0),
    ]
    if 'failed' in rt1k:
        rows.append(markdown_row(f'ROS realtime 1 kHz ({scheduling})', f'failed: {rt1k["failed"]}',
                         '', None, '', '≤ 1.5×', False))
    else:
        rows.append(markdown_row(f'ROS realtime 1 kHz ({scheduling}): state→command p50 / p99',
                         f'{rt1k["latency_p50_s"] * 1e3:.2f} / '
                         f'{rt1k["latency_p99_s"] * 1e3:.2f} ms',
                         f'ping-pong RTT p99 {ping["rtt_p99_s"] * 1e3:.2f} ms',
                         rt1k['latency_p99_s'] / ping['rtt_p99_s'], 'p99 {:.2f}×', '≤ 1.5×',
                         rt1k['latency_p99_s'] <= 1.5 * ping['rtt_p99_s']))
    return rows


def both_realtime_sets(figures: dict) -> List[str]:
    """The rows of the normal-scheduling set, then of the SCHED_FIFO set (or why not)."""
    rows = realtime_rows(figures, 'normal scheduling')
    fifo = figures['fifo']
    for reason, said in (('not_permitted', 'not permitted'), ('skipped', 'skipped')):
        if reason in fifo:
            return rows + [markdown_row(f'ROS realtime, SCHED_FIFO {fifo["priority"]}',
                                        f'{said}: {fifo[reason]}', '', None, '', '', None)]
    return rows + realtime_rows(fifo, f'SCHED_FIFO {fifo["priority"]}')


def table_text(figures: dict) -> str:
    """The figures of this benchmark as a markdown table."""
    base, lock = figures['ping_pong'], figures['lockstep']
    return '\n'.join([
        f'machine: {figures["machine"]}',
        '| figure | value | in-run baseline | ratio | target | met |',
        '|---|---:|---:|---:|---:|:---:|',
        markdown_row('ROS lockstep control steps/s (3 node processes)',
                     f'{lock["steps_per_s"]:.0f}',
                     f'ping-pong {base["round_trips_per_s"]:.0f} round trips/s',
                     lock['ratio_to_ping_pong'], '{:.2f}', '≥ 0.5',
                     lock['ratio_to_ping_pong'] >= 0.5),
        *both_realtime_sets(figures), *estop_rows(figures), *watchdog_rows(figures)])


def main() -> None:
    """Print the figures as a markdown table (or JSON)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--quick', action='store_true', help='short runs (CI)')
    parser.add_argument('--json', action='store_true', help='print JSON')
    parser.add_argument('--domain-id', type=int, default=60, help='first of 4 domain ids')
    parser.add_argument('--priority', type=int, default=50, choices=range(1, 100),
                        metavar='1-99', help='SCHED_FIFO priority of the second realtime set')
    parser.add_argument('--pong', action='store_true', help=argparse.SUPPRESS)
    args = parser.parse_args()
    from uwr_msgs_json.ros.environment import discovery_environment
    os.environ.update(discovery_environment(os.environ))
    if args.pong:
        pong(args.domain_id)
        return
    code = 0
    try:
        figures = measure(args.quick, args.domain_id, args.priority)
        print(json.dumps(figures, indent=2, sort_keys=True) if args.json
              else table_text(figures))
    except Exception:  # noqa: BLE001 (said, then the same exit as below)
        traceback.print_exc()
        code = 1
    # The ping's participant is left to the process's end, as the nodes leave theirs
    # (deleting one as a peer's goes away is the Fast DDS 2.14 deadlock).
    from uwr_msgs_json.ros.middleware import end_process_keeping_participant
    end_process_keeping_participant(code)

if __name__ == '__main__':
    main()
