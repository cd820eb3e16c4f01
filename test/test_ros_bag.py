"""Recording over real DDS: zero loss, contents, regression, SIGKILL, record-play-record."""

import glob
import json
import os
import signal
import subprocess
import time

from conftest import REPO, console_script
from diagnostic_msgs.msg import DiagnosticArray
from mcap.reader import make_reader
import numpy as np
import pytest
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from ros_helpers import RosContext, interrupt, next_domain_id, run_reporting_stacks

from uwr_bag.analysis import load_loop, published_and_recorded
from uwr_bag.decode import decode_columns
from uwr_bag.msgdefs import typestore
from uwr_bag.reader import BagReader
from uwr_msgs_json import cdr, contract
from uwr_msgs_json.ros.messages import encode_state
from uwr_msgs_json.ros.qos import qos_profile
from uwr_sim.closed_loop import ExperimentConfig, run_experiment

# one pytest-xdist worker runs the module: its fixtures are made once
pytestmark = [pytest.mark.ros, pytest.mark.xdist_group('ros_bag')]

RUNS = {'100Hz': (0.01, 10.0), '1kHz': (0.001, 2.0)}
NODES = ('uwr_sim_node', 'uwr_trajectory_node', 'uwr_controller_node')


def _env(domain_id: int) -> dict:
    return {**os.environ, 'ROS_DOMAIN_ID': str(domain_id),
            'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST'}


@pytest.fixture(scope='module', params=list(RUNS))
def recorded_run(request, tmp_path_factory):
    """A lockstep closed loop recorded by uwr_closed_loop: (bag path, run.json, period, T)."""
    period, duration = RUNS[request.param]
    out = tmp_path_factory.mktemp(request.param)
    done = run_reporting_stacks(  # a hang fails with where each process was
        [console_script('uwr_closed_loop'), '--out', str(out), '--quiet', '--no-plot',
         '--duration', str(duration), '--control-period', str(period), '--domain-id',
         str(next_domain_id())], 300, _env(0))
    assert done.returncode == 0, done.stderr
    run = json.loads((out / 'run.json').read_text())
    assert run['bag_complete'] and set(run['exit_codes'].values()) == {0}
    return run['bag'], run, period, duration


def _messages(bag):
    by_topic = {}
    for message in BagReader(bag).messages():
        by_topic.setdefault(message.topic, []).append(message)
    return by_topic


def test_every_published_message_is_in_the_bag(recorded_run):
    bag, run, _, _ = recorded_run
    counts = published_and_recorded(bag, NODES)
    assert {topic for topic in counts} >= set(contract.TOPICS)
    for topic, (published, recorded) in counts.items():
        assert recorded == published > 0, topic
    # run.json's counts against another reader's (the mcap library's, every file)
    independent = {}
    for path in sorted(glob.glob(os.path.join(bag, '*.mcap'))):
        with open(path, 'rb') as stream:
            for _, channel, _ in make_reader(stream).iter_messages():
                independent[channel.topic] = independent.get(channel.topic, 0) + 1
    assert run['bag_messages'] == independent


def test_timestamps_are_monotonic_and_contents_equal_the_offline_run(recorded_run):
    bag, _, period, duration = recorded_run
    by_topic = _messages(bag)
    for topic, messages in by_topic.items():
        assert np.all(np.diff([m.log_time_ns for m in messages]) >= 0), topic
    state = decode_columns(contract.STATE.type_name, [m.data for m in by_topic['/uwr/state']])
    stamps = state['header.stamp.sec'].astype(np.int64) * 10**9 + state['header.stamp.nanosec']
    assert np.all(np.diff(stamps) >= 0)
    offline = run_experiment(ExperimentConfig(control_period=period,
                                              duration=duration)).trace
    record = load_loop(bag)
    assert record.steps == len(offline['x']) == round(duration / period)
    for column in ('x', 'omega_ref', 'x_d'):  # to the last bit
        np.testing.assert_array_equal(record.columns[column], offline[column], err_msg=column)


def test_analysis_of_the_bag_gives_the_runs_metrics(recorded_run, tmp_path):
    bag, run, period, duration = recorded_run
    done = subprocess.run([console_script('uwr_analyze'), bag, '--csv', str(tmp_path / 't.csv'),
                           '--plot', str(tmp_path / 't.png')], capture_output=True, text=True,
                          timeout=120)
    assert done.returncode == 0, done.stderr
    metrics = json.loads(done.stdout)
    # the launcher's own figures, and the offline run's (lockstep equals it to the last bit)
    offline = run_experiment(ExperimentConfig(control_period=period, duration=duration))
    assert metrics == run['metrics'] == offline.metrics
    assert (tmp_path / 't.png').stat().st_size > 10_000
    assert len((tmp_path / 't.csv').read_text().splitlines()) == metrics['steps'] + 1


def test_regression_replays_the_commands_bit_for_bit(recorded_run):
    bag = recorded_run[0]
    same = subprocess.run([console_script('uwr_regress'), bag], capture_output=True,
                          text=True, timeout=120)
    assert same.returncode == 0, same.stderr
    report = json.loads(same.stdout)
    assert report['bit_for_bit'] and report['compared'] == report['equal'] > 100
    changed = subprocess.run([console_script('uwr_regress'), bag, '-p', 'h=0.5'],
                             capture_output=True, text=True, timeout=120)
    assert changed.returncode == 1
    report = json.loads(changed.stdout)
    assert report['mismatched'] > 0 and report['max_abs_difference'] > 0
    assert 'commands differ, max |difference|' in changed.stderr


def test_regress_reads_params_files_as_the_run_read_them(recorded_run, tmp_path, capsys):
    """The run's own file replays bit for bit; a `/**/uwr_controller_node` file given after
    it (what uwr_identify writes) applies, controller included; an unknown parameter or node
    is one line naming the nearest valid one, exit 2 (uwr_regress run in this process: the
    console script is run above)."""
    from uwr_bag.regress import main as regress_main
    bag = recorded_run[0]
    config = os.path.join(REPO, 'config', 'uwr.yaml')

    def regress(*arguments):
        code = regress_main([bag, *arguments])
        out, err = capsys.readouterr()
        return subprocess.CompletedProcess(arguments, code, out, err)

    def params(name, text):
        (tmp_path / name).write_text(text)
        return str(tmp_path / name)

    assert regress('--params', config).returncode == 0
    tuned = params('tuned.yaml', '/**/uwr_controller_node:\n  ros__parameters:\n    h: 0.5\n')
    smc = params('smc.yaml', '/**:\n  ros__parameters:\n    controller: smc\n')
    for extra in (tuned, smc):
        done = regress('--params', config, '--params', extra)
        assert done.returncode == 1 and json.loads(done.stdout)['mismatched'] > 0, extra
    assert json.loads(regress('--params', config, '--params', smc).stdout)['controller'] == 'smc'
    misspelled = params('typo.yaml', '/**/uwr_controler_node:\n  ros__parameters:\n'
                        '    h: 0.5\n')
    for arguments, hint in ((('-p', 's_limit=0.1'), "'s_limit' (did you mean s_lim?)"),
                            (('--params', misspelled), 'did you mean /**/uwr_controller_node?')):
        done = regress(*arguments)
        assert done.returncode == 2 and hint in done.stderr, done.stderr
        assert len(done.stderr.strip().splitlines()) == 1 and not done.stdout


@pytest.mark.slow
def test_record_play_record_gives_the_same_messages(recorded_run, tmp_path):
    bag = recorded_run[0]
    domain = next_domain_id()
    again = tmp_path / 'again'
    recorder = subprocess.Popen([console_script('uwr_recorder'), '--ros-args', '-p',
                                 f'output:={again}'], env=_env(domain),
                                stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        played = subprocess.run([console_script('uwr_player'), bag,
                                 '--wait-for-subscribers', '20'], capture_output=True,
                                text=True, timeout=120, env=_env(domain))
        assert played.returncode == 0, played.stderr
    finally:
        recorder.send_signal(signal.SIGINT)
        output = recorder.communicate(timeout=30)[0]
    assert recorder.returncode == 0 and 'Traceback' not in output
    first, second = _messages(bag), _messages(str(again))
    for topic in contract.TOPICS:
        if topic == contract.DIAGNOSTICS.name:
            continue  # the second recorder adds its own reports
        assert [m.data for m in second[topic]] == [m.data for m in first[topic]], topic


def test_sigkill_loses_at_most_the_open_chunk(tmp_path):
    ros = RosContext()
    bag = tmp_path / 'killed'
    recorder = subprocess.Popen([console_script('uwr_recorder'), '--ros-args', '-p',
                                 f'output:={bag}'], env=_env(ros.domain_id),
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    node = Node('killed_bag_publisher', context=ros.context)
    executor = SingleThreadedExecutor(context=ros.context)
    executor.add_node(node)
    try:
        publisher = node.create_publisher(type(encode_state(0, 0, 0)), contract.STATE.name,
                                          qos_profile(contract.STATE))
        deadline = time.monotonic() + 20
        while publisher.get_subscription_count() < 1:
            assert time.monotonic() < deadline, 'the recorder never subscribed'
            time.sleep(0.05)
        sent_at = []

        def send() -> None:
            publisher.publish(encode_state(len(sent_at) * 1_000_000, 0.0, 0.0))
            sent_at.append(time.monotonic())
            time.sleep(0.001)
        while len(sent_at) < 1500:  # however long a loaded machine takes
            send()
        # then long enough that those 1500 are behind kill - chunk_duration (1 s) - slack
        while time.monotonic() < sent_at[1499] + 1.0 + 0.3 + 0.2:
            send()
        recorder.send_signal(signal.SIGKILL)
        killed = time.monotonic()
        recorder.wait(timeout=10)
    finally:
        if recorder.poll() is None:  # failed before the kill: no recorder left on the domain
            interrupt(recorder)
        executor.shutdown()
        node.destroy_node()
        ros.close()
    reader = BagReader(str(bag))
    kept = [m.data for m in reader.messages([contract.STATE.name])]
    assert not reader.complete
    header = decode_columns(contract.STATE.type_name, kept, ['header'])
    stamps = header['header.stamp.sec'].astype(np.int64) * 10**9 + header['header.stamp.nanosec']
    np.testing.assert_array_equal(stamps, np.arange(len(kept)) * 1_000_000)  # a prefix
    older = sum(1 for t in sent_at if t < killed - 1.0 - 0.3)  # chunk_duration 1 s + slack
    assert len(kept) >= older > 1000
    done = subprocess.run([console_script('uwr_bag'), 'reindex', str(bag)],
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 0 and 'reindexed' in done.stdout, done.stderr
    from rosbags.rosbag2 import Reader
    with Reader(bag) as rosbag:
        states = [c for c in rosbag.connections if c.topic == contract.STATE.name]
        assert sum(1 for _ in rosbag.messages(connections=states)) == len(kept)


def test_all_topics_sigterm_and_the_recorders_own_report(tmp_path):
    """Every topic of the graph recorded; one whose type has no Python class on the
    recorder's machine (a Marker, visualization_msgs hidden from it) is skipped with one
    warning, the rest recorded on."""
    from std_msgs.msg import String
    from visualization_msgs.msg import Marker
    ros = RosContext()
    bag = tmp_path / 'all'
    hider = tmp_path / 'hide'
    hider.mkdir()
    (hider / 'sitecustomize.py').write_text("import sys\nsys.modules['visualization_msgs'] = "
                                            "None\n")
    env = _env(ros.domain_id)
    env['PYTHONPATH'] = os.pathsep.join(filter(None, [str(hider), env.get('PYTHONPATH')]))
    node = Node('chatter', context=ros.context)
    marker = node.create_publisher(Marker, '/marker', 10)
    recorder = subprocess.Popen([console_script('uwr_recorder'), '--ros-args', '-p',
                                 f'output:={bag}', '-p', 'all_topics:=true', '-p',
                                 'discovery_period:=0.1', '-p', 'compression:=lz4'],
                                env=env, stdout=subprocess.PIPE,
                                stderr=subprocess.STDOUT, text=True)
    try:
        marker.publish(Marker())  # in the graph before the recorder starts: found first
        publisher = node.create_publisher(String, '/chatter', 10)
        deadline = time.monotonic() + 20
        while publisher.get_subscription_count() < 1:
            assert time.monotonic() < deadline, 'the recorder never found /chatter'
            time.sleep(0.05)
        reports = []
        node.create_subscription(DiagnosticArray, contract.DIAGNOSTICS.name, lambda m: reports.
                                 extend(s for s in m.status if s.name == 'uwr_recorder: bag'),
                                 qos_profile(contract.DIAGNOSTICS, 'consumer'))
        for index in range(50):
            publisher.publish(String(data=f'hello {index}'))
            time.sleep(0.01)
        # one report of the recorder's own goes out after the last hello: it is in the bag
        sent = time.monotonic()
        executor = SingleThreadedExecutor(context=ros.context)
        executor.add_node(node)
        while not any(int(dict((v.key, v.value) for v in r.values).get(
                'messages_written', 0)) >= 50 for r in reports):
            assert time.monotonic() < sent + 30, 'no report of the recorder'
            executor.spin_once(timeout_sec=0.05)
        executor.shutdown()
    finally:
        recorder.send_signal(signal.SIGTERM)
        output = recorder.communicate(timeout=30)[0]
        node.destroy_node()
        ros.close()
    assert recorder.returncode == 0 and 'Traceback' not in output, output
    assert 'closed: ' in output and '0 dropped' in output
    assert output.count('/marker: not recorded: visualization_msgs/msg/Marker: no Python '
                        'message class') == 1, output
    reader = BagReader(str(bag))
    assert '/marker' not in reader.topics
    store = typestore()
    texts = [store.deserialize_cdr(m.data, m.type).data for m in reader.messages(['/chatter'])]
    assert texts == [f'hello {index}' for index in range(50)]
    assert reader.topics['/chatter'].offered_qos_profiles[0].reliability == 'reliable'
    reports = [status for m in reader.messages([contract.DIAGNOSTICS.name])
               for status in store.deserialize_cdr(m.data, m.type).status
               if status.name == 'uwr_recorder: bag']
    assert reports and {'messages_written', 'dropped', 'lost_in_transport',
                        'topic /chatter'} <= {pair.key for pair in reports[-1].values}
    assert reader.problems == []


def test_log_times_never_go_back_on_a_topic_whatever_order_the_reader_queued(ros, tmp_path):
    """Two writers' samples stamped in two transport threads may reach the recorder a few
    microseconds out of order: each is written in the order taken, at a time not before the
    topic's last (CI saw a /diagnostics bag go back 23 us)."""

    from uwr_bag.nodes.recorder_node import RecorderNode
    from uwr_bag.reader import BagReader
    node = RecorderNode(context=ros.context, parameter_overrides=[
        Parameter('output', value=str(tmp_path / 'bag'))])
    try:
        for topic in ('/diagnostics', '/uwr/controller/status'):
            node.writer.add_topic(topic, contract.TOPICS[topic].type_name)
        taken = [('/diagnostics', 1_000_000, b'\x00\x01\x00\x00' + b'a'),
                 ('/diagnostics', 999_977, b'\x00\x01\x00\x00' + b'b'),  # 23 us back
                 ('/uwr/controller/status', 500, b'\x00\x01\x00\x00' + b'c'),
                 ('/diagnostics', 1_000_100, b'\x00\x01\x00\x00' + b'd')]
        for topic, received, data in taken:
            node._store(topic, data, {'received_timestamp': received,
                                      'source_timestamp': received})
    finally:
        node.destroy_node()
    written = [(m.topic, m.log_time_ns, m.data[-1:]) for m in BagReader(
        str(tmp_path / 'bag')).messages(['/diagnostics'])]
    assert written == [('/diagnostics', 1_000_000, b'a'), ('/diagnostics', 1_000_000, b'b'),
                       ('/diagnostics', 1_000_100, b'd')]
    [status] = BagReader(str(tmp_path / 'bag')).messages(['/uwr/controller/status'])
    assert status.log_time_ns == 500  # per topic: another topic's times are its own


@pytest.mark.parametrize('executor', ['single', 'events'])
def test_a_spun_recorder_writes_every_message_as_it_comes(ros, tmp_path, executor):
    """rclpy's executors never wait on the recorder's subscriptions (its timer takes what
    they hold); the EventsExecutor, which ignores callback groups, hands it each message
    without its info: both ways every message is in the bag, written while it spins."""
    from rclpy.duration import Duration
    from ros_helpers import SpinningExecutor

    from uwr_bag.nodes.recorder_node import RecorderNode
    from uwr_msgs_json.ros.executors import make_executor
    recorder = RecorderNode(context=ros.context, parameter_overrides=[
        Parameter('output', value=str(tmp_path / 'bag'))])
    source = Node('two_topic_source', context=ros.context)
    publishers = [source.create_publisher(DiagnosticArray, contract.DIAGNOSTICS.name,
                                          qos_profile(contract.DIAGNOSTICS)),
                  source.create_publisher(type(encode_state(0, 0.0, 0.0)), contract.STATE.name,
                                          qos_profile(contract.STATE))]
    spinner = SpinningExecutor(make_executor(ros.context, executor))
    spinner.executor.add_node(recorder)
    try:
        assert spinner.wait_for(lambda: all(publisher.get_subscription_count() >= 1
                                            for publisher in publishers), 20)
        sent_at = time.time_ns()
        for index in range(200):
            publishers[0].publish(DiagnosticArray())
            publishers[1].publish(encode_state(index * 10_000_000, 0.001 * index, 0.0))
        for publisher in publishers:
            assert publisher.wait_for_all_acked(Duration(seconds=10))
        assert spinner.wait_for(lambda: recorder.writer.message_count >= 400, 10), \
            recorder.writer.message_count  # written while spinning, not only at close
    finally:
        spinner.stop()
        recorder.destroy_node()
        source.destroy_node()
    assert recorder.dropped == 0 and recorder.failure is None, recorder.failure
    reader = BagReader(str(tmp_path / 'bag'))
    states = list(reader.messages([contract.STATE.name]))
    assert [cdr.decode_state(m.data).stamp_ns for m in states] == [
        i * 10_000_000 for i in range(200)]  # all, in the order sent
    assert reader.scan().topic_counts[contract.DIAGNOSTICS.name] >= 200
    assert all(m.log_time_ns >= sent_at for m in states)


def test_a_publisher_of_incompatible_qos_is_reported_not_silently_unheard(ros, tmp_path):
    """The recorder takes its subscriptions' QoS events itself (in a wait set they would wake
    it on every message): a volatile /uwr/state publisher, which its transient-local
    subscription cannot match, is counted in its report (WARN) and logged."""
    from rclpy.qos import QoSProfile
    from ros_helpers import SpinningExecutor

    from uwr_bag.nodes.recorder_node import DIAGNOSTIC_NAME, RecorderNode
    from uwr_msgs_json.ros.executors import make_executor
    recorder = RecorderNode(context=ros.context, parameter_overrides=[
        Parameter('output', value=str(tmp_path / 'bag'))])
    source = Node('volatile_source', context=ros.context)
    source.create_publisher(type(encode_state(0, 0.0, 0.0)), contract.STATE.name,
                            QoSProfile(depth=10))  # reliable, volatile
    reports = []
    listener = Node('report_listener', context=ros.context)
    listener.create_subscription(
        DiagnosticArray, contract.DIAGNOSTICS.name, lambda message: reports.extend(
            {pair.key: pair.value for pair in status.values} | {'level': status.level}
            for status in message.status if status.name == DIAGNOSTIC_NAME),
        qos_profile(contract.DIAGNOSTICS, 'consumer'))
    spinner = SpinningExecutor(make_executor(ros.context, 'single'))
    for node in (recorder, listener):
        spinner.executor.add_node(node)
    try:
        assert spinner.wait_for(lambda: any(r['incompatible_qos'] == '1' for r in reports), 20)
        assert reports[-1]['level'] == b'\x01' and reports[-1]['publishers /uwr/state'] == '0'
    finally:
        spinner.stop()
        for node in (recorder, source, listener):
            node.destroy_node()


def test_a_namespaced_recorder_writes_what_its_subscriptions_hold_at_close(ros, tmp_path):
    """In a loop's namespace the bag's names are the loop's (/robot1/uwr/state): what the
    subscriptions still hold at close goes in under those too (it was written under the
    contract's names, refused as unregistered, and everything after it dropped)."""
    from rclpy.duration import Duration

    from uwr_bag.nodes.recorder_node import RecorderNode
    from uwr_sim.node_set import namespace_remaps
    remaps = [item for source, target in namespace_remaps('robot1')
              for item in ('-r', f'{source}:={target}')]
    recorder = RecorderNode(context=ros.context, namespace='/robot1',
                            cli_args=['--ros-args', *remaps], parameter_overrides=[
                                Parameter('output', value=str(tmp_path / 'bag'))])
    source = Node('namespaced_source', context=ros.context, namespace='/robot1')
    publishers = {contract.DIAGNOSTICS: source.create_publisher(
                      DiagnosticArray, '/robot1/diagnostics', qos_profile(contract.DIAGNOSTICS)),
                  contract.STATE: source.create_publisher(
                      type(encode_state(0, 0.0, 0.0)), 'uwr/state', qos_profile(contract.STATE))}
    try:
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline and not all(
                publisher.get_subscription_count() >= 1 for publisher in publishers.values()):
            time.sleep(0.01)
        for index in range(5):
            publishers[contract.DIAGNOSTICS].publish(DiagnosticArray())
            publishers[contract.STATE].publish(encode_state(index, 0.1 * index, 0.0))
        for publisher in publishers.values():
            assert publisher.wait_for_all_acked(Duration(seconds=10))
    finally:
        recorder.destroy_node()  # never spun: the ten messages wait in its subscriptions
        source.destroy_node()
    assert recorder.dropped == 0 and recorder.failure is None, recorder.failure
    counts = BagReader(str(tmp_path / 'bag')).scan().topic_counts
    assert counts['/robot1/diagnostics'] >= 5 and counts['/robot1/uwr/state'] == 5, counts
