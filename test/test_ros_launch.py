"""launch_scripts/closed_loop across processes: lockstep equals offline, realtime is close."""

import json
import os
import re
import signal
import subprocess
import threading

from conftest import REPO, console_script, wait_for
import pytest
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from ros_helpers import SpinningExecutor, interrupt, next_domain_id
from ros_helpers import run_closed_loop as closed_loop
from std_msgs.msg import Bool

from uwr_control.controllers import ControllerSettings
from uwr_msgs_json import contract
from uwr_msgs_json.errors import ParameterError
from uwr_msgs_json.ros.lifecycle import LifecycleClient, LifecycleError
from uwr_msgs_json.ros.qos import qos_profile
from uwr_msgs_json.time_base import check_origin_move
from uwr_sim.closed_loop import ExperimentConfig, run_experiment
from uwr_sim.launch.bring_up import (
    PATH_START_ATTEMPTS,
    PATH_START_LEAD_ANSWERS,
    PATH_START_LEAD_S,
    set_path_origin,
)

# one pytest-xdist worker runs the module: its fixtures are made once
pytestmark = [pytest.mark.ros, pytest.mark.xdist_group('ros_launch')]


@pytest.fixture(scope='module')
def lockstep_metrics(tmp_path_factory):
    """The README's main command with its defaults: lockstep RNPC, paper scenario, 20 s;
    the bag and its plot (the other runs of the suite leave the plot out: --no-plot)."""
    done, metrics, out = closed_loop(tmp_path_factory.mktemp('lockstep'), plot=True)
    assert done.returncode == 0, done.stderr
    assert 'Traceback' not in done.stderr
    plot = out / 'closed_loop.png'
    assert f'uwr_closed_loop: plot: {plot}' in done.stderr.splitlines()
    # as the README shows it: every planned step answered, nothing disarmed or tripped
    assert ('uwr_closed_loop: summary: 2000 of 2000 steps answered; disarmed 0.0 s; '
            'e-stops 0; watchdog trips 0') in done.stderr.splitlines(), done.stderr
    assert plot.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n' and plot.stat().st_size > 10_000
    assert json.loads((out / 'metrics.json').read_text()) == metrics
    run = json.loads((out / 'run.json').read_text())
    assert set(run['exit_codes'].values()) == {0}
    for log in os.listdir(out / 'logs'):
        assert 'Traceback' not in (out / 'logs' / log).read_text()
    return metrics


def test_lockstep_across_processes_equals_uwr_experiment(lockstep_metrics):
    offline = run_experiment(ExperimentConfig()).metrics
    assert lockstep_metrics['steps'] == offline['steps'] == 2000
    assert lockstep_metrics == offline  # to the last bit


@pytest.mark.realtime
@pytest.mark.slow
def test_realtime_rms_is_within_20_percent_of_lockstep(tmp_path):
    """One period of the path (10 s) in realtime against the same run in lockstep, which
    equals the offline run to the last bit (the test above)."""
    done, metrics, out = closed_loop(tmp_path, '--mode', 'realtime', '--duration', '10')
    assert done.returncode == 0, done.stderr
    lockstep = run_experiment(ExperimentConfig(duration=10.0)).metrics
    # ~100 Hz for 10 s of wall time; fewer only by the periods the sim's own clock saw it
    # woken late for (the host stalled it: late_periods), never by a fault of the loop
    sim = json.loads((out / 'run.json').read_text())['diagnostics']['uwr_sim_node: plant']
    assert metrics['steps'] + int(sim.get('late_periods', 0)) > 950, (metrics['steps'], sim)
    assert metrics['rms_error_m'] == pytest.approx(lockstep['rms_error_m'], rel=0.2)
    run = json.loads((out / 'run.json').read_text())
    # the path started once the loop was closed (and the bag open), however long that took
    assert run['loop_closed_ns'] < run['path_origin_ns']
    assert run['bag_metrics']['steps'] >= metrics['steps']


def test_bad_params_file_is_one_line_and_exit_2(tmp_path):
    done, _, out = closed_loop(tmp_path, '--params', str(tmp_path / 'missing.yaml'))
    assert done.returncode == 2
    assert done.stderr.strip().splitlines() == [
        f'uwr_closed_loop: error: --params {tmp_path / "missing.yaml"}: no such file']
    assert not out.exists()


@pytest.mark.parametrize('duration, message', [
    ('0.015', '--duration must be a whole number of control periods, got 0.015 s for 0.01 s'),
    ('0', '--duration must be positive, got 0.0'),
])
def test_a_duration_uwr_experiment_refuses_is_refused_alike(tmp_path, duration, message):
    """One rule (uwr_msgs_json.time_base.whole_steps) for both programs."""
    done, _, out = closed_loop(tmp_path, '--duration', duration)
    assert done.returncode == 2
    assert done.stderr.strip().splitlines() == [f'uwr_closed_loop: error: {message}']
    assert not out.exists()


def test_the_default_timeout_covers_start_up_and_the_run(tmp_path):
    """The README's Foxglove command (realtime, 600 s) timed out at its end with the old
    fixed 600 s: the default follows from the duration; a given one stands."""
    from uwr_sim.launch.plan import build_parser, plan_run
    for extra, timeout in (([], 1800.0), (['--timeout', '30'], 30.0)):
        plan = plan_run(build_parser().parse_args(['--mode', 'realtime', '--duration', '600',
                                                   '--out', str(tmp_path / 'o'), *extra]))
        assert plan.args.timeout == timeout


def test_a_node_that_ends_early_is_named_with_the_reason_its_log_gives(tmp_path):
    """The controller refuses a value from the params file and exits 2: the launcher's one
    line carries the controller's own reason, not only where its log is."""
    bad = tmp_path / 'bad.yaml'
    bad.write_text('/**/uwr_controller_node:\n  ros__parameters:\n    s_lim: -1.0\n')
    done, _, _ = closed_loop(tmp_path, '--params', os.path.join(REPO, 'config', 'uwr.yaml'),
                             '--params', str(bad), '--no-record', '--duration', '1')
    assert done.returncode == 2
    lines = done.stderr.strip().splitlines()
    # exited early, or (when the launcher asked just as it ended) no answer: with its reason
    assert lines[-1].startswith('uwr_closed_loop: error: uwr_controller_node'), lines
    assert ': error: ' in lines[-1].split('uwr_controller_node', 1)[1] and 's_lim' in lines[-1]


def test_params_given_twice_override_in_order_and_reach_every_node_in_order(tmp_path):
    """Later --params files win, as repeated --params-file does in ROS: the launcher's own
    reading (the plant's step, the path) and each node's command line, in the same order."""
    from uwr_sim.launch.plan import build_parser, plan_run
    from uwr_sim.launch.processes import node_arguments
    first, second = tmp_path / 'first.yaml', tmp_path / 'second.yaml'
    first.write_text('/**/uwr_sim_node:\n  ros__parameters:\n    control_period: 0.02\n'
                     '/**/uwr_trajectory_node:\n  ros__parameters:\n    period: 8.0\n')
    second.write_text('uwr_sim_node:\n  ros__parameters:\n    control_period: 0.005\n')
    args = build_parser().parse_args(['--params', str(first), '--params', str(second),
                                      '--path', 'excitation', '--out', str(tmp_path / 'out'),
                                      '--no-record'])
    plan = plan_run(args)
    assert plan.params_files == (str(first), str(second))
    assert plan.period_ns == 5_000_000
    assert plan.path.base.period == 8.0 and plan.path.cycle_periods[0] == 8.0
    assert plan.overrides['uwr_trajectory_node']['path'] == 'excitation'
    line = node_arguments(plan.params_files, plan.overrides['uwr_controller_node'])
    assert line[:5] == ['--ros-args', '--params-file', str(first), '--params-file',
                        str(second)]


def test_a_params_files_controller_wins_unless_the_flag_is_given(tmp_path):
    """controller (and every key) of a file applies: the launcher passes --controller to the
    node only when given; the run reports the law the node ran, equal to the offline run."""
    from uwr_sim.launch.plan import build_parser, plan_run
    smc = tmp_path / 'smc.yaml'
    smc.write_text('/**/uwr_controller_node:\n  ros__parameters:\n    controller: smc\n')
    config = os.path.join(REPO, 'config', 'uwr.yaml')
    for flag, law in (([], 'smc'), (['--controller', 'pi'], 'pi')):
        plan = plan_run(build_parser().parse_args(['--params', config, '--params', str(smc),
                                                   '--out', str(tmp_path / 'o'), *flag]))
        assert plan.controller == law
        assert plan.overrides['uwr_controller_node'].get('controller') == (
            law if flag else None)
    done, metrics, out = closed_loop(tmp_path, '--params', config, '--params', str(smc),
                                     '--duration', '1', '--no-record')
    assert done.returncode == 0, done.stderr
    assert json.loads((out / 'run.json').read_text())['controller'] == 'smc'
    offline = run_experiment(ExperimentConfig(controller=ControllerSettings(controller='smc'),
                                              duration=1.0)).metrics
    assert metrics == offline  # to the last bit


@pytest.mark.parametrize('text, hint', [
    ('/**/uwr_controller_node:\n  ros__parameters:\n    s_limit: 0.1\n',
     "uwr_controller_node has no parameter 's_limit' (did you mean s_lim?)"),
    ('/**/uwr_controler_node:\n  ros__parameters:\n    h: 0.5\n',
     'names no node of the loop (did you mean /**/uwr_controller_node?)'),
])
def test_an_unknown_parameter_or_node_in_a_params_file_is_one_line_and_exit_2(tmp_path, text,
                                                                                hint):
    bad = tmp_path / 'bad.yaml'
    bad.write_text(text)
    done, _, out = closed_loop(tmp_path, '--params', os.path.join(REPO, 'config', 'uwr.yaml'),
                               '--params', str(bad))
    assert done.returncode == 2
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith('uwr_closed_loop: error: ') and hint in lines[0]
    assert not out.exists()


def test_launch_script_is_the_readme_main_command():
    readme = open(os.path.join(REPO, 'README.md')).read()
    first_block = readme.split('```bash\n', 1)[1].split('```', 1)[0]
    assert first_block.splitlines()[0].startswith('./launch_scripts/closed_loop')
    assert os.access(os.path.join(REPO, 'launch_scripts', 'closed_loop'), os.X_OK)


@pytest.mark.slow
def test_nmpc_runs_in_the_ros_loop_like_offline(tmp_path):
    done, metrics, out = closed_loop(tmp_path, '--controller', 'nmpc', '--duration', '1')
    assert done.returncode == 0, done.stderr
    offline = run_experiment(ExperimentConfig(
        duration=1.0, controller=ControllerSettings(controller='nmpc'))).metrics
    assert metrics == offline  # to the last bit
    run = json.loads((out / 'run.json').read_text())
    # --no-plot (the suite's helper passes it): the bag analysed, no plot drawn nor named
    assert run['bag_metrics'] == offline and 'plot' not in run
    assert not (out / 'closed_loop.png').exists() and 'plot:' not in done.stderr
    from uwr_bag.msgdefs import typestore
    from uwr_bag.reader import BagReader
    from uwr_msgs_json.status import decode_status
    store = typestore()
    statuses = [decode_status(store.deserialize_cdr(m.data, m.type).data)
                for m in BagReader(run['bag']).messages(['/uwr/controller/status'])]
    assert len(statuses) == 100 and {s['controller'] for s in statuses} == {'nmpc'}
    assert {s['solver_status'] for s in statuses} == {'ok'}
    assert all(s['compute_time_s'] > 0 for s in statuses)


@pytest.mark.slow
def test_two_loops_in_two_namespaces_on_one_domain_each_equal_offline(tmp_path):
    """Two robots (or two loops) on one graph: robot1 and robot2 run lockstep at once on the
    same domain; each one's topics, /clock and /diagnostics are its own, each bag holds its
    loop only, and each run equals the offline run to the last bit."""
    import subprocess

    from conftest import console_script, wait_for
    from ros_helpers import next_domain_id, own_shm_segments

    from uwr_bag.reader import BagReader
    domain = next_domain_id()
    runs = {}
    for name in ('robot1', 'robot2'):
        out = tmp_path / name
        runs[name] = (out, subprocess.Popen(
            [console_script('uwr_closed_loop'), '--out', str(out), '--quiet', '--no-plot',
             '--duration', '5', '--namespace', name, '--domain-id', str(domain)],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
            env={**os.environ, 'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST'}))
    # Each launcher's monitor is a participant of its own: it is left to the process's end
    # (as the nodes leave theirs), yet its shared memory is not left behind.
    segments = {}
    for name, (_, process) in runs.items():
        assert wait_for(lambda p=process: p.poll() is not None or own_shm_segments(p.pid), 60)
        segments[name] = own_shm_segments(process.pid)
        assert len(segments[name]) == 1, segments
    offline = run_experiment(ExperimentConfig(duration=5.0)).metrics
    for name, (out, process) in runs.items():
        stdout, stderr = process.communicate(timeout=300)
        assert process.returncode == 0, (name, stderr)
        assert not any(os.path.exists(path) for path in (segments[name][0],
                                                         segments[name][0] + '_el'))
        assert json.loads(stdout) == offline, name  # to the last bit
        run = json.loads((out / 'run.json').read_text())
        recorder = run['diagnostics'][contract.DIAGNOSTIC_NAMES['uwr_recorder']]
        assert (recorder['dropped'], recorder['lost_in_transport']) == ('0', '0'), recorder
        assert run['bag_metrics'] == offline and run['bag_complete'], name
        topics = set(BagReader(run['bag']).scan().topics)
        assert f'/{name}/uwr/state' in topics and f'/{name}/clock' in topics, topics
        assert all(topic.startswith(f'/{name}/') for topic in topics), topics  # its own only
    done = subprocess.run([console_script('uwr_regress'), run['bag']], capture_output=True,
                          text=True, timeout=120)
    assert done.returncode == 0, (done.stderr, done.stdout, run.get('bag_messages'),
                                  run['diagnostics'].get('uwr_recorder: bag'))  # replays too


def test_a_bad_namespace_is_one_line_and_exit_2(tmp_path):
    done, _, _ = closed_loop(tmp_path, '--namespace', '2robots')
    assert done.returncode == 2 and 'not a ROS namespace' in done.stderr
    assert len(done.stderr.strip().splitlines()) == 1


class _WaitingNode:
    """A node's time_origin as the sim and trajectory nodes take it (check_origin_move),
    on a clock it shares with the launcher; each answer takes `answer_s` of that clock."""

    def __init__(self, clock: list, origin_s: float, answer_s: float):
        self.clock, self.origin_ns, self.answer_s, self.asked = clock, round(origin_s * 1e9), \
            answer_s, []

    def set_origin(self, origin_s: float) -> None:
        self.clock[0] += self.answer_s
        self.asked.append(origin_s)
        try:
            check_origin_move(self.origin_ns, round(origin_s * 1e9), round(self.clock[0] * 1e9))
        except ParameterError as error:
            raise LifecycleError(f'refused time_origin: {error}') from None
        self.origin_ns = round(origin_s * 1e9)


def _origin_handshake(answers_s, waiting_s=1000.0):
    clock = [100.0]
    nodes = [_WaitingNode(clock, waiting_s, answer) for answer in answers_s]
    origin = set_path_origin([node.set_origin for node in nodes], waiting_s,
                             clock=lambda: clock[0])
    return origin, nodes


def test_the_path_origin_is_ahead_of_the_slowest_answer_and_the_same_on_every_node():
    origin, nodes = _origin_handshake([0.01, 0.02])
    assert all(node.origin_ns == round(origin * 1e9) for node in nodes)
    assert [node.asked[0] for node in nodes] == [1000.0, 1000.0]  # moves nothing
    assert origin == pytest.approx(100.03 + PATH_START_LEAD_S)
    # a host so slow that one answer takes 0.7 s: the lead is 4 answers, not 1 s
    origin, nodes = _origin_handshake([0.7, 0.2])
    assert origin == pytest.approx(100.9 + PATH_START_LEAD_ANSWERS * 0.7)
    assert all(node.origin_ns == round(origin * 1e9) for node in nodes)


def test_an_origin_the_plant_got_too_late_is_asked_again_further_ahead():
    clock = [100.0]
    plant, trajectory = _WaitingNode(clock, 1000.0, 0.0), _WaitingNode(clock, 1000.0, 0.0)
    stalls = iter([0.0, 1.5, 2.5, 0.0])  # the warm-up, then two answers late past their lead

    def stalled_plant(origin_s):
        clock[0] += next(stalls)
        plant.set_origin(origin_s)

    origin = set_path_origin([stalled_plant, trajectory.set_origin], 1000.0,
                             clock=lambda: clock[0])
    assert plant.asked[1:] == pytest.approx([100.0 + 1.0, 101.5 + 2.0, 104.0 + 4.0])
    assert plant.origin_ns == trajectory.origin_ns == round(origin * 1e9)
    assert trajectory.asked == [1000.0, origin]  # only the origin the plant took


def test_a_path_origin_refused_for_another_reason_or_too_often_stops_the_start():
    clock = [100.0]
    started = _WaitingNode(clock, 50.0, 0.0)  # its origin has come: the path started
    with pytest.raises(LifecycleError, match='has started already'):
        set_path_origin([started.set_origin], 50.0, clock=lambda: clock[0])
    assert started.asked == [50.0, 101.0]  # refused in time: not asked again
    late = _WaitingNode(clock, 1000.0, 0.0)

    def always_late(origin_s):
        if origin_s != 1000.0:
            clock[0] = origin_s
        late.set_origin(origin_s)

    with pytest.raises(LifecycleError, match='has passed already'):
        set_path_origin([always_late], 1000.0, clock=lambda: clock[0])
    assert len(late.asked) == 1 + PATH_START_ATTEMPTS


def test_a_run_stopped_midway_is_flagged_and_keeps_what_changed(ros, tmp_path):
    """A realtime run e-stopped once it runs, right after its controller's h was changed:
    it ends at its planned time with exit 0 and one warning line of what ran (steps
    answered of those planned, time disarmed, the e-stop); run.json keeps that summary and
    the change, and the plot (lines broken, the disarmed span shaded) is drawn."""
    operator = Node('uwr_test_operator', context=ros.context)
    estop = operator.create_publisher(Bool, contract.ESTOP.name, qos_profile(contract.ESTOP))
    tuner = LifecycleClient(operator, ())
    executor = SingleThreadedExecutor(context=ros.context)
    executor.add_node(operator)
    spinner = SpinningExecutor(executor)
    out = tmp_path / 'run'
    launcher = subprocess.Popen(
        [console_script('uwr_closed_loop'), '--out', str(out), '--domain-id',
         str(ros.domain_id), '--mode', 'realtime', '--duration', '6'],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    lines = []
    reader = threading.Thread(target=lambda: lines.extend(launcher.stderr), daemon=True)
    reader.start()
    try:
        assert wait_for(lambda: any(re.search(r'realtime rnpc: [1-9]\d+/600 steps', line)
                                    for line in list(lines)), 60), lines
        tuner.set_parameters('/uwr_controller_node', {'h': 0.25})
        estop.publish(Bool(data=True))
        stdout = launcher.stdout.read()
        assert launcher.wait(timeout=60) == 0, lines
    finally:
        interrupt(launcher)
        spinner.stop()
        operator.destroy_node()
    reader.join(10)
    run = json.loads((out / 'run.json').read_text())
    steps = json.loads(stdout)['steps']
    assert 0 < steps < 600 and run['steps_planned'] == 600 and run['ended'] == 'complete'
    disarmed = float(run['diagnostics']['uwr_controller_node: control']['disarmed_s'])
    # disarmed for the run's unanswered part, and up to its report at the controller's end
    unanswered_s = (600 - steps) * 0.01
    assert unanswered_s - 0.3 < disarmed < unanswered_s + 3.0, (steps, disarmed)
    assert run['summary'].startswith(f'{steps} of 600 steps answered; disarmed '
                                     f'{disarmed:.1f} s; e-stops 1; watchdog trips 0; '
                                     'state -> command p99 '), run['summary']
    assert f'uwr_closed_loop: warning: incomplete run: {run["summary"]}\n' in lines, lines
    changed = [change for change in run['parameter_changes']
               if change['node'] == '/uwr_controller_node']
    assert [(change['name'], change['value']) for change in changed] == [('h', 0.25)], changed
    assert os.path.getsize(run['plot']) > 0


def test_an_interrupted_run_still_gives_its_bag_and_the_metrics_of_what_ran(tmp_path):
    """SIGINT mid-run: exit 0, and before "interrupted" the bag's path, the metrics of the
    steps answered, a warning of how much ran, and run.json saying it was interrupted."""
    out = tmp_path / 'run'
    launcher = subprocess.Popen(
        [console_script('uwr_closed_loop'), '--out', str(out), '--no-plot', '--domain-id',
         str(next_domain_id()), '--duration', '60'], stdout=subprocess.PIPE,
        stderr=subprocess.PIPE, text=True,
        env={**os.environ, 'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST'})
    lines = []
    reader = threading.Thread(target=lambda: lines.extend(launcher.stderr), daemon=True)
    reader.start()
    try:
        assert wait_for(lambda: any(re.search(r'lockstep rnpc: [1-9]\d+/6000 steps', line)
                                    for line in list(lines)), 60), lines
        launcher.send_signal(signal.SIGINT)
        stdout = launcher.stdout.read()
        assert launcher.wait(timeout=60) == 0, lines
    finally:
        interrupt(launcher)
    reader.join(10)
    steps = json.loads(stdout)['steps']
    run = json.loads((out / 'run.json').read_text())
    assert 0 < steps < 6000 and run['ended'] == 'interrupted' and run['steps_planned'] == 6000
    tail = [line for line in lines if not re.search(r': lockstep rnpc: \d+/6000 steps', line)]
    assert tail[-3:] == [f'uwr_closed_loop: bag: {run["bag"]}\n',
                         f'uwr_closed_loop: warning: incomplete run: {run["summary"]}\n',
                         'uwr_closed_loop: interrupted; nodes stopped\n'], lines
    assert run['bag_metrics']['steps'] >= steps  # the bag was closed with what ran


def test_a_timed_out_run_prints_what_ran_then_the_error_and_exits_2(tmp_path, monkeypatch,
                                                                    capsys):
    """The ending of a run that timed out (or lost a node), given its partial report: the
    bag, the metrics, the warning, then the error; exit 2. (The interrupted run above
    makes such a report for real.)"""
    from uwr_sim.launch import launcher
    result = {'bag': str(tmp_path / 'bag'), 'metrics': {'steps': 59841}, 'ended': 'timed out',
              'steps_planned': 70000, 'summary': '59841 of 70000 steps answered; ...'}

    def timed_out(args):
        raise launcher.RunEnded(RuntimeError('timed out after 600.0 s at 59841/70000 steps'),
                                result)
    monkeypatch.setattr(launcher, 'run', timed_out)
    monkeypatch.setattr(launcher.early_signals, 'install', lambda: None)  # (pytest's own)
    assert launcher.main(['--out', str(tmp_path)]) == 2
    printed = capsys.readouterr()
    assert json.loads(printed.out) == {'steps': 59841}
    assert printed.err.splitlines() == [
        f'uwr_closed_loop: bag: {tmp_path / "bag"}',
        'uwr_closed_loop: warning: incomplete run: 59841 of 70000 steps answered; ...',
        'uwr_closed_loop: error: timed out after 600.0 s at 59841/70000 steps']
