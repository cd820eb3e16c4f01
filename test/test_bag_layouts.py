"""Bags as rosbag2 itself writes them, in every metadata layout it has used (versions 4 to
9), built from rosbag2's own encoder rules (rosbag2_storage yaml.hpp and qos.cpp,
rosbag2_storage_mcap): the embedded `rosbag2` record, QoS enums as integers (<= 8),
{sec, nsec} durations with Foxy's infinities, no metadata.yaml, several files."""

import subprocess

from conftest import console_script
from mcap.reader import make_reader
from mcap.writer import Writer
import pytest
from test_bag import write_bag
import yaml

from uwr_bag.metadata import INFINITE_NS, parse_metadata
from uwr_bag.msgdefs import message_definition, serialize
from uwr_bag.reader import BagReader, check_intact
from uwr_msgs_json import contract
from uwr_msgs_json.ros.messages import encode_state

# What rosbag2's convert<BagMetadata>::decode reads for version 9 (yaml.hpp), per level.
REQUIRED_V9 = {'version', 'storage_identifier', 'duration', 'starting_time', 'message_count',
               'topics_with_message_count', 'compression_format', 'compression_mode',
               'relative_file_paths', 'files', 'custom_data', 'ros_distro'}
TOPIC_V9 = {'name', 'type', 'serialization_format', 'offered_qos_profiles',
            'type_description_hash'}
FILE_V9 = {'path', 'starting_time', 'duration', 'message_count'}


def test_the_embedded_record_is_the_bare_map_of_metadata_yaml(tmp_path):
    write_bag(tmp_path / 'bag')
    outer = yaml.safe_load((tmp_path / 'bag' / 'metadata.yaml').read_text())
    assert list(outer) == ['rosbag2_bagfile_information']  # metadata.yaml: wrapped
    with open(tmp_path / 'bag' / 'bag_0.mcap', 'rb') as stream:
        records = [item for item in make_reader(stream).iter_metadata()
                   if item.name == 'rosbag2']
    assert len(records) == 1 and set(records[0].metadata) == {'serialized_metadata',
                                                              'ROS_DISTRO'}
    assert records[0].metadata['ROS_DISTRO'] == 'jazzy'
    embedded = yaml.safe_load(records[0].metadata['serialized_metadata'])  # YAML::Load
    assert embedded == outer['rosbag2_bagfile_information']  # the record: bare, field for field
    assert REQUIRED_V9 <= set(embedded) and embedded['version'] == 9
    assert set(embedded['duration']) == {'nanoseconds'}
    assert set(embedded['starting_time']) == {'nanoseconds_since_epoch'}
    for topic in embedded['topics_with_message_count']:
        assert TOPIC_V9 <= set(topic['topic_metadata']) and 'message_count' in topic
        assert isinstance(topic['topic_metadata']['offered_qos_profiles'], list)  # v9
    assert all(FILE_V9 <= set(item) for item in embedded['files'])


def _qos(version: int) -> list:
    """One offered profile as rosbag2 encodes it for version (qos.cpp): ints up to 8."""
    def policy(name, value):
        return name if version >= 9 else value
    return [{'history': policy('keep_last', 1), 'depth': 10,
             'reliability': policy('reliable', 1), 'durability': policy('transient_local', 1),
             'deadline': {'sec': 0, 'nsec': 0},
             'lifespan': {'sec': 2147483647, 'nsec': 4294967295},  # Fast DDS, Foxy: infinite
             'liveliness': policy('automatic', 1),
             'liveliness_lease_duration': {'sec': 9223372036, 'nsec': 854775807},
             'avoid_ros_namespace_conventions': False}]


def _write_rosbag2_bag(folder, version: int, files: int = 2, metadata_file: bool = True):
    """A bag of /uwr/state in `files` .mcap files, laid out as rosbag2 writes version."""
    folder.mkdir()
    qos = _qos(version)
    channel_qos = yaml.safe_dump(qos)  # the channel metadata holds the YAML text
    names, infos, total = [], [], 0
    for index in range(files):
        name = f'{folder.name}_{index}.mcap'
        with open(folder / name, 'wb') as stream:
            writer = Writer(stream)
            writer.start(profile='ros2', library='rosbag2 test')
            schema = writer.register_schema(contract.STATE.type_name, 'ros2msg',
                                            message_definition(contract.STATE.type_name)[1])
            channel = writer.register_channel(contract.STATE.name, 'cdr', schema, {
                'offered_qos_profiles': channel_qos, 'topic_type_hash': ''})
            for k in range(5):
                stamp = (index * 5 + k) * 10_000_000
                writer.add_message(channel, 1_000_000_000 + stamp, serialize(
                    encode_state(stamp, 0.001 * k, 0.0), contract.STATE.type_name),
                    1_000_000_000 + stamp)
            writer.finish()
        names.append(name)
        start_ns = 1_000_000_000 + index * 50_000_000
        infos.append({'path': name, 'starting_time': {'nanoseconds_since_epoch': start_ns},
                      'duration': {'nanoseconds': 40_000_000}, 'message_count': 5})
        total += 5
    topic = {'name': contract.STATE.name, 'type': contract.STATE.type_name,
             'serialization_format': 'cdr',
             'offered_qos_profiles': qos if version >= 9 else channel_qos}
    if version >= 7:
        topic['type_description_hash'] = ''
    body = {'version': version, 'storage_identifier': 'mcap',
            'duration': {'nanoseconds': files * 50_000_000 - 10_000_000},
            'starting_time': {'nanoseconds_since_epoch': 1_000_000_000},
            'message_count': total,
            'topics_with_message_count': [{'topic_metadata': topic, 'message_count': total}],
            'compression_format': '', 'compression_mode': '', 'relative_file_paths': names}
    if version >= 5:
        body['files'] = infos
    if version >= 6:
        body['custom_data'] = {'robot': 'uwr'}
    if version >= 8:
        body['ros_distro'] = 'jazzy' if version >= 9 else 'iron'
    if metadata_file:
        (folder / 'metadata.yaml').write_text(yaml.safe_dump(
            {'rosbag2_bagfile_information': body}))
    return body


@pytest.mark.parametrize('version', [4, 5, 6, 7, 8, 9])
def test_bags_of_every_metadata_version_open_and_read(tmp_path, version):
    body = _write_rosbag2_bag(tmp_path / 'bag', version)
    info = parse_metadata((tmp_path / 'bag' / 'metadata.yaml').read_text())
    assert info.version == version and info.message_count == 10
    [profile] = info.topic(contract.STATE.name).offered_qos_profiles
    assert (profile.history, profile.reliability, profile.durability, profile.liveliness) == (
        'keep_last', 'reliable', 'transient_local', 'automatic')
    assert profile.lifespan_ns == profile.liveliness_lease_duration_ns == INFINITE_NS
    reader = check_intact(BagReader(str(tmp_path / 'bag')).scan())
    assert reader.problems == [] and reader.complete
    assert len(reader.files) == 2 and sum(1 for _ in reader.messages()) == 10
    assert reader.topics[contract.STATE.name].offered_qos_profiles == (profile,)
    assert reader.metadata.custom_data == body.get('custom_data', {})
    done = subprocess.run([console_script('uwr_bag'), 'info', str(tmp_path / 'bag')],
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 0 and contract.STATE.name in done.stdout, done.stderr


def test_a_bag_without_metadata_yaml_reads_its_embedded_record(tmp_path):
    write_bag(tmp_path / 'bag')
    (tmp_path / 'bag' / 'metadata.yaml').unlink()  # copied without it, as rosbag2 users do
    reader = check_intact(BagReader(str(tmp_path / 'bag')).scan())
    assert reader.metadata is not None and reader.metadata.version == 9
    assert reader.problems == [] and reader.complete
    single = BagReader(str(tmp_path / 'bag' / 'bag_0.mcap')).scan()  # the file alone
    assert single.problems == [] and single.topics.keys() == reader.topics.keys()


def test_a_bag_without_any_metadata_reads_from_its_files(tmp_path):
    _write_rosbag2_bag(tmp_path / 'bag', 9, files=3, metadata_file=False)  # no record either
    reader = BagReader(str(tmp_path / 'bag')).scan()
    assert reader.metadata is None and len(reader.files) == 3
    assert sum(1 for _ in reader.messages()) == 15
    assert [p for p in reader.problems if 'metadata.yaml missing' in p]


@pytest.mark.parametrize('bad', [
    {'history': 7}, {'reliability': 'sometimes'}, {'depth': -1},
    {'deadline': {'sec': 1}}, {'lifespan': {'sec': -1, 'nsec': 0}}, {'durability': None}])
def test_bad_qos_in_old_layouts_is_one_clear_refusal(tmp_path, bad):
    from uwr_bag.errors import BagError
    _write_rosbag2_bag(tmp_path / 'bag', 8)
    path = tmp_path / 'bag' / 'metadata.yaml'
    document = yaml.safe_load(path.read_text())
    topic = document['rosbag2_bagfile_information']['topics_with_message_count'][0]
    topic['topic_metadata']['offered_qos_profiles'] = yaml.safe_dump([{**_qos(8)[0], **bad}])
    path.write_text(yaml.safe_dump(document))
    with pytest.raises(BagError, match='offered_qos_profiles|/uwr/state'):
        BagReader(str(tmp_path / 'bag'))


@pytest.mark.parametrize('program', ['uwr_analyze', 'uwr_regress', 'uwr_identify'])
def test_a_bag_without_the_loop_topics_is_one_line_and_exit_2(tmp_path, program):
    from std_msgs.msg import String

    from uwr_bag.metadata import QosProfile
    from uwr_bag.writer import BagWriter
    with BagWriter(str(tmp_path / 'chat')) as writer:
        writer.add_topic('/chatter', 'std_msgs/msg/String', [QosProfile()])
        for index in range(5):
            writer.write('/chatter', 1_000_000_000 + index, serialize(
                String(data='hello'), 'std_msgs/msg/String'))
    done = subprocess.run([console_script(program), str(tmp_path / 'chat')],
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 2 and done.stdout == ''
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and 'no closed loop recorded' in lines[0], done.stderr
