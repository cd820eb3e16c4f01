"""A rosbag2 bag writer on `mcap`: metadata.yaml version 9 beside one or more .mcap files.

Pure (no rclpy): it takes serialized CDR bytes as they came off the wire. What it writes is
what rosbag2's MCAP storage writes: profile ros2, ros2msg schemas with every dependency, cdr
channels carrying offered_qos_profiles and topic_type_hash, and a `rosbag2` metadata record.
Chunks are closed (and the file flushed and fsynced) every chunk_duration seconds and at
chunk_size bytes, so a crash loses at most the open chunk.
"""

import dataclasses
from dataclasses import dataclass
import os
import time
from typing import Dict, List, Optional, Sequence

from mcap.writer import CompressionType, Writer
import yaml

from uwr_bag import msgdefs
from uwr_bag.errors import BagError
from uwr_bag.metadata import (
    EMBEDDED_RECORD,
    BagInfo,
    FileInfo,
    QosProfile,
    TopicInfo,
    dump_embedded_metadata,
    dump_metadata,
    qos_to_yaml,
)
from uwr_msgs_json.parameters import setting

__all__ = ['COMPRESSIONS', 'WriterOptions', 'BagWriter', 'METADATA_FILE']

METADATA_FILE = 'metadata.yaml'
COMPRESSIONS = {'zstd': CompressionType.ZSTD, 'lz4': CompressionType.LZ4,
                'none': CompressionType.NONE}
LIBRARY = 'uwr_bag (mcap python)'


@dataclass(frozen=True)
class WriterOptions:
    """How a bag is written; sizes in bytes, durations in seconds, 0 = no limit (the
    recorder's parameters of the same names)."""

    compression: str = setting('zstd', f'chunk compression: {", ".join(COMPRESSIONS)}',
                               read_only=True)
    chunk_size: int = setting(1024 * 1024, 'close a chunk at this size [B]', 1024, 2 ** 25,
                              read_only=True)
    chunk_duration: float = setting(1.0, 'close a chunk this often [s]: what a crash can '
                                    'lose', 0.01, 3600.0, read_only=True)
    split_size: int = setting(0, 'start a new file at this size [B]; 0: never', 0, 2 ** 62,
                              read_only=True)
    split_duration: float = setting(0.0, 'start a new file after this much recorded time [s]; '
                                    '0: never', 0.0, 1e9, read_only=True)
    fsync: bool = setting(True, 'fsync each closed chunk', read_only=True)

    def __post_init__(self) -> None:
        """Refuse impossible options."""
        if self.compression not in COMPRESSIONS:
            raise BagError(f'compression must be one of {", ".join(COMPRESSIONS)}, '
                           f'got {self.compression!r}')
        if not 1024 <= self.chunk_size <= 2 ** 25:  # (the readers take chunks of <= 64 MiB)
            raise BagError(f'chunk_size must be in [1024, {2 ** 25}] bytes, got '
                           f'{self.chunk_size}')
        if not 0.0 < self.chunk_duration <= 3600.0:
            raise BagError(f'chunk_duration must be in (0, 3600] s, got {self.chunk_duration}')
        if self.split_size < 0 or (0 < self.split_size < self.chunk_size):
            raise BagError(f'split_size must be 0 or at least chunk_size, got {self.split_size}')
        if self.split_duration < 0.0:
            raise BagError(f'split_duration must be 0 or positive, got {self.split_duration}')


@dataclass
class _Topic:
    info: TopicInfo
    count: int = 0


class _File:
    """One open .mcap file of the bag."""

    def __init__(self, path: str, options: WriterOptions) -> None:
        self.name = os.path.basename(path)
        self.stream = open(path, 'xb')
        self.writer = Writer(self.stream, chunk_size=options.chunk_size,
                             compression=COMPRESSIONS[options.compression])
        self.writer.start(profile='ros2', library=LIBRARY)
        self.stream.flush()  # the header is on disk at once: even a bag killed early is MCAP
        self.channels: Dict[str, int] = {}
        self.count = 0
        self.start_ns: Optional[int] = None
        self.end_ns = 0

    def info(self) -> FileInfo:
        start = self.start_ns or 0
        return FileInfo(self.name, start, max(0, self.end_ns - start), self.count)


class BagWriter:
    """Writes one rosbag2 bag directory; close() (or the with block) finishes it."""

    def __init__(self, path: str, options: WriterOptions = WriterOptions(),
                 custom_data: Optional[Dict[str, str]] = None,
                 stem: Optional[str] = None) -> None:
        """Create the bag directory path (it must not exist) and its first file.

        Files are named <stem>_<index>.mcap, stem defaulting to the directory's name.
        """
        if os.path.exists(path):
            raise BagError(f'{path}: already exists (a bag is never overwritten)')
        parent = os.path.dirname(os.path.abspath(path))
        if not os.path.isdir(parent):
            raise BagError(f'{parent}: no such directory')
        os.mkdir(path)
        self.path = path
        self.options = options
        self.custom_data = dict(custom_data or {})
        self.stem = stem or os.path.basename(os.path.normpath(path))
        self._topics: Dict[str, _Topic] = {}
        self._closed_files: List[FileInfo] = []
        self._file = self._open_file()
        self._chunk_opened = time.monotonic()
        self._dirty = False

    # topics -----------------------------------------------------------------------------
    def add_topic(self, name: str, type_name: str, qos: Sequence[QosProfile] = (),
                  type_hash: str = '') -> None:
        """Register a topic once (again with the same type is a no-op)."""
        known = self._topics.get(name)
        if known is not None:
            if known.info.type != type_name:
                raise BagError(f'{name}: already recorded as {known.info.type}, not {type_name}')
            return
        msgdefs.message_definition(type_name)  # fails early on an unknown type
        info = TopicInfo(name=name, type=type_name, offered_qos_profiles=tuple(qos),
                         type_description_hash=type_hash or msgdefs.type_hash(type_name))
        self._topics[name] = _Topic(info)
        self._register(self._file, info)

    def _register(self, file: _File, info: TopicInfo) -> None:
        schema_name, text = msgdefs.message_definition(info.type)
        schema_id = file.writer.register_schema(schema_name, 'ros2msg', text)
        file.channels[info.name] = file.writer.register_channel(
            info.name, 'cdr', schema_id,
            {'offered_qos_profiles': yaml.safe_dump(qos_to_yaml(info.offered_qos_profiles),
                                                    sort_keys=False),
             'topic_type_hash': info.type_description_hash})

    @property
    def topics(self) -> Dict[str, TopicInfo]:
        """Registered topics with their counts so far."""
        return {name: _with_count(topic) for name, topic in self._topics.items()}

    # messages ---------------------------------------------------------------------------
    def write(self, topic: str, log_time_ns: int, data: bytes,
              publish_time_ns: Optional[int] = None, sequence: int = 0) -> None:
        """Append one serialized message of a registered topic."""
        file = self._file
        channel = file.channels.get(topic)
        if channel is None:
            raise BagError(f'{topic}: not a registered topic')
        if file.start_ns is None:
            file.start_ns = log_time_ns
        elif self._split_due(file, log_time_ns):
            file = self._split()
            channel = file.channels[topic]
            file.start_ns = log_time_ns
        file.writer.add_message(channel, log_time_ns, data,
                                log_time_ns if publish_time_ns is None else publish_time_ns,
                                sequence)
        file.count += 1
        file.end_ns = max(file.end_ns, log_time_ns)
        self._topics[topic].count += 1
        self._dirty = True
        self.flush_if_due()

    def flush_if_due(self) -> bool:
        """Close the open chunk if it is older than chunk_duration; True if it did."""
        if not self._dirty or time.monotonic() - self._chunk_opened < self.options.chunk_duration:
            return False
        self.flush()
        return True

    def flush(self) -> None:
        """Close the open chunk and put it on disk."""
        self._file.writer.flush()
        if self.options.fsync:
            os.fsync(self._file.stream.fileno())
        self._chunk_opened = time.monotonic()
        self._dirty = False

    @property
    def message_count(self) -> int:
        """Messages written so far."""
        return sum(topic.count for topic in self._topics.values())

    # files ------------------------------------------------------------------------------
    def _open_file(self) -> _File:
        index = len(self._closed_files)
        return _File(os.path.join(self.path, f'{self.stem}_{index}.mcap'), self.options)

    def _split_due(self, file: _File, log_time_ns: int) -> bool:
        options = self.options
        if options.split_duration and log_time_ns - file.start_ns >= options.split_duration * 1e9:
            return True
        return bool(options.split_size) and file.stream.tell() >= options.split_size

    def _split(self) -> _File:
        self._finish(self._file)
        self._file = self._open_file()
        for topic in self._topics.values():
            self._register(self._file, topic.info)
        self._write_metadata()
        return self._file

    def info(self) -> BagInfo:
        """The bag's metadata as it stands (open file included)."""
        files = [*self._closed_files]
        if self._file is not None:
            files.append(self._file.info())
        files = [item for item in files if item.message_count] or files[:1]
        start = min((item.starting_time_ns for item in files if item.message_count), default=0)
        end = max((item.starting_time_ns + item.duration_ns for item in files
                   if item.message_count), default=0)
        return BagInfo(topics=tuple(_with_count(topic) for topic in self._topics.values()),
                       files=tuple(files), starting_time_ns=start, duration_ns=end - start,
                       message_count=self.message_count, custom_data=self.custom_data)

    def _finish(self, file: _File) -> None:
        file.writer.add_metadata(EMBEDDED_RECORD, dump_embedded_metadata(self.info()))
        file.writer.finish()
        file.stream.flush()
        if self.options.fsync:
            os.fsync(file.stream.fileno())
        file.stream.close()
        self._closed_files.append(file.info())

    def _write_metadata(self) -> None:
        target = os.path.join(self.path, METADATA_FILE)
        temporary = target + '.tmp'
        with open(temporary, 'w') as stream:
            stream.write(dump_metadata(self.info()))
            stream.flush()
            if self.options.fsync:
                os.fsync(stream.fileno())
        os.replace(temporary, target)

    def close(self) -> BagInfo:
        """Finish the open file (summary, indexes) and write metadata.yaml; idempotent."""
        if self._file is not None:
            self._finish(self._file)
            self._file = None
            self._write_metadata()
        return self.info()

    def __enter__(self) -> 'BagWriter':
        """Use as a context manager."""
        return self

    def __exit__(self, *exc) -> None:
        """Close on leaving the block, even on error."""
        self.close()


def _with_count(topic: _Topic) -> TopicInfo:
    info = topic.info
    return dataclasses.replace(info, message_count=topic.count)
