"""The sim node swapped for uwr_station_bridge + uwr_station_emulator, over real DDS and TCP."""

import json
import os
import shlex
import signal
import subprocess
import time

from conftest import console_script, wait_for
import numpy as np
import pytest
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from ros_helpers import (
    RosContext,
    SpinningExecutor,
    bring_up,
    lifecycle_manager,
    next_domain_id,
    run_reporting_stacks,
    serve_emulator,
    stop_processes,
)

from uwr_bag.analysis import load_loop
from uwr_msgs_json import contract
from uwr_msgs_json.ros.lifecycle import LifecycleClient
from uwr_msgs_json.ros.messages import encode_command
from uwr_msgs_json.ros.qos import qos_profile
from uwr_sim.closed_loop import ExperimentConfig, run_experiment
from uwr_sim.node_set import MANAGED

pytestmark = pytest.mark.ros


def _env(domain_id: int) -> dict:
    return {**os.environ, 'ROS_DOMAIN_ID': str(domain_id),
            'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST'}


def closed_loop(out, *arguments):
    """uwr_closed_loop --plant bridge --arm on a domain of its own; returns run.json."""
    done = run_reporting_stacks([console_script('uwr_closed_loop'), '--plant', 'bridge',
                                 '--arm', '--out', str(out), '--quiet', '--no-plot', '--domain-id',
                                 str(next_domain_id()), *arguments], 300, _env(0))
    assert done.returncode == 0, done.stderr
    return json.loads((out / 'run.json').read_text())


def test_a_bridge_loop_waits_unarmed_until_both_nodes_are_activated(tmp_path):
    """Without --arm: configured (link up, controller built), not one step, the arming
    commands printed; uwr_lifecycle activates the controller, then the bridge: it runs."""
    domain_id = next_domain_id()
    launcher = subprocess.Popen(
        [console_script('uwr_closed_loop'), '--plant', 'bridge', '--out', str(tmp_path),
         '--duration', '0.5', '--no-record', '--domain-id', str(domain_id), '--timeout', '120'],
        stderr=subprocess.PIPE, text=True, env=_env(0))
    lines = []
    try:
        for line in launcher.stderr:
            lines.append(line)
            if line.startswith('(without ros2cli'):
                break
        text = ''.join(lines)
        assert 'configured, not armed' in text, text
        printed = [line.strip() for line in lines if 'ros2 lifecycle set' in line]
        assert [line.split('ros2 lifecycle set ')[1] for line in printed] == [
            '/uwr_controller_node activate', '/uwr_station_bridge activate']
        env = _env(domain_id)
        for node in ('/uwr_controller_node', '/uwr_station_bridge'):
            state = subprocess.run([console_script('uwr_lifecycle'), 'get', node], env=env,
                                   capture_output=True, text=True, timeout=60)
            assert state.stdout.strip() == 'inactive', (node, state.stderr)
        assert launcher.poll() is None and not any('steps' in line and not
                                                   line.split()[-2].startswith('0/')
                                                   for line in lines)
        # the printed lines as a user copies them, into a shell that has no ROS variables
        shell = {name: value for name, value in os.environ.items()
                 if not name.startswith('ROS_')}
        for line, node in zip(printed, ('/uwr_controller_node', '/uwr_station_bridge')):
            copied = line.replace('ros2 lifecycle', shlex.quote(console_script('uwr_lifecycle')))
            armed = subprocess.run(copied, shell=True, env=shell, capture_output=True,
                                   text=True, timeout=60)
            assert armed.returncode == 0 and armed.stdout.strip() == f'{node}: active', (
                copied, armed.stdout, armed.stderr)
        rest = launcher.communicate(timeout=120)[1]
    finally:
        if launcher.poll() is None:
            launcher.kill()
    assert launcher.returncode == 0, rest
    assert json.loads((tmp_path / 'run.json').read_text())['metrics']['steps'] == 50


@pytest.mark.slow
def test_lockstep_through_the_bridge_equals_the_sim_step_by_step(tmp_path):
    run = closed_loop(tmp_path, '--duration', '10')
    config = ExperimentConfig(duration=10.0)
    offline = run_experiment(config)
    assert run['metrics'] == offline.metrics  # to the last bit
    record = load_loop(run['bag'])
    assert record.steps == 1000
    for column in ('x', 'xdot', 'omega', 'omega_ref'):
        np.testing.assert_array_equal(record.columns[column], offline.trace[column],
                                      err_msg=column)
    # lockstep: the robot holds still between steps, so its fail-safe never acts (it did,
    # on a step that waited 0.25 s with two suites on two cores)
    assert run['station']['step'] == 1000 and run['station']['failsafe_trips'] == 0
    assert set(run['exit_codes'].values()) == {0}


@pytest.mark.realtime
@pytest.mark.slow
def test_realtime_through_the_bridge_is_within_20_percent(tmp_path):
    run = closed_loop(tmp_path, '--mode', 'realtime', '--no-record', '--duration', '10')
    lockstep = run_experiment(ExperimentConfig(duration=10.0)).metrics  # one path period
    # ~100 Hz for 10 s; fewer only where the emulator's ticks came late (the host stalled it)
    assert run['metrics']['steps'] > 950 or run['station']['late_ticks'] > 0, run['station']
    assert run['metrics']['rms_error_m'] == pytest.approx(lockstep['rms_error_m'], rel=0.2)
    # the path started once the loop was closed through the bridge, however long that took
    assert run['loop_closed_ns'] < run['path_origin_ns']
    # asked the origin it waited at (which moves nothing), then the path's
    assert run['station']['counts']['control'] == 2
    moves = [line.split()[-2] for line in
             (tmp_path / 'logs' / 'uwr_station_emulator.log').read_text().splitlines()
             if line.startswith('uwr_station_emulator: time origin moved to ')]
    assert len(moves) == 2 and moves[1] == f"{run['path_origin_ns'] * 1e-9:.9f}"


class CommandProbe(Node):
    """Collects commands and the bridge's diagnostics."""

    def __init__(self, context) -> None:
        """Subscribe to commands and /diagnostics."""
        super().__init__('station_probe', context=context)
        self.commands, self.link, self.bridge_values = [], [], []
        # (publication [s, time.time()]: its DDS source timestamp; under load this executor
        # takes a command well after it was sent, message)
        self.create_subscription(type(encode_command(0, 0.0)), contract.COMMAND.name,
                                 lambda m, info: self.commands.append(
                                     (info['source_timestamp'] * 1e-9, m)),
                                 qos_profile(contract.COMMAND, 'consumer'))
        from diagnostic_msgs.msg import DiagnosticArray
        self.create_subscription(DiagnosticArray, contract.DIAGNOSTICS.name, self._on_status,
                                 qos_profile(contract.DIAGNOSTICS, 'consumer'))

    def _on_status(self, message) -> None:
        for status in message.status:
            if status.name == contract.DIAGNOSTIC_NAMES['uwr_station_bridge']:
                self.link.append((time.monotonic(), status.message))
                self.bridge_values.append((time.monotonic(), {item.key: item.value
                                                              for item in status.values}))

    def answered_since(self, since: float) -> int:
        """Non-watchdog commands published after since [s, time.time()] (one sent before and
        still queued here is not counted)."""
        return sum(1 for t, m in self.commands if t > since
                   and m.header.frame_id != contract.WATCHDOG_FRAME_ID)

    def zeros_since(self, since: float) -> int:
        """Watchdog zero commands published after since [s, time.time()]."""
        return sum(1 for t, m in self.commands if t > since and m.velocity[0] == 0.0
                   and m.header.frame_id == contract.WATCHDOG_FRAME_ID)


@pytest.mark.slow
def test_link_loss_trips_the_watchdog_and_the_loop_resumes(tmp_path):
    key = tmp_path / 'station.key'
    key.write_text(os.urandom(32).hex())
    os.chmod(key, 0o600)
    port_file = tmp_path / 'station.port'
    ros = RosContext()
    env = _env(ros.domain_id)
    logs = {}

    def start(name, *arguments):
        logs[name] = open(tmp_path / f'{name}.log', 'a')
        return subprocess.Popen([console_script(name), *arguments], env=env,
                                stdout=logs[name], stderr=subprocess.STDOUT)

    emulator_args = ['--key-file', str(key), '--port', '0', '--port-file', str(port_file),
                     '--mode', 'realtime', '--failsafe-timeout', '0.25']
    first_emulator = start('uwr_station_emulator', *emulator_args)
    assert wait_for(port_file.exists, 30), 'the emulator did not start'
    port = int(port_file.read_text())
    emulator_args[3] = str(port)  # restarted on the port the bridge knows, as a station is
    processes = {
        'uwr_station_emulator': first_emulator,
        'uwr_station_bridge': start('uwr_station_bridge', '--ros-args', '-p', 'mode:=realtime',
                                    '-p', f'station_port:={port}', '-p', f'key_file:={key}',
                                    '-p', 'reconnect_max:=0.3'),
        'uwr_trajectory_node': start('uwr_trajectory_node'),
        'uwr_controller_node': start('uwr_controller_node'),
    }
    probe = CommandProbe(ros.context)
    lifecycle = LifecycleClient(probe, MANAGED)
    executor = SingleThreadedExecutor(context=ros.context)
    executor.add_node(probe)
    spinner = SpinningExecutor(executor)
    try:
        bring_up(lifecycle, 'uwr_controller_node', 'uwr_station_bridge')
        assert spinner.wait_for(lambda: probe.answered_since(0) > 100, 30), 'no loop'
        processes['uwr_station_emulator'].send_signal(signal.SIGKILL)
        killed, killed_at = time.monotonic(), time.time()
        processes['uwr_station_emulator'].wait(timeout=10)
        # no state any more: the controller's watchdog commands 0 (state_timeout 0.1 s)
        assert spinner.wait_for(lambda: probe.zeros_since(killed_at) > 5, 5)
        assert spinner.wait_for(lambda: any(t > killed and m.startswith('link down')
                                            for t, m in probe.link), 5)
        assert probe.answered_since(killed_at + 0.2) == 0
        processes['uwr_station_emulator'] = start('uwr_station_emulator', *emulator_args)
        back_at = time.time()
        assert spinner.wait_for(lambda: probe.answered_since(back_at) > 50, 20), 'no resume'
        # and the robot side's own fail-safe: the bridge dies, the emulator zeroes the thrust
        processes['uwr_station_bridge'].send_signal(signal.SIGKILL)
        processes['uwr_station_bridge'].wait(timeout=10)
        deadline = time.monotonic() + 5
        log = tmp_path / 'uwr_station_emulator.log'
        while 'fail-safe' not in log.read_text() and time.monotonic() < deadline:
            time.sleep(0.05)
        assert 'fail-safe: no command for 0.25 s: thrust zeroed' in log.read_text()
    finally:
        spinner.stop()
        probe.destroy_node()
        ros.close()
        _stop(processes, logs)


def _stop(processes: dict, logs: dict) -> None:
    """SIGINT every process still running, wait for all, close their logs; each must end."""
    codes = stop_processes(processes, 20)
    for stream in logs.values():
        stream.close()
    assert not any(isinstance(code, str) for code in codes.values()), codes


@pytest.mark.slow
def test_a_killed_controller_gets_zero_thrust_on_the_robot_side_through_the_bridge(tmp_path):
    """The bridge heartbeats on after the controller dies; it sends zero itself at its first
    check past command_timeout, on its own clock (the robot's own fail-safe, set to 30 s here,
    never trips)."""
    key = tmp_path / 'station.key'
    emulator, stop_emulator = serve_emulator(key, mode='realtime', failsafe_timeout=30.0)
    ros = RosContext()
    env = _env(ros.domain_id)
    logs = {}

    def start(name, *arguments):
        logs[name] = open(tmp_path / f'{name}.log', 'w')
        return subprocess.Popen([console_script(name), '--ros-args', *arguments], env=env,
                                stdout=logs[name], stderr=subprocess.STDOUT)

    processes = {
        'uwr_station_bridge': start('uwr_station_bridge', '-p', 'mode:=realtime', '-p',
                                    f'station_port:={emulator.port}', '-p', f'key_file:={key}'),
        'uwr_trajectory_node': start('uwr_trajectory_node'),
        'uwr_controller_node': start('uwr_controller_node'),
    }
    probe = CommandProbe(ros.context)
    executor = SingleThreadedExecutor(context=ros.context)
    executor.add_node(probe)
    spinner = SpinningExecutor(executor)
    try:
        with lifecycle_manager(ros.context, *MANAGED) as lifecycle:
            bring_up(lifecycle, 'uwr_controller_node', 'uwr_station_bridge')

        def commanding_thrust() -> bool:
            # Kill it while it commands thrust: its last command non-zero and under 20 ms old
            # (its watchdog, which would send zeros itself, needs 0.1 s without a state).
            events = emulator.command_events
            return (emulator.counts.get('received_command', 0) > 100 and bool(events)
                    and events[-1][1] != 0.0 and time.monotonic() - events[-1][0] < 0.02)
        assert wait_for(commanding_thrust, 60), 'no loop'
        processes['uwr_controller_node'].send_signal(signal.SIGKILL)
        killed = time.monotonic()
        processes['uwr_controller_node'].wait(timeout=10)
        assert wait_for(lambda: emulator.command == 0.0, 5)
        events = list(emulator.command_events)
        index = next(i for i, (t, value) in enumerate(events) if t > killed and value == 0.0)
        assert events[index - 1][1] != 0.0  # killed while commanding thrust
        assert emulator.failsafe_trips == 0  # the bridge's doing, not the robot's
        assert emulator.counts['received_heartbeat'] > 0 and emulator.active is not None
        # on the bridge's own clock (the probe's would add any stall of either process): it
        # zeroed at its first check past command_timeout (0.25 s) after the last command.
        # Its reports (1 Hz, in order) give the last trip's checks; the second one received
        # after the zero was made after it (no trip can follow: no command since).
        zeroed_at = events[index][0]
        assert spinner.wait_for(lambda: sum(1 for received, _ in probe.bridge_values
                                            if received > zeroed_at) >= 2, 10)
        trip = probe.bridge_values[-1][1]
        assert int(trip['command_timeouts']) >= 1, trip
        assert (float(trip['last_trip_check_before_s']) <= 0.25
                < float(trip['last_trip_after_s'])), trip
    finally:
        spinner.stop()
        probe.destroy_node()
        _stop(processes, logs)
        stop_emulator()
        ros.close()
    bridge_log = (tmp_path / 'uwr_station_bridge.log').read_text()
    assert 'no command for command_timeout: zero thrust sent to the station' in bridge_log
    assert 'link up: connected from 127.0.0.1:' in bridge_log


@pytest.mark.parametrize('program', ['uwr_station_emulator', 'uwr_station_bridge'])
@pytest.mark.parametrize('problem', ['none', 'missing', 'readable', 'weak', 'link', 'raw'])
def test_no_key_or_an_unsafe_one_refuses_to_start(tmp_path, program, problem):
    key = tmp_path / 'key'
    if problem in ('readable', 'weak', 'link', 'raw'):
        real = tmp_path / 'real'
        real.write_bytes({'weak': b'00' * 32, 'raw': os.urandom(32)}.get(
            problem, os.urandom(32).hex().encode()))
        os.chmod(real, 0o644 if problem == 'readable' else 0o600)
        if problem == 'link':
            key.symlink_to(real)
        else:
            real.rename(key)
    path = '' if problem == 'none' else str(key)
    if program == 'uwr_station_emulator':
        arguments = ['--key-file', path, '--port', '0']
    else:
        arguments = ['--ros-args', '-p', f'key_file:={path}'] if path else []
    done = subprocess.run([console_script(program), *arguments], capture_output=True,
                          text=True, timeout=60, env=_env(next_domain_id()))
    assert done.returncode == 2
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and 'key' in lines[0] and 'Traceback' not in done.stderr, lines
