"""Faults over real DDS: time going back, a lost trajectory, nodes killed and restarted,
signals at random moments. (Part of the reliability suite of issue 6.)"""

import json
import linecache
import math
import os
from pathlib import Path
import random
import re
import signal
import subprocess
import sys
import time
from typing import Tuple
from xml.etree import ElementTree

from conftest import REPO, console_script, wait_for
import numpy as np
import pytest
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from ros_helpers import (
    LoopProbe,
    SpinningExecutor,
    armed,
    bring_up,
    interrupt,
    next_domain_id,
    stop_processes,
)
from rosgraph_msgs.msg import Clock
from test_ros_safety import Injector

from uwr_bag.decode import decode_columns
from uwr_bag.reader import BagReader
from uwr_control.nodes.controller_node import ControllerNode
from uwr_control.trajectory import CosinePath
from uwr_msgs_json import contract
from uwr_msgs_json.parameters import INPUT_LIMIT
from uwr_msgs_json.ros.lifecycle import LifecycleClient, LifecycleError
from uwr_msgs_json.ros.messages import encode_clock, encode_reference, encode_state
from uwr_msgs_json.ros.qos import qos_profile
from uwr_msgs_json.station import create_key_file
from uwr_sim.nodes.fault_relay_node import PRE_FAULT_SUFFIX

pytestmark = [pytest.mark.ros, pytest.mark.reliability]
PERIOD_NS = 10_000_000


class ClockInjector(Injector):
    """The Injector, plus /clock."""

    def __init__(self, context) -> None:
        """Add a /clock publisher."""
        super().__init__(context)
        self.clock = self.create_publisher(Clock, contract.CLOCK.name,
                                           qos_profile(contract.CLOCK))

    def step(self, stamp_ns: int, path: CosinePath, reference: bool = True) -> None:
        """Publish one lockstep step: clock, reference, state."""
        self.clock.publish(encode_clock(stamp_ns))
        if reference:
            self.reference.publish(encode_reference(stamp_ns, [0], [path.sample(
                stamp_ns * 1e-9)]))
        self.state.publish(encode_state(stamp_ns, 0.0, 0.0))


def _loop(ros, **parameters):
    control = armed(ControllerNode(context=ros.context, parameter_overrides=[
        Parameter('use_sim_time', value=True),
        *(Parameter(name, value=value) for name, value in parameters.items())]))
    injector = ClockInjector(ros.context)
    probe = LoopProbe(ros.context)
    executor = SingleThreadedExecutor(context=ros.context)
    for node in (control, injector, probe):
        executor.add_node(node)
    spinner = SpinningExecutor(executor)
    assert spinner.wait_for(lambda: injector.state.get_subscription_count() >= 2
                            and injector.clock.get_subscription_count() >= 1
                            and injector.reference.get_subscription_count() >= 1
                            and control.count_publishers(contract.COMMAND.name) >= 1
                            and probe._commands.get_publisher_count() >= 1, 10.0)
    return control, injector, probe, spinner, (control, injector, probe)


def _stop(spinner, nodes) -> None:
    spinner.stop()
    for node in nodes:
        node.destroy_node()


def test_time_going_back_resets_the_controller_without_a_burst(ros):
    control, injector, probe, spinner, nodes = _loop(ros)
    path = CosinePath()
    try:
        for k in range(1, 51):  # 0.5 s of sim time
            injector.step(k * PERIOD_NS, path)
            assert spinner.wait_for(lambda k=k: k * PERIOD_NS in probe.commands, 5.0)
        answered_before = control.counts['commands']
        for k in range(1, 21):  # the sim restarts: time is back near 0
            injector.step(k * PERIOD_NS + 1, path)
            assert spinner.wait_for(lambda k=k: k * PERIOD_NS + 1 in probe.commands, 5.0)
        time.sleep(0.2)
    finally:
        _stop(spinner, nodes)
    assert control.counts['clock_jumps_back'] == 1
    assert control.counts['out_of_order_states'] == 0  # none refused after the reset
    assert control.counts['commands'] - answered_before == 20  # one per state: no burst


def test_a_lost_trajectory_gives_zero_commands_then_control_resumes(ros):
    control, injector, probe, spinner, nodes = _loop(ros, state_timeout=0.2)
    path = CosinePath()
    k = 0
    try:
        def run(seconds: float, reference: bool) -> None:
            nonlocal k
            end = time.monotonic() + seconds
            while time.monotonic() < end:
                k += 1
                injector.step(k * PERIOD_NS, path, reference)
                time.sleep(0.01)
        run(0.5, True)
        assert not control.tripped
        lost_at = time.monotonic()
        run(0.6, False)  # states keep coming, references do not
        assert control.tripped and 'no reference' in control.trip_reason
        assert any(t > lost_at for t, _ in probe.watchdog_commands)
        # on the controller's own clock (the probe's would add any stall of the executor): it
        # tripped at its first check past state_timeout after its last answer
        check_before, tripped_at, last_answer = control.trip_checks[-1]
        assert check_before - last_answer <= 0.2 < tripped_at - last_answer
        back_from = k
        run(0.5, True)
        assert not control.tripped
        assert any(stamp > back_from * PERIOD_NS for stamp in probe.commands)
    finally:
        _stop(spinner, nodes)


def _fresh_participant_id(env: dict, folder, participant_id: int) -> dict:
    """env for a process restarted after a SIGKILL: the uwr profile (config/fastdds.xml,
    what every other node has) with a DDS participant id of its own.

    With the id of the killed process, Fast DDS 2.14 takes over its shared-memory port,
    finds it a zombie and re-creates it, while the survivors' writers keep the old segment:
    the restarted process matches but never receives (eProsima/Fast-DDS#5053; seen in CI
    as a restarted sim that got no command for 8 s).
    """
    namespace = 'http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles'
    ElementTree.register_namespace('', namespace)
    tree = ElementTree.parse(os.environ['FASTRTPS_DEFAULT_PROFILES_FILE'])
    rtps = tree.getroot().find(f'{{{namespace}}}participant/{{{namespace}}}rtps')
    own_id = ElementTree.Element(f'{{{namespace}}}participantID')
    own_id.text = str(participant_id)
    rtps.insert(0, own_id)
    profile = folder / f'participant_{participant_id}.xml'
    tree.write(profile, encoding='UTF-8', xml_declaration=True)
    return {**env, 'FASTRTPS_DEFAULT_PROFILES_FILE': str(profile)}


def _env(domain_id: int) -> dict:
    return {**os.environ, 'ROS_DOMAIN_ID': str(domain_id),
            'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST', 'PYTHONFAULTHANDLER': '1'}


def _waits_in_the_middleware(process, log_path) -> Tuple[bool, str]:
    """SIGABRT process (faulthandler writes every thread's stack into its log) and whether
    its main thread was inside rclpy (waiting on the middleware) rather than in our code or
    the standard library's waits; with the stacks, for the failure message."""
    process.send_signal(signal.SIGABRT)
    process.wait(timeout=10)
    return _main_thread_in_the_middleware(log_path)


def _main_thread_in_the_middleware(log_path) -> Tuple[bool, str]:
    """From the last faulthandler dump in log_path: whether the main thread was inside rclpy
    (or the spin call into its C++ executor), and the dump."""
    text = log_path.read_text(errors='replace')
    dump = text[text.rfind('Fatal Python error'):]
    blocks = re.split(r'\n(?=(?:Current thread|Thread) 0x)', dump)
    main = next((block for block in blocks if block.startswith('Current thread')), '')
    frames = re.findall(r'File "([^"]+)", line (\d+) in (\S+)', main)
    if not frames:
        return False, dump[-4000:]
    path, line, _ = frames[0]  # innermost: in rclpy, or a call into its C++ (the executor's
    # spin, a handle's take: the recorder's drain is bounded, so it is blocked in there)
    source = linecache.getline(path, int(line))
    inside = '/rclpy/' in path or 'spin_once(' in source or \
        re.search(r'\.handle\.\w+\(', source) is not None
    return inside, dump[-4000:]


class Commands(Node):
    """Commands as they arrive (when, zero or not, when published), every state's stamp, and
    the nodes' own reports."""

    def __init__(self, context) -> None:
        """Subscribe to the command, the state and /diagnostics."""
        super().__init__('reliability_probe', context=context)
        self.received = []
        self.states = []  # (arrival, stamp [ns]) of every state, in order
        self.reports = []  # (arrival, status name, values)
        from diagnostic_msgs.msg import DiagnosticArray
        from nav_msgs.msg import Odometry
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import JointState
        self.create_subscription(JointState, contract.COMMAND.name, self._take_command,
                                 qos_profile(contract.COMMAND, 'consumer'))
        self.create_subscription(  # all of them: the bag is compared with this
            Odometry, contract.STATE.name, lambda m: self.states.append(
                (time.monotonic(), m.header.stamp.sec * 10**9 + m.header.stamp.nanosec)),
            QoSProfile(depth=100_000, reliability=ReliabilityPolicy.RELIABLE))
        self.create_subscription(DiagnosticArray, contract.DIAGNOSTICS.name, lambda m: [
            self.reports.append((time.monotonic(), status.name,
                                 {pair.key: pair.value for pair in status.values}))
            for status in m.status], qos_profile(contract.DIAGNOSTICS, 'consumer'))

    def _take_command(self, message, info) -> None:
        # (arrival [s, monotonic], zero or not, publication [s, time.time()]: its DDS source
        # timestamp): under load this executor takes a command well after it was sent
        self.received.append((time.monotonic(), message.header.frame_id in
                              contract.ZERO_FRAME_IDS, info['source_timestamp'] * 1e-9))

    def answers_since(self, since: float) -> int:
        """Commands answering a state published after since [s, time.time()]: one sent
        before and still queued here is not counted (one run took two of a controller
        SIGKILLed before `since` after it: its restart seemed to answer unconfigured)."""
        return sum(1 for _, zero, published in self.received if published > since and not zero)

    def zeros_since(self, since: float) -> int:
        """Zero commands published after since [s, time.time()]."""
        return sum(1 for _, zero, published in self.received if published > since and zero)

    def newest_report(self, name: str) -> dict:
        """The values of the newest report of name."""
        return next(values for _, got, values in reversed(self.reports) if got == name)

    def reported_since(self, name: str, key: str, since: float) -> int:
        """The largest count `key` in the reports of `name` that arrived after since (-1)."""
        return max((int(values.get(key, 0)) for t, got, values in self.reports
                    if got == name and t > since), default=-1)


NODE_ARGUMENTS = {
    'uwr_sim_node': ['-p', 'mode:=realtime'],
    'uwr_trajectory_node': [],
    'uwr_controller_node': ['-p', 'state_timeout:=0.2'],
}
CHUNK_S = 1.0  # the recorder's chunk_duration: what a SIGKILL may lose
# A node restarted after a SIGKILL matches at once, but Fast DDS 2.14 may deliver nothing
# from a surviving writer to its readers for a while (measured: 1 to 26 s, always healing;
# a participant id of its own and a 2 s lease shorten neither): what a restarted node takes
# part in is waited for, as its own report says it, up to this long.
REJOIN_S = 45.0


#: What a restarted node counts of what it receives (its own report, by node).
RECEIVED_BY = {'uwr_sim_node': ('uwr_sim_node: plant', 'commands'),
               'uwr_controller_node': ('uwr_controller_node: control', 'states_received')}


#: The controller's count of states it dropped as older than its state_timeout.
STALE_STATES = ('uwr_controller_node: control', 'stale_states')


def _skip_on_a_stalled_host(probe, processes, victim: str, since: float, stale_before: int,
                            logs: Path) -> None:
    """Skip when the loop ran again but the host delivered its states too late to answer:
    the controller's own count of states older than state_timeout (0.2 s) rose by 50 or
    more since the restart (one run under 30-57 % steal: states 0.3-1.6 s old), and it was
    waiting on the middleware when aborted (its stacks in its log), not busy in our code."""
    dropped = probe.reported_since(*STALE_STATES, since) - stale_before
    if dropped >= 50:
        inside, stacks = _waits_in_the_middleware(processes['uwr_controller_node'],
                                                  logs / 'uwr_controller_node.log')
        if not inside:
            raise AssertionError(f'the controller dropped {dropped} states as stale while '
                                 f'busy in our code:\n{stacks}')
        pytest.skip(f'the host stalled the realtime loop: after {victim} restarted the '
                    f'controller dropped {dropped} states as older than state_timeout')


def _skip_on_a_fast_dds_limitation(probe, processes, victim: str, since: float,
                                   logs: Path) -> None:
    """Skip on the exact symptom of one of the two Fast DDS 2.14 limitations
    docs/reliability.md describes, not faults of ours; anything else is left to fail.

    The restart stall: the restarted victim is up and reporting yet received nothing from
    surviving writers (measured 1-26 s, once over 45 s). The shared-memory wedge: a survivor
    fell silent after the kill (no report for 5 s; the nodes report every second) and stays
    deaf to SIGINT (spinning on the killed peer's port mutex); it is aborted here (its stacks
    in its log in logs) and skipped only when its main thread was inside rclpy: a node of ours
    hung in its own code fails the test with its stacks.
    """
    now = time.monotonic()
    silent = [name for name, process in processes.items()
              if name != victim and process.poll() is None
              and max((t for t, got, _ in probe.reports
                       if got == contract.DIAGNOSTIC_NAMES[name]), default=now) < now - 5.0]
    for name in silent:
        processes[name].send_signal(signal.SIGINT)
    wedged = [name for name in silent if not wait_for(lambda n=name: processes[n].poll()
                                                       is not None, 10.0)]
    for name in wedged:  # where is it? only the middleware's wedge is skipped
        inside, stacks = _waits_in_the_middleware(processes[name], logs / f'{name}.log')
        if not inside:
            raise AssertionError(f'{name} fell silent and ignored SIGINT in our code, not in '
                                 f'the middleware:\n{stacks}')
    if wedged:
        pytest.skip(f'{", ".join(wedged)} fell silent after {victim} was SIGKILLed and ignored '
                    'SIGINT: the Fast DDS 2.14 shared-memory wedge docs/reliability.md '
                    'describes')
    if victim in RECEIVED_BY and probe.reported_since(*RECEIVED_BY[victim], since) == 0:
        pytest.skip(f'{victim} restarted and reporting, but Fast DDS 2.14 delivered it nothing '
                    f'for {REJOIN_S:.0f} s (the restart stall docs/reliability.md describes)')


def test_a_hung_process_is_told_from_one_waiting_on_the_middleware(ros, tmp_path):
    """What the skips above rest on: a node idle in rclpy's wait is inside the middleware;
    a process spinning in a module of its own is not (the stacks faulthandler writes)."""
    env = _env(ros.domain_id)
    node_log = tmp_path / 'node.log'
    with open(node_log, 'w') as log:
        node = subprocess.Popen([console_script('uwr_trajectory_node')], env=env, stdout=log,
                                stderr=subprocess.STDOUT)
    hung_log = tmp_path / 'hung.log'
    with open(hung_log, 'w') as log:
        hung = subprocess.Popen([sys.executable, '-c', 'import time\nexec(compile("while True:'
                                 '\\n    time.sleep(0.01)", "uwr_hung_callback.py", "exec"))'],
                                env=env, stdout=log, stderr=subprocess.STDOUT)
    try:
        time.sleep(3)  # started and spinning
        inside, stacks = _waits_in_the_middleware(node, node_log)
        assert inside, stacks
        time.sleep(0.5)
        inside, stacks = _waits_in_the_middleware(hung, hung_log)
        assert not inside and 'uwr_hung_callback.py' in stacks, stacks
    finally:
        for process in (node, hung):
            if process.poll() is None:
                process.kill()
                process.wait()


@pytest.mark.slow
def test_each_node_killed_and_restarted_the_loop_resumes(ros, tmp_path):
    env = _env(ros.domain_id)
    bags = iter(range(100))
    restarts = iter(range(10, 30))  # ids no process of the test had, within discovery reach

    def start(name, restarted=False):
        arguments = list(NODE_ARGUMENTS.get(name, []))
        if name == 'uwr_recorder':
            arguments += ['-p', f'output:={tmp_path / f"bag{next(bags)}"}', '-p',
                          f'chunk_duration:={CHUNK_S}']
        log = open(tmp_path / f'{name}.log', 'a')
        return subprocess.Popen([console_script(name), '--ros-args', *arguments],
                                env=_fresh_participant_id(env, tmp_path, next(restarts))
                                if restarted else env,
                                stdout=log, stderr=subprocess.STDOUT)

    names = ['uwr_recorder', 'uwr_sim_node', 'uwr_trajectory_node', 'uwr_controller_node']
    processes = {name: start(name) for name in names}
    rejoined = {}
    probe = Commands(ros.context)
    lifecycle = LifecycleClient(probe, ['uwr_controller_node'])
    executor = SingleThreadedExecutor(context=ros.context)
    executor.add_node(probe)
    spinner = SpinningExecutor(executor)
    safe_after = {}
    recorder_killed = None
    commands_at_sim = 'uwr_sim_node: plant', 'commands'
    controller_trips = 'uwr_controller_node: control', 'trips'
    sim_started = 0.0
    try:
        bring_up(lifecycle, 'uwr_controller_node')
        assert spinner.wait_for(lambda: probe.answers_since(0) > 100, 30), 'no loop'
        assert spinner.wait_for(lambda: probe.reported_since(*commands_at_sim, 0) > 0, 10)
        for victim in names:
            if victim == 'uwr_recorder':  # it wrote (its own word), and a chunk closed since
                assert spinner.wait_for(lambda: probe.reported_since(
                    'uwr_recorder: bag', 'messages_written', 0) > 0, 30), 'nothing recorded'
                time.sleep(CHUNK_S + 0.3)
            # the controller's trips so far, taken before the kill: its next report can come
            # before its first zeros are seen (2 runs in 6 here: the controller's report and
            # its zeros both ~0.8 s late after the sim's SIGKILL, so the zeros were seen just
            # after the report with the new trip, and a count taken then was already it)
            trips = probe.reported_since(*controller_trips, 0)
            if victim == 'uwr_controller_node':
                # killed while it answers states: the sim's fail-safe zeroes a held non-zero
                # command only (one run killed it 0.8 s into watchdog zeros: the restarted
                # trajectory's references had stopped again)
                assert spinner.wait_for(lambda: bool(probe.received) and not probe.received[-1][1]
                                        and time.time() - probe.received[-1][2] < 0.02,
                                        REJOIN_S), 'the controller is not controlling'
            processes[victim].send_signal(signal.SIGKILL)
            killed, killed_at = time.monotonic(), time.time()
            processes[victim].wait(timeout=10)
            if victim == 'uwr_recorder':
                recorder_killed = killed
            others = [n for n in names if n != victim]
            if victim in ('uwr_sim_node', 'uwr_trajectory_node'):
                # the controller goes to zero: at its first watchdog check past state_timeout
                # (0.2 s) since it last answered a state, as its own report says
                if not spinner.wait_for(lambda k=killed_at: probe.zeros_since(k) > 0, 5):
                    # (a run under 30-57 % steal: no zero, nor a controller log line, after
                    # the sim's SIGKILL; the wedge looks like that)
                    _skip_on_a_fast_dds_limitation(probe, processes, victim, killed, tmp_path)
                    raise AssertionError(f'{victim}: no zero command within 5 s of its kill')
                first = next(t for t, zero, published in probe.received
                             if published > killed_at and zero)
                safe_after[victim] = first - killed  # docs/reliability.md's figure
                assert spinner.wait_for(lambda k=killed, n=trips: probe.reported_since(
                    *controller_trips, k) > n, 5), (victim, trips, [
                        (round(t - killed, 3), values.get('trips'))
                        for t, got, values in probe.reports if got == controller_trips[0]][-8:])
                values = probe.newest_report('uwr_controller_node: control')
                assert (float(values['last_trip_check_before_s']) <= 0.2
                        < float(values['last_trip_after_s'])), (victim, values)
            if victim == 'uwr_controller_node':  # the sim's own fail-safe zeroes the thrust
                sim_log = tmp_path / 'uwr_sim_node.log'
                assert spinner.wait_for(
                    lambda path=sim_log: 'thrust command 0' in path.read_text(), 5)
            assert all(processes[n].poll() is None for n in others), victim
            # (a restarted controller counts from 0)
            stale_before = (0 if victim == 'uwr_controller_node' else
                            max(0, probe.reported_since(*STALE_STATES, 0)))
            processes[victim] = start(victim, restarted=True)
            back, back_at = time.monotonic(), time.time()
            if victim == 'uwr_sim_node':
                sim_started = back
            if victim == 'uwr_controller_node':  # back unconfigured: never armed by itself
                try:
                    assert lifecycle.wait_for_services(victim, REJOIN_S)
                    assert lifecycle.state(victim, REJOIN_S) == 'unconfigured'
                    assert probe.answers_since(back_at) == 0
                    bring_up(lifecycle, victim, timeout=REJOIN_S)
                except (AssertionError, LifecycleError):
                    _skip_on_a_fast_dds_limitation(probe, processes, victim, back, tmp_path)
                    raise
            # the loop resumes: commands answer states, and reach the plant again
            if not spinner.wait_for(lambda b=back_at: probe.answers_since(b) > 50, REJOIN_S):
                _skip_on_a_fast_dds_limitation(probe, processes, victim, back, tmp_path)
                _skip_on_a_stalled_host(probe, processes, victim, back, stale_before, tmp_path)
                raise AssertionError(f'{victim}: the loop did not resume')
            applied = max(0, probe.reported_since(*commands_at_sim, sim_started))  # so far
            if not spinner.wait_for(lambda b=back, n=applied: probe.reported_since(
                    *commands_at_sim, b) > n, REJOIN_S):
                _skip_on_a_fast_dds_limitation(probe, processes, victim, back, tmp_path)
                raise AssertionError(f'{victim}: no command reaches the plant')
            rejoined[victim] = round(time.monotonic() - back, 2)
    finally:
        spinner.stop()
        probe.destroy_node()
        codes = stop_processes(processes, 20)
    print(f'time to a safe command after a kill: {safe_after}; back in the loop after a '
          f'restart: {rejoined}; lifecycle calls asked '
          f'again: {lifecycle.retries}')
    # a node still running 20 s after SIGINT was aborted (its stacks in its log), then killed:
    # the shared-memory wedge of the Fast DDS 2.14 when its main thread was inside rclpy (seen
    # once in a publish of the recorder's report), a fault of ours anywhere else
    wedged = [name for name, code in codes.items() if str(code).startswith('killed')]
    for name in wedged:
        inside, stacks = _main_thread_in_the_middleware(tmp_path / f'{name}.log')
        assert inside, f'{name} did not stop on SIGINT, in our code:\n{stacks}'
    if wedged:
        pytest.skip(f'{", ".join(wedged)} hung in the middleware at the end (the Fast DDS 2.14 '
                    'shared-memory wedge docs/reliability.md describes)')
    assert codes == {name: 0 for name in names}
    recordings = sorted(tmp_path.glob('bag*'))
    assert len(recordings) == 2  # the killed recorder's bag and the restarted one's
    killed_bag = BagReader(str(recordings[0]))
    assert not killed_bag.complete
    kept = [m.data for m in killed_bag.messages([contract.STATE.name])]
    header = decode_columns(contract.STATE.type_name, kept, ['header'])
    stamps = list(header['header.stamp.sec'].astype(np.int64) * 10**9
                  + header['header.stamp.nanosec'])
    assert stamps, 'the killed recorder kept nothing'
    seen = [stamp for _, stamp in probe.states]
    both = [stamp for stamp in stamps if stamp >= seen[0]]  # (the recorder may match first)
    first = seen.index(both[0])
    assert seen[first:first + len(both)] == both  # every state in between: no gap
    due = [stamp for t, stamp in probe.states
           if t < recorder_killed - CHUNK_S - 0.3 and stamp >= both[0]]
    assert len(both) >= len(due) > 0  # all but the open chunk
    assert BagReader(str(recordings[1])).scan().problems == []
    for name in names:
        assert 'Traceback' not in (tmp_path / f'{name}.log').read_text(), name


@pytest.mark.slow
@pytest.mark.parametrize('signum', [signal.SIGINT, signal.SIGTERM])
def test_signals_at_random_moments_stop_the_launcher_cleanly(tmp_path, signum):
    rng = random.Random(signum)
    for attempt in range(3):
        out = tmp_path / f'run{attempt}'
        process = subprocess.Popen(
            [console_script('uwr_closed_loop'), '--out', str(out), '--quiet', '--no-plot',
             '--duration', '60', '--domain-id', str(next_domain_id())], env=_env(0),
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        # from the moment its entry point took the signals (only the interpreter's own
        # start-up is before): while importing, starting the nodes, running
        assert wait_for(lambda p=process: _handles_sigterm(p.pid), 30)
        time.sleep(rng.uniform(0.0, 5.0))
        process.send_signal(signum)
        stdout, stderr = process.communicate(timeout=60)
        assert process.returncode == 0, stderr
        assert 'Traceback' not in stderr and 'interrupted' in stderr, stderr
        if stdout:  # steps were answered: their metrics, and a run flagged as cut short
            assert json.loads(stdout)['steps'] > 0, stdout
            assert 'uwr_closed_loop: warning: incomplete run: ' in stderr, stderr
        logs = out / 'logs'
        for log in (logs.iterdir() if logs.exists() else ()):  # none if no node had started
            assert 'Traceback' not in log.read_text(), log
        bags = list(out.glob('bag-*'))
        if bags:  # the recorder had started: its bag is closed
            assert (bags[0] / 'metadata.yaml').exists()
            assert BagReader(str(bags[0])).scan().problems == []


@pytest.mark.slow
def test_soak_short_version_loses_nothing_and_equals_offline(tmp_path):
    # RSS every 50 ms: a node lives through the whole run, and 2000 lockstep steps can take
    # well under 3 s (at 0.5 s, one CI run got 5 samples of a node or fewer)
    # RSS is sampled from a tenth of the steps on (before: imports and matching), but 2000
    # steps are all warm-up still (each publisher's history of 5000 samples is filling:
    # +2-6 % here): the short version's bound is 20 %, the full soak's 5 %
    done = subprocess.run([sys.executable, os.path.join(REPO, 'benchmarks', 'soak.py'),
                           '--duration', '20', '--sample', '0.05', '--json', '--domain-id',
                           str(next_domain_id()), '--out', str(tmp_path / 'soak'),
                           '--growth-limit', '0.2'],
                          capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    figures = json.loads(done.stdout)
    assert figures['passed'] and figures['growth_limit'] == 0.2
    assert all(growth < 0.2 for growth in figures['rss_growth'].values()), figures['rss_growth']
    assert figures['out'] == str(tmp_path / 'soak') and figures['bag'].startswith(figures['out'])
    assert figures['metrics_equal_offline'] and figures['steps'] == 2000
    assert sum(figures['lost'].values()) == 0 and sum(figures['messages'].values()) > 12_000
    assert all(row['samples'] > 5 for row in figures['rss_mb'].values()), figures['rss_mb']
    # the block --write-docs puts in docs/reliability.md, from these figures
    sys.path.insert(0, os.path.join(REPO, 'benchmarks'))
    try:
        import soak
    finally:
        sys.path.pop(0)
    block = soak.docs_block(figures).splitlines()
    total = f'{sum(figures["messages"].values()):,}'.replace(',', ' ')
    head, table = ' '.join(block[:block.index('')]), block[block.index('') + 1:]
    assert f'**0 of {total} messages lost**' in head and '2 000 lockstep steps' in head
    assert [row.split(' | ')[0] for row in table[2:]] == [f'| {name}' for name in soak.NODES]


def _file_size_limit(limit: int):
    def apply() -> None:
        import resource
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # writes fail with EFBIG instead
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))
    return apply


def test_a_full_disk_is_reported_and_what_was_written_stays_readable(ros, tmp_path):
    bag = tmp_path / 'full'
    recorder = subprocess.Popen(
        [console_script('uwr_recorder'), '--ros-args', '-p', f'output:={bag}', '-p',
         'chunk_duration:=0.1', '-p', 'compression:=none'], env=_env(ros.domain_id),
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
        preexec_fn=_file_size_limit(200_000))
    node = Node('filler', context=ros.context)
    reports = []
    node.create_subscription(
        __import__('diagnostic_msgs.msg', fromlist=['DiagnosticArray']).DiagnosticArray,
        contract.DIAGNOSTICS.name, lambda m: reports.extend(
            s for s in m.status if s.name == 'uwr_recorder: bag'),
        qos_profile(contract.DIAGNOSTICS, 'consumer'))
    executor = SingleThreadedExecutor(context=ros.context)
    executor.add_node(node)
    spinner = SpinningExecutor(executor)
    try:
        publisher = node.create_publisher(type(encode_state(0, 0, 0)), contract.STATE.name,
                                          qos_profile(contract.STATE))
        assert spinner.wait_for(lambda: publisher.get_subscription_count() >= 1, 20)
        for index in range(3000):  # ~2 MB of states: ten times what the disk takes
            publisher.publish(encode_state(index * 1_000_000, 0.0, 0.0))
            time.sleep(0.0005)
        assert spinner.wait_for(lambda: any(s.level == b'\x02' for s in reports), 10)
    finally:
        recorder.send_signal(signal.SIGINT)
        output = recorder.communicate(timeout=30)[0]
        spinner.stop()
        node.destroy_node()
    assert recorder.returncode == 0 and 'Traceback' not in output
    # the limit is met by a write or by the timer's chunk flush, whichever comes first
    assert re.search(rf'(writing|flushing) {re.escape(str(bag))} failed: OSError: .*File too '
                     'large', output), output
    reader = BagReader(str(bag))
    kept = sum(1 for _ in reader.messages([contract.STATE.name]))
    assert 0 < kept < 3000 and reader.problems  # a readable prefix, and it says what is wrong


def test_the_bag_folder_removed_mid_run_is_reported(ros, tmp_path):
    import shutil
    bag = tmp_path / 'gone'
    log = tmp_path / 'recorder.log'
    with open(log, 'w') as stream:
        recorder = subprocess.Popen(
            [console_script('uwr_recorder'), '--ros-args', '-p', f'output:={bag}'],
            env=_env(ros.domain_id), stdout=stream, stderr=subprocess.STDOUT)
    removed = f'the bag folder {bag} was removed'
    try:
        assert wait_for(bag.exists, 20)
        time.sleep(1.0)
        shutil.rmtree(bag)
        assert wait_for(lambda: removed in log.read_text(), 20)  # its next flush says so
    finally:
        recorder.send_signal(signal.SIGINT)
        recorder.wait(timeout=30)
    assert recorder.returncode == 0 and 'Traceback' not in log.read_text()


class FaultProbe(Node):
    """The controller's own commands (before the command relay) and everyone's diagnostics."""

    def __init__(self, context) -> None:
        """Subscribe to <command>/pre_fault and /diagnostics."""
        super().__init__('reliability_fault_probe', context=context)
        from diagnostic_msgs.msg import DiagnosticArray
        from sensor_msgs.msg import JointState
        self.commands = []  # (stamp [ns], omega_ref, watchdog)
        self.diagnostics = {}
        self.reported_at = {}  # status name -> arrival of its newest report
        self.create_subscription(
            JointState, contract.COMMAND.name + PRE_FAULT_SUFFIX,
            lambda m: self.commands.append((m.header.stamp.sec * 10 ** 9 + m.header.stamp.nanosec,
                                            m.velocity[0],
                                            m.header.frame_id in contract.ZERO_FRAME_IDS)),
            qos_profile(contract.COMMAND, 'observer'))
        self.create_subscription(DiagnosticArray, contract.DIAGNOSTICS.name, self._on_diagnostics,
                                 qos_profile(contract.DIAGNOSTICS, 'observer'))

    def _on_diagnostics(self, message) -> None:
        for status in message.status:
            self.diagnostics[status.name] = {pair.key: pair.value for pair in status.values}
            self.reported_at[status.name] = time.monotonic()

    def count(self, status: str, key: str) -> int:
        """One counter of one node's latest diagnostics (0 if not reported)."""
        return int(self.diagnostics.get(status, {}).get(key, 0))

    def arrivals(self, spinner, since: float) -> dict:
        """Per faulted input of the controller: (what its relay sent, what it received), from
        reports made after since (the sources stopped then: nothing more comes)."""
        control = 'uwr_controller_node: control'
        pairs = {'state': 'states_received', 'reference': 'references_received'}
        names = [control, *(f'uwr_fault_relay: {topic}' for topic, short in FAULTED.items()
                            if short in pairs)]
        assert spinner.wait_for(lambda: all(self.reported_at.get(name, 0) > since
                                            for name in names), 10.0), self.reported_at
        return {short: (self.count(f'uwr_fault_relay: {topic}', 'sent'),
                        self.count(control, pairs[short]))
                for topic, short in FAULTED.items() if short in pairs}


FAULTED = {contract.STATE.name: 'state', contract.REFERENCE.name: 'reference',
           contract.COMMAND.name: 'command'}
#: The node each relay's output feeds.
CONSUMERS = {'state': 'uwr_controller_node', 'reference': 'uwr_controller_node',
             'command': 'uwr_sim_node'}
RATES = {'drop': 0.05, 'duplicate': 0.05, 'reorder': 0.05, 'delay': 0.05}
#: What each relay counts of what it did (its diagnostics).
FAULT_KINDS = ('dropped', 'duplicated', 'reordered', 'delayed', 'sent_late')


# realtime: the exact count needs the loop to keep up (the controller keeps its newest 10
# states); beside the parallel suite it once lagged 120 ms and lost 12 states
@pytest.mark.realtime
@pytest.mark.slow
def test_dropped_duplicated_reordered_delayed_messages_are_refused_and_counted(ros, tmp_path):
    """Relays on state, reference and command; the loop runs on, never acts on a late or
    repeated sample, never commands a non-finite or out-of-range value, and counts it all."""
    from rclpy.parameter_client import AsyncParameterClient
    env = _env(ros.domain_id)
    remap = {name: ['-r', f'{topic}:={topic}{PRE_FAULT_SUFFIX}'] for topic, name in (
        (contract.STATE.name, 'uwr_sim_node'), (contract.REFERENCE.name, 'uwr_trajectory_node'),
        (contract.COMMAND.name, 'uwr_controller_node'))}
    commands = {
        # each relays once its consumer listens: what it sends, that one receives or loses
        **{f'relay_{short}': ['uwr_fault_relay', '-r', f'__node:=uwr_fault_relay_{short}', '-p',
                              f'topic:={topic}', '-p', f'seed:={len(short)}', '-p',
                              f'consumer:={CONSUMERS[short]}']
           for topic, short in FAULTED.items()},
        **{name: [name, *NODE_ARGUMENTS[name], *remap[name]] for name in remap}}
    # the sim's commands come from the command relay now: it is the one command source
    commands['uwr_sim_node'] += ['-p', 'command_source:=uwr_fault_relay_command']
    processes = {}
    for name, (executable, *arguments) in commands.items():
        log = open(tmp_path / f'{name}.log', 'w')
        processes[name] = subprocess.Popen([console_script(executable), '--ros-args', *arguments],
                                           env=env, stdout=log, stderr=subprocess.STDOUT)
    probe = FaultProbe(ros.context)
    lifecycle = LifecycleClient(probe, ['uwr_controller_node'])
    clients = {short: AsyncParameterClient(probe, f'uwr_fault_relay_{short}')
               for short in FAULTED.values()}
    executor = SingleThreadedExecutor(context=ros.context)
    executor.add_node(probe)
    spinner = SpinningExecutor(executor)

    def set_rates(rates):
        futures = [client.set_parameters([Parameter(key, value=value)
                                          for key, value in rates.items()])
                   for client in clients.values()]
        assert spinner.wait_for(lambda: all(future.done() for future in futures), 10)
        assert all(result.successful for future in futures
                   for result in future.result().results)

    try:
        bring_up(lifecycle, 'uwr_controller_node')
        assert spinner.wait_for(lambda: len(probe.commands) > 100, 30), 'no loop'
        assert all(client.wait_for_services(5.0) for client in clients.values())
        set_rates({**RATES, 'delay_s': 0.1})
        # faults on until every relay reports each kind at least 10 times (their own counts:
        # a loop starved by the host sends fewer messages in a fixed time; seen with two
        # suites at once, 4 duplicated and 6 delayed states in 8 s)
        assert spinner.wait_for(lambda: all(
            probe.count(f'uwr_fault_relay: {topic}', kind) >= 10 for topic in FAULTED
            for kind in FAULT_KINDS), 120), {topic: probe.diagnostics.get(
                f'uwr_fault_relay: {topic}') for topic in FAULTED}
        set_rates({key: 0.0 for key in RATES})
        time.sleep(0.5)  # every held and delayed message is out
        for source in ('uwr_sim_node', 'uwr_trajectory_node'):  # then nothing more comes
            processes[source].send_signal(signal.SIGINT)
            processes[source].wait(timeout=20)
        # The controller keeps only its newest 10 states and 20 references: one that fell
        # behind under load loses the oldest unseen. What was sent and what it received,
        # as the relays' and its own reports say once both are final:
        arrived = probe.arrivals(spinner, since=time.monotonic() + 0.1)
    finally:
        codes = stop_processes(processes, 20)
        spinner.stop()
        probe.destroy_node()
    assert codes == {name: 0 for name in processes}
    for name in processes:
        assert 'Traceback' not in (tmp_path / f'{name}.log').read_text(), name

    relay = {short: probe.diagnostics[f'uwr_fault_relay: {topic}']
             for topic, short in FAULTED.items()}
    faults = {short: {key: int(value) for key, value in values.items()
                      if key in FAULT_KINDS}
              for short, values in relay.items()}
    assert all(set(counts) == set(FAULT_KINDS) for counts in faults.values()), faults
    print(f'faults injected: {faults}')
    for short, counts in faults.items():
        assert all(count >= 10 for count in counts.values()), (short, counts)
        # only a held message can go out behind a newer one; how many of them a newer one
        # overtook is the host's pacing (on a steady stream, all: test_faults.py; one run
        # under 30-57 % steal, 32 of 36 states): the consumers' counts below use it exactly
        assert counts['sent_late'] <= counts['reordered'] + counts['delayed']

    control = 'uwr_controller_node: control'
    print(f'sent and received by the controller: {arrived}')
    for short, duplicates, late in (('state', 'duplicate_states', 'out_of_order_states'),
                                    ('reference', 'duplicate_references', 'late_references')):
        sent, received = arrived[short]
        lost = sent - received
        assert lost >= 0, arrived
        counted = probe.count(control, duplicates), probe.count(control, late)
        injected = faults[short]['duplicated'], faults[short]['sent_late']
        if lost == 0:  # all it was sent it saw: every fault counted, exactly
            assert counted == injected, (short, counted, injected)
            continue
        # A message lost to a lag (the controller keeps the newest 10 states, 20 references)
        # hides at most one fault and may reorder two: 2 * lost are excused. Past half of
        # what was injected the check would hold next to nothing: the run fails instead.
        assert all(4 * lost <= i for i in injected), (short, lost, injected)
        assert all(i - 2 * lost <= c <= i for c, i in zip(counted, injected)), short
    # the sim applies only commands newer than the last: every late or repeated one it saw is
    # refused. It keeps the newest 10: it missed some only if it lagged >= 0.1 s, which its
    # own clock shows as a late tick; then those it missed were never there to refuse.
    sim = 'uwr_sim_node: plant'
    refused = probe.count(sim, 'out_of_order_commands') + probe.count(sim, 'duplicate_commands')
    faulted = sum(faults['command'][key] for key in ('duplicated', 'reordered', 'delayed'))
    late_periods = probe.count(sim, 'late_periods')
    print(f'commands refused by the sim: {refused} of {faulted} faulted; late ticks: '
          f'{probe.count(sim, "late_ticks")} ({late_periods} periods)')
    # a command a period: a lag can drop at most one a period it lasted, each hiding at most
    # one fault (no lag, no excuse: every fault refused)
    assert refused >= faulted - late_periods, (refused, faulted, late_periods)

    # the loop runs on: every state the controller took is answered, but those that waited
    # for a reference (a loaded run lost 408 of 1310 references: it keeps the newest 20).
    # How many states the sim got out is the machine's doing (one loaded run: 496 in 9 s
    # against ~900), so the measure is the controller's own count, not a number of answers
    took = probe.count(control, 'states_received') - sum(probe.count(control, key) for key in (
        'duplicate_states', 'out_of_order_states', 'stale_states', 'rejected_states',
        'states_while_disarmed'))
    answered, waited = probe.count(control, 'commands'), probe.count(
        control, 'waits_for_reference')
    print(f'states the controller took: {took}, answered: {answered}, waited: {waited}')
    assert took - waited <= answered <= took and took > 100
    answers = [(stamp, omega) for stamp, omega, watchdog in probe.commands if not watchdog]
    assert answers
    limit = math.sqrt(INPUT_LIMIT)
    assert all(math.isfinite(omega) and abs(omega) <= limit + 1e-9 for _, omega in answers)
    # a command answers the newest state only: its stamps never go back (a copy repeats one)
    assert all(later >= earlier for (earlier, _), (later, _) in zip(answers, answers[1:]))


def test_time_jumping_ahead_resets_the_controller_without_a_burst(ros):
    """A forward jump (a sim restarted later, a bag played from an offset): the gap resets
    the controller, old references span nothing new, one command per state, no watchdog."""
    # the test paces the steps (slower than state_timeout's 0.1 s of wall time): 2 s
    control, injector, probe, spinner, nodes = _loop(ros, state_timeout=2.0)
    path = CosinePath()
    jump_ns = 100 * 10 ** 9
    try:
        for k in range(1, 51):
            injector.step(k * PERIOD_NS, path)
            assert spinner.wait_for(lambda k=k: k * PERIOD_NS in probe.commands, 5.0)
        answered_before = control.counts['commands']
        zeros_before = control.counts['watchdog_commands']  # those before the first state
        for k in range(1, 21):
            injector.step(jump_ns + k * PERIOD_NS, path)
            assert spinner.wait_for(lambda k=k: jump_ns + k * PERIOD_NS in probe.commands, 5.0)
        time.sleep(0.2)
    finally:
        _stop(spinner, nodes)
    assert control.loop.gap_resets == 1  # integrators start afresh once
    assert control.counts['clock_jumps_back'] == 0 and control.counts['stale_states'] == 0
    assert control.counts['commands'] - answered_before == 20  # one per state: no burst
    assert control.counts['watchdog_commands'] == zeros_before and not control.tripped
    first = probe.commands[jump_ns + PERIOD_NS].omega_ref
    assert math.isfinite(first)


def _node_commands(tmp_path, attempt: int) -> dict:
    """Every node of the system, realtime, wired as in a run; the bridge's command is a
    function of the port the emulator picked (None: it never got to bind one)."""
    key = tmp_path / 'key'
    create_key_file(str(key))
    port_file = tmp_path / f'station{attempt}.port'
    return {
        'uwr_sim_node': ['--ros-args', '-p', 'mode:=realtime'],
        'uwr_trajectory_node': ['--ros-args'],
        'uwr_controller_node': ['--ros-args'],
        'uwr_recorder': ['--ros-args', '-p', f'output:={tmp_path / f"bag{attempt}"}',
                         '-p', 'chunk_size:=16384'],
        'uwr_fault_relay': ['--ros-args', '-p', 'topic:=/uwr/thruster/state', '-p',
                            'drop:=0.1'],
        'uwr_station_emulator': ['--key-file', str(key), '--port', '0', '--port-file',
                                 str(port_file), '--mode', 'realtime'],
        'uwr_station_bridge': lambda port: [
            '--ros-args', '-r', '__ns:=/station', '-p', 'mode:=realtime', '-p',
            f'key_file:={key}', '-p', f'station_port:={port or 1}'],  # 1: refused, retried
        'port_file': port_file,
    }


def _handles_sigterm(pid: int) -> bool:
    """Whether the process has a SIGTERM handler (early_signals installs it with SIGINT's)."""
    try:
        with open(f'/proc/{pid}/status') as stream:
            caught = next(line for line in stream if line.startswith('SigCgt:'))
    except (OSError, StopIteration):
        return False
    return bool(int(caught.split()[1], 16) >> (signal.SIGTERM - 1) & 1)


@pytest.mark.slow
@pytest.mark.parametrize('signum', [signal.SIGINT, signal.SIGTERM])
def test_signals_at_random_moments_end_every_node_cleanly(tmp_path, signum):
    """Each node gets the signal at its own random moment after its entry point took over
    the signals (only the interpreter's own start-up comes before): while importing rclpy,
    building the node, matching, running. Exit code 0, no traceback, the bag closed."""
    rng = random.Random(100 + signum)
    env = _env(next_domain_id())
    for attempt in range(2):
        delays = {}
        processes = {}
        commands = _node_commands(tmp_path, attempt)
        port_file = commands.pop('port_file')

        bridge = commands.pop('uwr_station_bridge')
        for name in [*commands, 'uwr_station_bridge']:  # the bridge last, where it listens
            if name == 'uwr_station_bridge':
                emulator = processes['uwr_station_emulator']
                assert wait_for(lambda e=emulator, f=port_file: f.exists()
                                or e.poll() is not None, 30)
                commands[name] = bridge(int(port_file.read_text()) if port_file.exists()
                                        else None)
            delays[name] = rng.uniform(0.0, 3.0)
            processes[name] = subprocess.Popen(
                [console_script(name), *commands[name]], env=env, stdout=subprocess.PIPE,
                stderr=subprocess.STDOUT, text=True)
        ready = {}
        deadline = time.monotonic() + 30
        while len(ready) < len(processes) and time.monotonic() < deadline:
            for name, process in processes.items():
                if name not in ready and _handles_sigterm(process.pid):
                    ready[name] = time.monotonic()
            time.sleep(0.002)
        assert len(ready) == len(processes), sorted(set(processes) - set(ready))
        for name in sorted(delays, key=lambda item: ready[item] + delays[item]):
            time.sleep(max(0.0, ready[name] + delays[name] - time.monotonic()))
            processes[name].send_signal(signum)
        for name, process in processes.items():
            output = process.communicate(timeout=30)[0]
            assert process.returncode == 0, (name, delays[name], output[-2000:])
            assert 'Traceback' not in output, (name, delays[name], output[-2000:])
        bag = tmp_path / f'bag{attempt}'
        if bag.exists():  # the recorder got as far as opening it: it is closed and whole
            assert BagReader(str(bag)).scan().problems == []
            assert (bag / 'metadata.yaml').exists()


@pytest.mark.slow
@pytest.mark.parametrize('signum', [signal.SIGTERM, signal.SIGINT])
def test_a_signal_mid_write_leaves_every_file_of_the_bag_whole(tmp_path, signum):
    """5000 states/s into 16 kB chunks and 200 kB files: a chunk or a split is being written
    most of the time; the signal at a random moment still leaves a closed, readable bag."""
    rng = random.Random(signum)
    for attempt in range(3):
        env = _env(next_domain_id())
        bag = tmp_path / f'bag{attempt}'
        recorder = subprocess.Popen(
            [console_script('uwr_recorder'), '--ros-args', '-p', f'output:={bag}', '-p',
             f'topics:=[{contract.STATE.name}]', '-p', 'chunk_size:=16384', '-p',
             'split_size:=200000'], env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
            text=True)
        publisher = subprocess.Popen(
            [sys.executable, os.path.join(REPO, 'benchmarks', 'bench_bag.py'), '--publisher',
             '--domain-id', env['ROS_DOMAIN_ID'], '--rate', '5000', '--duration', '6'],
            env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        try:
            assert wait_for(lambda b=bag: len(list(b.glob('*.mcap'))) >= 2, 20), 'no split'
            time.sleep(rng.uniform(0.0, 1.0))
            recorder.send_signal(signum)
            output = recorder.communicate(timeout=30)[0]
        finally:
            interrupt(publisher)
            if recorder.poll() is None:  # failed before the signal: no orphan on the domain
                recorder.kill()
                recorder.communicate()
        assert recorder.returncode == 0 and 'Traceback' not in output, output[-2000:]
        reader = BagReader(str(bag))
        assert reader.scan().problems == [] and reader.complete
        files = sorted(bag.glob('*.mcap'))
        assert len(files) >= 2 and (bag / 'metadata.yaml').exists()
        stamps = [message.log_time_ns for message in reader.messages()]
        assert len(stamps) > 1000 and stamps == sorted(stamps)
