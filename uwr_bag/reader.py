"""Reads rosbag2 MCAP bags, whole or cut short by a crash, without ROS.

Every file is scanned record by record, so a file that lost its summary (the recorder was
killed) is read up to its last complete chunk, and `problems` says what was missing. The
bag's metadata comes from metadata.yaml, else from the `rosbag2` metadata record rosbag2
embeds in each .mcap (a bag copied without its metadata.yaml), else from the files alone.
"""

from dataclasses import dataclass
import heapq
import os
import re
from typing import Dict, Iterator, List, Optional, Sequence

from mcap.reader import SeekingReader
from mcap.records import Channel, Chunk, Footer, Header, Message, Schema

from uwr_bag.errors import BagError
from uwr_bag.mcap_records import (
    MAX_RECORD_BYTES,
    CutShort,
    chunk_records,
    open_regular,
    read_bounded,
    records,
)
from uwr_bag.metadata import (
    EMBEDDED_RECORD,
    BagInfo,
    FileInfo,
    TopicInfo,
    parse_embedded_metadata,
    parse_metadata,
    qos_from_yaml,
)
from uwr_bag.writer import METADATA_FILE
from uwr_msgs_json import contract

__all__ = ['BagMessage', 'BagReader', 'MCAP_MAGIC', 'check_intact']

MCAP_MAGIC = b'\x89MCAP0\r\n'
#: How far out of receive order a recorder may write (see BagReader.in_log_time_order).
REORDER_WINDOW_NS = 2_000_000_000


@dataclass(frozen=True)
class BagMessage:
    """One recorded message: topic, type, times [ns] and the serialized CDR bytes."""

    topic: str
    type: str
    log_time_ns: int
    publish_time_ns: int
    data: bytes


def _check_size(name: str, topic: str, message: Message) -> None:
    """Refuse a loop topic's message larger than the contract allows any."""
    if len(message.data) > contract.MAX_MESSAGE_BYTES and topic.endswith(
            tuple(contract.ALL_TOPICS)):
        raise BagError(f'{name}: a {topic} message of {len(message.data)} bytes (log time '
                       f'{message.log_time} ns), over the {contract.MAX_MESSAGE_BYTES} the '
                       'contract allows')


def _inside(folder: str, relative: str, where: str) -> str:
    """A file a bag's metadata names: by its name alone, in the bag's folder."""
    name = os.path.normpath(relative)
    if os.path.isabs(relative) or os.sep in name or '/' in name or name in (os.curdir,
                                                                            os.pardir):
        raise BagError(f'{where}: names {relative!r}, not a file of the bag folder (a '
                       'bag names its files by name alone)')
    return os.path.join(folder, name)


def _file_index(name: str) -> int:
    match = re.search(r'_(\d+)\.mcap$', name)
    return int(match.group(1)) if match else 0


class BagReader:
    """A bag directory (metadata.yaml + .mcap files) or a single .mcap file."""

    def __init__(self, path: str) -> None:
        """Open path and check that it is a rosbag2 MCAP bag; raise BagError if not."""
        self.path = path
        self._open_problems: List[str] = []
        self._scan_problems: List[str] = []
        self.metadata: Optional[BagInfo] = None
        if not os.path.exists(path):
            raise BagError(f'{path}: no such file or directory')
        if os.path.isdir(path):
            meta_path = os.path.join(path, METADATA_FILE)
            if os.path.lexists(meta_path):  # (read_bounded refuses a FIFO or a device)
                self.metadata = parse_metadata(
                    read_bounded(meta_path).decode(errors='replace'), meta_path)
                if self.metadata.storage_identifier != 'mcap':
                    raise BagError(f'{path}: storage {self.metadata.storage_identifier!r} '
                                   'is not supported (only mcap)')
                if self.metadata.compression_mode:
                    raise BagError(f'{path}: file compression '
                                   f'{self.metadata.compression_mode!r} is not supported')
                self.files = [_inside(path, item.path, meta_path) for item in self.metadata.files]
                missing = [name for name in self.files if not os.path.lexists(name)]
                if missing:
                    raise BagError(f'{path}: metadata.yaml lists missing file {missing[0]}')
            else:
                names = sorted((name for name in os.listdir(path) if name.endswith('.mcap')),
                               key=_file_index)
                if not names:
                    raise BagError(f'{path}: not a rosbag2 bag (no metadata.yaml, no .mcap)')
                self.files = [os.path.join(path, name) for name in names]
                embedded = self._embedded_metadata()
                if embedded is not None and sorted(os.path.basename(item.path)
                                                   for item in embedded.files) == sorted(names):
                    self.metadata = embedded  # closed by rosbag2; metadata.yaml not copied
                else:
                    self._open_problems.append('metadata.yaml missing (the recorder did not '
                                               'close the bag; `uwr_bag reindex` rebuilds it)')
        else:
            self.files = [path]
        for name in list(self.files):
            with open_regular(name) as stream:
                magic = stream.read(len(MCAP_MAGIC))
            if magic == MCAP_MAGIC:
                continue
            if self.metadata is None and MCAP_MAGIC.startswith(magic):
                self.files.remove(name)  # a crash before the header reached the disk
                self._open_problems.append(f'{os.path.basename(name)}: empty (the recorder '
                                           'died before writing it)')
                continue
            raise BagError(f'{name}: not an MCAP file (bad magic)')
        if not self.files:
            raise BagError(f'{path}: holds no readable .mcap file')
        self.topics: Dict[str, TopicInfo] = {}
        self.file_summaries: List[FileInfo] = []
        self.topic_counts: Dict[str, int] = {}  # per topic, as the first full pass found
        self._complete = True
        self._scanned = False

    def _embedded_metadata(self) -> Optional[BagInfo]:
        """The `rosbag2` record of the newest closed file (it lists every file), if any."""
        for name in reversed(self.files):
            try:
                with open_regular(name) as stream:
                    reader = SeekingReader(stream, record_size_limit=MAX_RECORD_BYTES)
                    if reader.get_summary() is None:
                        continue  # cut short: its record, written last, is not there
                    record = next((dict(item.metadata) for item in reader.iter_metadata()
                                   if item.name == EMBEDDED_RECORD), None)
            except Exception:  # noqa: B902 - a damaged file has no record to offer
                continue
            if record is not None:
                return parse_embedded_metadata(record, f'{name}: rosbag2 record')
        return None

    def messages(self, topics: Optional[Sequence[str]] = None) -> Iterator[BagMessage]:
        """Every message (of topics, if given) in recorded order, file after file."""
        wanted = set(topics) if topics is not None else None
        fresh = not self._scanned
        if fresh:  # (again, if an earlier pass was not read to the end)
            self._scan_problems, self.file_summaries, self._complete = [], [], True
            self.topic_counts = {}
        for name in self.files:
            yield from self._scan(name, wanted, fresh)
        if fresh:
            self._scanned = True
            self._check_counts()

    @property
    def complete(self) -> bool:
        """Whether every file was closed properly (read once to find out, if not yet)."""
        self.scan()
        return self._complete

    @property
    def problems(self) -> List[str]:
        """What is wrong with the bag (empty when it was closed properly)."""
        return [*self._open_problems, *self._scan_problems]

    def in_log_time_order(self, topics: Optional[Sequence[str]] = None,
                          window_ns: int = REORDER_WINDOW_NS) -> Iterator[BagMessage]:
        """messages() sorted by log (receive) time, ties in recorded order.

        A recorder writes each subscription's backlog in a burst, so the files are in
        receive order only per topic; this re-sorts within a sliding window_ns.
        """
        heap: list = []
        newest = None
        for index, message in enumerate(self.messages(topics)):
            heapq.heappush(heap, (message.log_time_ns, index, message))
            newest = message.log_time_ns if newest is None else max(newest,
                                                                    message.log_time_ns)
            while heap and heap[0][0] < newest - window_ns:
                yield heapq.heappop(heap)[2]
        while heap:
            yield heapq.heappop(heap)[2]

    def scan(self) -> 'BagReader':
        """Read the whole bag once (topics, counts, problems); return self."""
        if not self._scanned:
            for _ in self.messages():
                pass
        return self

    def _scan(self, name: str, wanted, fresh: bool) -> Iterator[BagMessage]:
        schemas: Dict[int, Schema] = {}
        channels: Dict[int, Channel] = {}
        count, start, end, footer = 0, None, 0, False

        def take(record) -> Iterator[BagMessage]:
            nonlocal count, start, end
            if isinstance(record, Message):
                channel = channels.get(record.channel_id)
                if channel is None:
                    raise BagError(f'{name}: message on unknown channel {record.channel_id}')
                _check_size(name, channel.topic, record)
                count += 1
                if fresh:
                    self.topic_counts[channel.topic] = self.topic_counts.get(channel.topic, 0) + 1
                start = record.log_time if start is None else min(start, record.log_time)
                end = max(end, record.log_time)
                if wanted is None or channel.topic in wanted:
                    yield BagMessage(channel.topic, schemas[channel.schema_id].name,
                                     record.log_time, record.publish_time, record.data)
            elif isinstance(record, Channel):
                self._add_channel(name, record, schemas, fresh)
                channels[record.id] = record
            elif isinstance(record, Schema):
                schemas[record.id] = record

        with open_regular(name) as stream:
            if stream.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
                raise BagError(f'{name}: not an MCAP file (bad magic)')
            try:
                for offset, record in records(stream, os.fstat(stream.fileno()).st_size,
                                              name):
                    if isinstance(record, Chunk):
                        for inner in chunk_records(record, name, offset):
                            yield from take(inner)
                    elif isinstance(record, Footer):
                        footer = True
                    elif isinstance(record, Header):
                        if record.profile != 'ros2':
                            raise BagError(f'{name}: MCAP profile {record.profile!r}, not ros2')
                    else:
                        yield from take(record)
            except CutShort:
                if fresh:
                    self._complete = False
                    self._scan_problems.append(
                        f'{os.path.basename(name)}: cut short after {count} messages '
                        '(the chunk open at the crash is lost)')
        if fresh:
            if footer is False and self._complete:
                self._complete = False
                self._scan_problems.append(f'{os.path.basename(name)}: no summary')
            self.file_summaries.append(FileInfo(os.path.basename(name), start or 0,
                                                max(0, end - (start or 0)), count))

    def _add_channel(self, name: str, channel: Channel, schemas: Dict[int, Schema],
                     fresh: bool) -> None:
        schema = schemas.get(channel.schema_id)
        if schema is None:
            raise BagError(f'{name}: channel {channel.topic} has no schema')
        if channel.message_encoding != 'cdr' or schema.encoding not in ('ros2msg', 'ros2idl'):
            raise BagError(f'{name}: {channel.topic} is {channel.message_encoding}/'
                           f'{schema.encoding}, not a ROS 2 cdr channel')
        if fresh and channel.topic not in self.topics:
            self.topics[channel.topic] = TopicInfo(
                name=channel.topic, type=schema.name,
                offered_qos_profiles=qos_from_yaml(
                    channel.metadata.get('offered_qos_profiles', ''), channel.topic),
                type_description_hash=channel.metadata.get('topic_type_hash', ''))

    def _check_counts(self) -> None:
        if self.metadata is None:
            return
        scanned = sum(item.message_count for item in self.file_summaries)
        if scanned != self.metadata.message_count:
            self._scan_problems.append(f'metadata.yaml says {self.metadata.message_count} '
                                       f'messages, the files hold {scanned}')

    def info(self) -> BagInfo:
        """Metadata as found by scanning the files (counts per topic included)."""
        self.scan()
        counts = self.topic_counts
        files = tuple(self.file_summaries)
        with_counts = [item for item in files if item.message_count]
        start = min((item.starting_time_ns for item in with_counts), default=0)
        end = max((item.starting_time_ns + item.duration_ns for item in with_counts), default=0)
        topics = tuple(TopicInfo(name=t.name, type=t.type,
                                 offered_qos_profiles=t.offered_qos_profiles,
                                 type_description_hash=t.type_description_hash,
                                 message_count=counts.get(t.name, 0))
                       for t in self.topics.values())
        custom = self.metadata.custom_data if self.metadata else {}
        return BagInfo(topics=topics, files=files, starting_time_ns=start,
                       duration_ns=end - start, message_count=sum(counts.values()),
                       custom_data=dict(custom))


def check_intact(reader: BagReader) -> BagReader:
    """Raise BagError when a closed bag (it has metadata.yaml) does not hold what it says.

    A bag the recorder never closed (no metadata.yaml) passes: it is read as far as it goes.
    """
    if reader.metadata is not None and reader.problems:
        raise BagError(f'{reader.path}: damaged or truncated: {"; ".join(reader.problems)} '
                       '(`uwr_bag reindex` salvages what is readable)')
    return reader
