"""rosbag2 bag metadata, version 9: the typed contract, dump and parse.

The layout is what rosbag2 on Jazzy writes: metadata.yaml wraps the map in
`rosbag2_bagfile_information:` (rosbag2_storage's MetadataIo), while the `rosbag2` metadata
record inside each .mcap holds the bare map as `serialized_metadata` (rosbag2_storage_mcap
dumps `convert<BagMetadata>::encode` and loads it back with `decode`), beside `ROS_DISTRO`.
Offered QoS profiles are lists of mappings in version 9; versions 4 to 8 (also read here)
store them as a YAML string with the policies as rmw enum integers (qos.cpp). QoS durations
are {sec, nsec}; the "infinite" values of Foxy's RMWs mean infinite.
"""

from dataclasses import dataclass, field
from typing import Dict, List, Optional, Tuple

import yaml

from uwr_bag.errors import BagError

__all__ = ['VERSION', 'INFINITE_NS', 'QosProfile', 'TopicInfo', 'FileInfo', 'BagInfo',
           'dump_metadata', 'parse_metadata', 'metadata_map', 'dump_embedded_metadata',
           'parse_embedded_metadata', 'EMBEDDED_RECORD', 'qos_to_yaml', 'qos_from_yaml']

VERSION = 9
INFINITE_NS = 2 ** 63 - 1  # RMW_DURATION_INFINITE
WRAPPER = 'rosbag2_bagfile_information'
#: The MCAP metadata record rosbag2_storage_mcap writes and reads, and its keys.
EMBEDDED_RECORD = 'rosbag2'
EMBEDDED_KEY = 'serialized_metadata'
# {sec, nsec} values Foxy's RMWs used for "infinite" (rosbag2_storage/qos.cpp maps them too)
FOXY_INFINITE = {(0x7FFFFFFF, 0xFFFFFFFF), (0x7FFFFFFF, 0x7FFFFFFF),
                 (INFINITE_NS // 1_000_000_000, INFINITE_NS % 1_000_000_000)}
HISTORIES = ('system_default', 'keep_last', 'keep_all', 'unknown')
RELIABILITIES = ('system_default', 'reliable', 'best_effort', 'unknown', 'best_available')
DURABILITIES = ('system_default', 'transient_local', 'volatile', 'unknown', 'best_available')
LIVELINESSES = ('system_default', 'automatic', 'manual_by_node', 'manual_by_topic', 'unknown',
                'best_available')


@dataclass(frozen=True)
class QosProfile:
    """One offered QoS profile, as rosbag2 stores it (durations in ns)."""

    history: str = 'keep_last'
    depth: int = 10
    reliability: str = 'reliable'
    durability: str = 'volatile'
    deadline_ns: int = INFINITE_NS
    lifespan_ns: int = INFINITE_NS
    liveliness: str = 'automatic'
    liveliness_lease_duration_ns: int = INFINITE_NS
    avoid_ros_namespace_conventions: bool = False


@dataclass(frozen=True)
class TopicInfo:
    """A recorded topic: name, type, serialization, offered QoS, type hash, count."""

    name: str
    type: str
    offered_qos_profiles: Tuple[QosProfile, ...] = ()
    type_description_hash: str = ''
    message_count: int = 0
    serialization_format: str = 'cdr'


@dataclass(frozen=True)
class FileInfo:
    """One storage file of the bag."""

    path: str
    starting_time_ns: int
    duration_ns: int
    message_count: int


@dataclass(frozen=True)
class BagInfo:
    """The whole metadata.yaml."""

    topics: Tuple[TopicInfo, ...]
    files: Tuple[FileInfo, ...]
    starting_time_ns: int
    duration_ns: int
    message_count: int
    storage_identifier: str = 'mcap'
    compression_format: str = ''
    compression_mode: str = ''
    custom_data: Dict[str, str] = field(default_factory=dict)
    ros_distro: str = 'jazzy'
    version: int = VERSION

    def topic(self, name: str) -> Optional[TopicInfo]:
        """The topic called name, or None."""
        return next((topic for topic in self.topics if topic.name == name), None)


def _duration(ns: int) -> dict:
    return {'sec': ns // 1_000_000_000, 'nsec': ns % 1_000_000_000}


def qos_to_yaml(profiles) -> List[dict]:
    """QoS profiles as the list of mappings metadata.yaml version 9 holds."""
    return [{'history': p.history, 'depth': p.depth, 'reliability': p.reliability,
             'durability': p.durability, 'deadline': _duration(p.deadline_ns),
             'lifespan': _duration(p.lifespan_ns), 'liveliness': p.liveliness,
             'liveliness_lease_duration': _duration(p.liveliness_lease_duration_ns),
             'avoid_ros_namespace_conventions': p.avoid_ros_namespace_conventions}
            for p in profiles]


def _ns_of(value, where: str) -> int:
    if not isinstance(value, dict) or set(value) != {'sec', 'nsec'}:
        raise BagError(f'{where}: expected {{sec, nsec}}, got {value!r}')
    sec, nsec = _whole(value['sec'], where + '.sec'), _whole(value['nsec'], where + '.nsec')
    if (sec, nsec) in FOXY_INFINITE:
        return INFINITE_NS
    return min(sec * 1_000_000_000 + nsec, INFINITE_NS)


def _whole(value, where: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < 0:
        raise BagError(f'{where}: expected a whole number >= 0, got {value!r}')
    return value


def _choice(value, choices, where: str) -> str:
    """A policy by name, or by its rmw enum value (metadata versions <= 8)."""
    if isinstance(value, int) and not isinstance(value, bool) and 0 <= value < len(choices):
        return choices[value]
    if value not in choices:
        raise BagError(f'{where}: {value!r} is not one of {", ".join(choices)} (or 0 to '
                       f'{len(choices) - 1})')
    return value


def qos_from_yaml(document, where: str = 'offered_qos_profiles') -> Tuple[QosProfile, ...]:
    """Parse QoS profiles from a v9 list, or from the YAML string of versions ≤ 8."""
    if isinstance(document, str):
        try:
            document = yaml.safe_load(document) if document.strip() else []
        except yaml.YAMLError as error:
            raise BagError(f'{where}: not YAML ({error.__class__.__name__})') from None
    if not isinstance(document, list):
        raise BagError(f'{where}: expected a list, got {type(document).__name__}')
    profiles = []
    for index, item in enumerate(document):
        at = f'{where}[{index}]'
        if not isinstance(item, dict):
            raise BagError(f'{at}: expected a mapping')
        try:
            profiles.append(QosProfile(
                history=_choice(item['history'], HISTORIES, at + '.history'),
                depth=_whole(item['depth'], at + '.depth'),
                reliability=_choice(item['reliability'], RELIABILITIES, at + '.reliability'),
                durability=_choice(item['durability'], DURABILITIES, at + '.durability'),
                deadline_ns=_ns_of(item['deadline'], at + '.deadline'),
                lifespan_ns=_ns_of(item['lifespan'], at + '.lifespan'),
                liveliness=_choice(item['liveliness'], LIVELINESSES, at + '.liveliness'),
                liveliness_lease_duration_ns=_ns_of(item['liveliness_lease_duration'],
                                                    at + '.liveliness_lease_duration'),
                avoid_ros_namespace_conventions=bool(item['avoid_ros_namespace_conventions'])))
        except KeyError as missing:
            raise BagError(f'{at}: missing {missing}') from None
    return tuple(profiles)


def metadata_map(info: BagInfo) -> dict:
    """The bag's metadata map, as rosbag2's convert<BagMetadata>::encode lays it out."""
    return {
        'version': info.version,
        'storage_identifier': info.storage_identifier,
        'duration': {'nanoseconds': info.duration_ns},
        'starting_time': {'nanoseconds_since_epoch': info.starting_time_ns},
        'message_count': info.message_count,
        'topics_with_message_count': [
            {'topic_metadata': {'name': topic.name, 'type': topic.type,
                                'serialization_format': topic.serialization_format,
                                'offered_qos_profiles': qos_to_yaml(topic.offered_qos_profiles),
                                'type_description_hash': topic.type_description_hash},
             'message_count': topic.message_count}
            for topic in info.topics],
        'compression_format': info.compression_format,
        'compression_mode': info.compression_mode,
        'relative_file_paths': [item.path for item in info.files],
        'files': [{'path': item.path,
                   'starting_time': {'nanoseconds_since_epoch': item.starting_time_ns},
                   'duration': {'nanoseconds': item.duration_ns},
                   'message_count': item.message_count} for item in info.files],
        'custom_data': dict(info.custom_data),
        'ros_distro': info.ros_distro,
    }


def dump_metadata(info: BagInfo) -> str:
    """The metadata.yaml text of info (the map inside its rosbag2_bagfile_information key)."""
    return yaml.safe_dump({WRAPPER: metadata_map(info)}, sort_keys=False,
                          default_flow_style=False)


def dump_embedded_metadata(info: BagInfo) -> Dict[str, str]:
    """The `rosbag2` MCAP metadata record of info: the bare map, and ROS_DISTRO."""
    return {EMBEDDED_KEY: yaml.safe_dump(metadata_map(info), sort_keys=False,
                                         default_flow_style=False),
            'ROS_DISTRO': info.ros_distro}


def _load(text: str, where: str):
    try:
        return yaml.safe_load(text)
    except Exception as error:  # noqa: B902 - whatever the YAML parser raises is a refusal
        raise BagError(f'{where}: not YAML ({error.__class__.__name__})') from None


def parse_metadata(text: str, where: str = 'metadata.yaml') -> BagInfo:
    """Parse and check a metadata.yaml text (versions 4 to 9 with storage mcap)."""
    document = _load(text, where)
    if not isinstance(document, dict) or WRAPPER not in document:
        raise BagError(f'{where}: not rosbag2 metadata (no {WRAPPER})')
    return _parse_map(document[WRAPPER], where)


def parse_embedded_metadata(record: Dict[str, str], where: str) -> BagInfo:
    """Parse the `rosbag2` MCAP metadata record (its serialized_metadata: the bare map)."""
    if EMBEDDED_KEY not in record:
        raise BagError(f'{where}: the rosbag2 record has no {EMBEDDED_KEY}')
    document = _load(record[EMBEDDED_KEY], where)
    if isinstance(document, dict) and WRAPPER in document:  # uwr before 0.2 wrapped it
        document = document[WRAPPER]
    return _parse_map(document, where)


def _parse_map(body, where: str) -> BagInfo:
    if not isinstance(body, dict):
        raise BagError(f'{where}: not a rosbag2 metadata map')
    try:
        version = int(body['version'])
        if not 4 <= version <= VERSION:
            raise BagError(f'{where}: version {version} is not supported (4 to {VERSION})')
        topics = tuple(TopicInfo(
            name=str(item['topic_metadata']['name']),
            type=str(item['topic_metadata']['type']),
            serialization_format=str(item['topic_metadata']['serialization_format']),
            offered_qos_profiles=qos_from_yaml(
                item['topic_metadata'].get('offered_qos_profiles', []),
                f'{where}: {item["topic_metadata"]["name"]}'),
            type_description_hash=str(item['topic_metadata'].get('type_description_hash', '')),
            message_count=int(item['message_count']))
            for item in body['topics_with_message_count'] or [])
        files = tuple(FileInfo(
            path=str(item['path']),
            starting_time_ns=int(item['starting_time']['nanoseconds_since_epoch']),
            duration_ns=int(item['duration']['nanoseconds']),
            message_count=int(item['message_count'])) for item in body.get('files') or [])
        if not files:
            files = tuple(FileInfo(str(path), 0, 0, 0)
                          for path in body.get('relative_file_paths') or [])
        return BagInfo(
            topics=topics, files=files, version=version,
            starting_time_ns=int(body['starting_time']['nanoseconds_since_epoch']),
            duration_ns=int(body['duration']['nanoseconds']),
            message_count=int(body['message_count']),
            storage_identifier=str(body['storage_identifier']),
            compression_format=str(body.get('compression_format') or ''),
            compression_mode=str(body.get('compression_mode') or ''),
            custom_data={str(k): str(v) for k, v in (body.get('custom_data') or {}).items()},
            ros_distro=str(body.get('ros_distro') or ''))
    except (KeyError, TypeError, ValueError, AttributeError) as error:
        if isinstance(error, BagError):
            raise
        raise BagError(f'{where}: malformed ({error.__class__.__name__}: {error})') from None
