"""uwr_bag without DDS: writer, reader, metadata, decoder, reindex, bad input to the CLIs."""

import hashlib
import os
import subprocess

from conftest import console_script
from mcap.reader import make_reader
import numpy as np
import pytest
from rosbags.rosbag2 import Reader as RosbagsReader
import yaml

from uwr_bag.cli import reindex
from uwr_bag.decode import decode_columns
from uwr_bag.errors import BagError
from uwr_bag.metadata import QosProfile, dump_metadata, parse_metadata
from uwr_bag.msgdefs import message_definition, serialize, typestore
from uwr_bag.reader import BagReader
from uwr_bag.writer import BagWriter, WriterOptions
from uwr_control.trajectory import CosinePath
from uwr_msgs_json import contract
from uwr_msgs_json.ros.messages import (
    encode_clock,
    encode_command,
    encode_reference,
    encode_state,
    encode_thrust,
    encode_thruster_state,
)

STEPS = 300
PER_STEP = 6  # messages contract_messages() gives each step
PERIOD_NS = 10_000_000
def contract_objects():
    """(topic, rclpy message) for a small lockstep-like loop, in publishing order."""
    path = CosinePath()
    offsets = [j * PERIOD_NS for j in range(10)]
    for step in range(STEPS):
        stamp = step * PERIOD_NS
        yield from (
            (contract.CLOCK.name, encode_clock(stamp)),
            (contract.STATE.name, encode_state(stamp, 1e-3 * step, 0.5)),
            (contract.THRUSTER_STATE.name, encode_thruster_state(stamp, 10.0 + step)),
            (contract.THRUST.name, encode_thrust(stamp, 0.1 * step)),
            (contract.REFERENCE.name, encode_reference(
                stamp, offsets, [path.sample((stamp + o) * 1e-9) for o in offsets])),
            (contract.COMMAND.name, encode_command(stamp, -50.0 + step)))


def contract_messages():
    """(topic, CDR bytes) for a small lockstep-like loop, in publishing order."""
    for topic, message in contract_objects():
        yield topic, serialize(message, contract.TOPICS[topic].type_name)


def write_bag(path, options=None, close=True):
    """A bag of contract_messages() at 1 ms log-time spacing; returns the writer."""
    writer = BagWriter(str(path), options or WriterOptions())
    for spec in contract.TOPICS.values():
        writer.add_topic(spec.name, spec.type_name, [QosProfile(depth=spec.qos.depth)])
    for index, (topic, data) in enumerate(contract_messages()):
        writer.write(topic, 1_000_000_000 + index * 1_000_000, data)
    if close:
        writer.close()
    return writer


def digest(folder) -> dict:
    """sha256 of every file under folder."""
    return {str(path): hashlib.sha256(path.read_bytes()).hexdigest()
            for path in sorted(folder.rglob('*')) if path.is_file()}


def test_bag_opens_with_rosbags_and_mcap_and_metadata_agrees(tmp_path):
    write_bag(tmp_path / 'bag')
    expected = {}
    for topic, data in contract_messages():
        expected.setdefault(topic, []).append(data)
    meta = parse_metadata((tmp_path / 'bag' / 'metadata.yaml').read_text())
    assert meta.version == 9 and meta.storage_identifier == 'mcap'
    assert meta.message_count == PER_STEP * STEPS
    assert {t.name: t.message_count for t in meta.topics} == {
        name: len(expected.get(name, [])) for name in contract.TOPICS}
    store = typestore()
    with RosbagsReader(tmp_path / 'bag') as bag:
        assert bag.message_count == meta.message_count
        assert bag.duration == meta.duration_ns + 1  # rosbags counts the end inclusively
        assert {c.topic: c.msgtype for c in bag.connections} == {
            spec.name: spec.type_name for spec in contract.TOPICS.values()}
        seen = {}
        for connection, _, raw in bag.messages():
            store.deserialize_cdr(raw, connection.msgtype)  # every message decodes
            seen.setdefault(connection.topic, []).append(bytes(raw))
    assert seen == expected
    with open(tmp_path / 'bag' / 'bag_0.mcap', 'rb') as stream:
        reader = make_reader(stream)
        summary = reader.get_summary()
        assert summary.statistics.message_count == meta.message_count
        assert reader.get_header().profile == 'ros2'
        for schema in summary.schemas.values():
            assert schema.encoding == 'ros2msg'
            assert schema.data == message_definition(schema.name)[1]
        for channel in summary.channels.values():
            assert channel.message_encoding == 'cdr'
            assert channel.metadata['topic_type_hash'].startswith('RIHS01_')
        assert sum(1 for _ in reader.iter_messages()) == meta.message_count
        assert [m.name for m in reader.iter_metadata()] == ['rosbag2']


def test_the_metadata_times_are_the_messages_log_times_per_file_and_in_all(tmp_path):
    """metadata.yaml's starting_time and duration (of the bag and of each file), and the
    rosbag2 record embedded in each .mcap, equal the log times of the messages each holds
    as the mcap reader reads them (a writer that divided the durations by 1000 passed every
    other bag test). Irregular times, split into several files."""
    rng = np.random.default_rng(7)
    times = 1_700_000_000_000_000_000 + np.cumsum(rng.integers(1, 40_000_000, 300))
    writer = BagWriter(str(tmp_path / 'bag'), WriterOptions(split_duration=2.0))
    for spec in contract.TOPICS.values():
        writer.add_topic(spec.name, spec.type_name, [QosProfile(depth=spec.qos.depth)])
    messages = list(contract_messages())
    for index, log_time in enumerate(times):
        topic, data = messages[index % len(messages)]
        writer.write(topic, int(log_time), data)
    writer.close()
    document = yaml.safe_load((tmp_path / 'bag' / 'metadata.yaml').read_text())
    info = document['rosbag2_bagfile_information']
    files = info['files']
    assert len(files) >= 3
    every = []
    for entry in files:
        with open(tmp_path / 'bag' / entry['path'], 'rb') as stream:
            reader = make_reader(stream)
            logged = [message.log_time for _, _, message in reader.iter_messages()]
            [record] = [r for r in reader.iter_metadata() if r.name == 'rosbag2']
        every += logged
        assert entry['starting_time']['nanoseconds_since_epoch'] == min(logged)
        assert entry['duration']['nanoseconds'] == max(logged) - min(logged)
        assert entry['message_count'] == len(logged)
        embedded = yaml.safe_load(record.metadata['serialized_metadata'])
        # the record holds the bag as it stood when this file was finished
        assert embedded['starting_time']['nanoseconds_since_epoch'] == int(times[0])
        assert embedded['duration']['nanoseconds'] == max(logged) - int(times[0])
        assert embedded['message_count'] == len(every)
    assert sorted(every) == [int(t) for t in times]
    assert info['starting_time']['nanoseconds_since_epoch'] == int(times[0])
    assert info['duration']['nanoseconds'] == int(times[-1] - times[0])
    assert info['message_count'] == len(times)


def test_metadata_round_trips_and_rejects_garbage():
    writer_info = parse_metadata(dump_metadata(parse_metadata(dump_metadata(
        _sample_info()))))
    assert writer_info == _sample_info()
    with pytest.raises(BagError, match='not rosbag2 metadata'):
        parse_metadata('just: text')
    with pytest.raises(BagError, match='version 99 is not supported'):
        parse_metadata(dump_metadata(_sample_info()).replace('version: 9', 'version: 99'))


def _sample_info():
    from uwr_bag.metadata import BagInfo, FileInfo, TopicInfo
    return BagInfo(topics=(TopicInfo('/a', 'std_msgs/msg/String', (QosProfile(),), 'RIHS01_x',
                                     3),),
                   files=(FileInfo('a_0.mcap', 5, 10, 3),), starting_time_ns=5, duration_ns=10,
                   message_count=3, custom_data={'k': 'v'})


@pytest.mark.parametrize('compression', ['zstd', 'lz4', 'none'])
def test_split_by_size_and_every_compression(tmp_path, compression):
    options = WriterOptions(compression=compression, chunk_size=4096, split_size=64 * 1024)
    info = write_bag(tmp_path / 'bag', options).info()
    assert len(info.files) > 1
    assert sum(item.message_count for item in info.files) == PER_STEP * STEPS
    reader = BagReader(str(tmp_path / 'bag'))
    assert [m.data for m in reader.messages()] == [d for _, d in contract_messages()]
    assert reader.problems == []


def test_writer_refuses_bad_options_and_existing_bags(tmp_path):
    with pytest.raises(BagError, match='compression must be one of'):
        WriterOptions(compression='gzip')
    with pytest.raises(BagError, match='chunk_duration'):
        WriterOptions(chunk_duration=0.0)
    (tmp_path / 'taken').mkdir()
    with pytest.raises(BagError, match='already exists'):
        BagWriter(str(tmp_path / 'taken'))
    writer = BagWriter(str(tmp_path / 'bag'))
    with pytest.raises(BagError, match='no message definition'):
        writer.add_topic('/x', 'no_such_pkg/msg/Nothing')
    with pytest.raises(BagError, match='not a registered topic'):
        writer.write('/y', 0, b'')


@pytest.mark.parametrize('type_name,topic', [(s.type_name, s.name) for s in (
    contract.STATE, contract.THRUSTER_STATE, contract.THRUST, contract.REFERENCE,
    contract.COMMAND, contract.CLOCK)])
def test_fast_decoder_equals_rosbags(type_name, topic):
    messages = [data for name, data in contract_messages() if name == topic]
    columns = decode_columns(type_name, messages)
    store = typestore()
    for index in (0, 1, len(messages) - 1):
        generic = store.deserialize_cdr(messages[index], type_name)
        for path, column in columns.items():
            value = _attribute(generic, path)
            np.testing.assert_array_equal(np.asarray(column[index]), np.asarray(value), path)


def _attribute(message, path):
    value = message
    for part in path.split('.'):
        if '[' in part:
            name, index = part[:-1].split('[')
            value = getattr(value, name)[int(index)]
        else:
            value = getattr(value, part)
    return value


def test_fast_decoder_groups_lengths_and_refuses_a_changing_layout():
    commands = [serialize(encode_command(i, float(i)), contract.COMMAND.type_name)
                for i in range(5)]
    watchdog = encode_command(99, 0.0)
    watchdog.header.frame_id = contract.WATCHDOG_FRAME_ID
    mixed = [*commands[:2], serialize(watchdog, contract.COMMAND.type_name), *commands[2:]]
    columns = decode_columns(contract.COMMAND.type_name, mixed, ['header', 'velocity'])
    assert list(columns['header.frame_id']).count(contract.WATCHDOG_FRAME_ID) == 1
    np.testing.assert_array_equal(columns['velocity'][:, 0], [0, 1, 0, 2, 3, 4])
    changing = encode_command(7, 1.0)
    changing.velocity = [1.0, 2.0]
    changing.name = ['main_thruster', 'b']
    with pytest.raises(BagError, match='not fixed-layout'):
        decode_columns(contract.COMMAND.type_name,
                       [commands[0], serialize(changing, contract.COMMAND.type_name)],
                       ['velocity'])


def test_crashed_bag_reads_to_its_last_chunk_and_reindexes(tmp_path):
    writer = write_bag(tmp_path / 'bag', WriterOptions(chunk_size=8192), close=False)
    writer.flush()
    kept = writer.message_count
    writer.write(contract.CLOCK.name, 9_000_000_000,
                 serialize(encode_clock(0), contract.CLOCK.type_name))
    writer._file.stream.flush()  # the open chunk never reaches the file: a crash loses it
    # and the kill lands while the last message index is being written:
    os.truncate(writer._file.stream.name, os.path.getsize(writer._file.stream.name) - 3)
    reader = BagReader(str(tmp_path / 'bag'))
    assert sum(1 for _ in reader.messages()) == kept  # every message of a closed chunk
    assert not reader.complete and 'metadata.yaml missing' in reader.problems[0]
    salvaged = sum(1 for _ in reader.messages())
    text = reindex(str(tmp_path / 'bag'))
    assert f'reindexed {salvaged} messages' in text
    with RosbagsReader(tmp_path / 'bag') as bag:
        assert bag.message_count == salvaged
    assert BagReader(str(tmp_path / 'bag')).scan().problems == []
    assert reindex(str(tmp_path / 'bag')).endswith('intact, nothing to do')


BAD_INPUTS = ['missing', 'foreign', 'truncated', 'foreign_dir']


def make_bad(tmp_path, kind):
    """A bad bag path of the given kind."""
    if kind == 'missing':
        return tmp_path / 'nothing-here'
    if kind == 'foreign':
        path = tmp_path / 'notes.mcap'
        path.write_text('this is not an MCAP file\n')
        return path
    if kind == 'foreign_dir':
        path = tmp_path / 'folder'
        path.mkdir()
        (path / 'readme.txt').write_text('hello')
        return path
    write_bag(tmp_path / 'bag')
    data = tmp_path / 'bag' / 'bag_0.mcap'
    os.truncate(data, os.path.getsize(data) // 2)
    return tmp_path / 'bag'


@pytest.mark.parametrize('kind', BAD_INPUTS)
@pytest.mark.parametrize('program', ['uwr_analyze', 'uwr_player', 'uwr_identify'])
def test_bad_input_is_one_line_exit_2_and_nothing_written(tmp_path, program, kind):
    bad = make_bad(tmp_path, kind)
    before = digest(tmp_path)
    extra = {'uwr_analyze': ['--csv', str(tmp_path / 'out.csv'), '--plot',
                             str(tmp_path / 'out.png')],
             'uwr_identify': ['--out', str(tmp_path / 'identified.yaml')]}.get(program, [])
    done = subprocess.run([console_script(program), str(bad), *extra], capture_output=True,
                          text=True, timeout=60)
    assert done.returncode == 2, done.stderr
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f'{program}: error: '), done.stderr
    assert digest(tmp_path) == before


def test_split_by_duration(tmp_path):
    options = WriterOptions(split_duration=0.4)  # contract_messages() spans 1.8 s of log time
    info = write_bag(tmp_path / 'bag', options).info()
    assert len(info.files) == 5
    assert all(item.duration_ns < 0.4e9 for item in info.files)
    assert [item.path for item in info.files] == [f'bag_{i}.mcap' for i in range(5)]
    with RosbagsReader(tmp_path / 'bag') as bag:
        assert bag.message_count == PER_STEP * STEPS


@pytest.mark.parametrize('burst', ['early', 'late'])
def test_regression_survives_a_recorder_that_took_a_burst_of_references(tmp_path, burst):
    """A loaded recorder writes each subscription's backlog in a burst: here 150 references
    reach the bag before the 150 states (and commands) they precede, or after them. The
    replay is still bit for bit, every command replayed (CI found 389 of 2000, then 93 of
    2000, not replayed)."""
    import json

    from uwr_sim.closed_loop import ExperimentConfig, run_experiment
    trace = run_experiment(ExperimentConfig(duration=4.0)).trace  # the loop, offline
    path = CosinePath()
    offsets = [j * PERIOD_NS for j in range(10)]
    steps = len(trace['x'])
    writer = BagWriter(str(tmp_path / 'burst'))
    for spec in (contract.STATE, contract.REFERENCE, contract.COMMAND):
        writer.add_topic(spec.name, spec.type_name, [QosProfile(depth=spec.qos.depth)])
    by_log_time = []
    for k in range(steps):
        stamp = k * PERIOD_NS
        in_burst = 100 <= k < 250  # these references come 150 steps early or late in the bag
        log = 1_000_000_000 + stamp * 10
        edge = (100 if burst == 'early' else 250) * PERIOD_NS * 10
        reference_log = 1_000_000_000 + edge + k * 3 + 3 if in_burst else log
        by_log_time += [
            (reference_log, contract.REFERENCE, encode_reference(stamp, offsets, [
                path.sample((stamp + o) * 1e-9) for o in offsets])),
            (log + 1, contract.STATE, encode_state(stamp, trace['x'][k], trace['xdot'][k])),
            (log + 2, contract.COMMAND, encode_command(stamp, trace['omega_ref'][k]))]
    for log, spec, message in sorted(by_log_time, key=lambda item: item[0]):
        writer.write(spec.name, log, serialize(message, spec.type_name))
    writer.close()
    done = subprocess.run([console_script('uwr_regress'), str(tmp_path / 'burst')],
                          capture_output=True, text=True, timeout=120)
    report = json.loads(done.stdout)
    assert done.returncode == 0, done.stderr
    assert report['compared'] == report['equal'] == steps and report['not_replayed'] == 0


def _loop_bag(path, edit):
    """A bag of contract_objects(), each (topic, message) passed through edit first (None:
    left out)."""
    writer = BagWriter(str(path), WriterOptions())
    for spec in contract.TOPICS.values():
        writer.add_topic(spec.name, spec.type_name, [QosProfile(depth=spec.qos.depth)])
    for index, item in enumerate(contract_objects()):
        edited = edit(*item)
        if edited is not None:
            topic, message = edited
            writer.write(topic, 1_000_000_000 + index * 1_000_000,
                         serialize(message, contract.TOPICS[topic].type_name))
    writer.close()
    return str(path)


def test_the_analysis_reads_each_message_by_the_nodes_rules(tmp_path):
    """The joint is found by name, a message the nodes would refuse is refused (and counted),
    and a bag from before 0.2 (F_T in the joint's effort, no thrust topic) still gives F_T."""
    from uwr_bag.analysis import load_loop

    def edit(topic, message):
        stamp = message.header.stamp.nanosec + message.header.stamp.sec * 1_000_000_000 \
            if hasattr(message, 'header') else None
        if topic == contract.COMMAND.name:  # another joint listed first
            message.name = ['pan', contract.THRUSTER_JOINT]
            message.velocity = [999.0, *message.velocity]
        if topic == contract.STATE.name and stamp == 7 * PERIOD_NS:
            message.pose.pose.position.y = float('nan')  # the nodes refuse the whole message
        if topic == contract.THRUSTER_STATE.name:
            message.effort = [0.1 * (stamp // PERIOD_NS)]  # where 0.1 kept F_T
        return None if topic == contract.THRUST.name else (topic, message)
    record = load_loop(_loop_bag(tmp_path / 'bag', edit))
    over = [step for step in range(STEPS) if -50.0 + step > 210.0]  # beyond the motor limit
    hot = [step for step in range(STEPS) if 10.0 + step > 210.0]
    assert record.refused == {contract.STATE.name: 1, contract.COMMAND.name: len(over),
                              contract.THRUSTER_STATE.name: len(hot)}
    steps = np.round(record.columns['t'] / (PERIOD_NS * 1e-9)).astype(int)
    assert steps.tolist() == [s for s in range(STEPS) if s != 7 and s not in over]
    assert record.columns['omega_ref'].tolist() == (-50.0 + steps).tolist()
    valid = steps <= 200
    assert record.columns['omega'][valid].tolist() == (10.0 + steps[valid]).tolist()
    assert np.isnan(record.columns['omega'][~valid]).all()
    assert np.allclose(record.columns['thrust_force'][valid], 0.1 * steps[valid])


def test_info_says_which_clock_its_times_are_and_the_start_as_a_date(tmp_path):
    from uwr_bag.cli import _utc, info_text
    write_bag(tmp_path / 'bag')
    lines = dict(line.split(':', 1) for line in info_text(str(tmp_path / 'bag')).splitlines()
                 if line[:1].isupper() and ':' in line)
    assert "of receive time (the recorder's wall clock" in lines['Duration']
    assert lines['Start'].strip().endswith('s since the epoch)') and ' UTC (' in lines['Start']
    assert _utc(1_798_000_000_123_456_789) == '2026-12-23 04:26:40.123456789 UTC'
    assert _utc(10 ** 30) == '?'  # past the calendar: no traceback


def test_a_loops_plot_breaks_at_the_gaps_of_its_samples():
    """Samples 2 s apart in a 100 Hz loop (disarmed): a gap, a NaN row inside it (so the
    line breaks), and nothing else moved."""
    from uwr_bag.analysis import broken_at_gaps, sample_gaps
    t = np.r_[np.arange(100) * 0.01, 3.0 + np.arange(100) * 0.01]
    assert sample_gaps(t) == [(t[99], 3.0)] and sample_gaps(t[:100]) == []
    broken, columns = broken_at_gaps(t, {'x': 2.0 * t})
    assert len(broken) == 201 and t[99] < broken[100] < 3.0 and np.isnan(columns['x'][100])
    assert np.array_equal(np.delete(broken, 100), t)
    assert np.array_equal(np.delete(columns['x'], 100), 2.0 * t)
