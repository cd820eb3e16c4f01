"""MCAP records read from a file from outside: every length checked, every size bounded.

The mcap library trusts what a file claims: it allocates a chunk's claimed (or its zstd
frame's) uncompressed size before checking it, and takes a short read for a whole field.
This reader checks each length against the bytes that are there and against a bound no
bag of this robot comes near, and tells a file cut short by a crash (`CutShort`: the
recorder wrote records one after the other and stopped) from one that is not MCAP past
some byte (`BagError`).
"""

import errno
import os
import stat
import struct
from typing import BinaryIO, Iterator, Tuple, Union
import zlib

from mcap.records import Channel, Chunk, Footer, Header, Message, Schema

from uwr_bag.errors import BagError

__all__ = ['MAX_CHUNK_BYTES', 'MAX_RECORD_BYTES', 'MAX_TEXT_BYTES', 'CutShort',
           'open_regular', 'read_bounded', 'records', 'chunk_records']

#: Largest uncompressed chunk read: the writer closes a chunk at chunk_size <= 32 MiB, and
#: it can hold one message more (a loop message is <= contract.MAX_MESSAGE_BYTES).
MAX_CHUNK_BYTES = 64 * 2 ** 20
#: Largest record read: a chunk, whose compressed data may exceed its uncompressed size a
#: little (incompressible data).
MAX_RECORD_BYTES = MAX_CHUNK_BYTES + 2 ** 20
#: Largest metadata.yaml read (a bag of a thousand files and topics holds well under 1 MiB).
MAX_TEXT_BYTES = 16 * 2 ** 20

_LAST_SPEC_OPCODE = 0x0F  # 0x01-0x0F: records the MCAP spec defines (others are skipped)
_RECORD_HEAD = struct.Struct('<BQ')
_MESSAGE_HEAD = struct.Struct('<HIQQ')
_CHUNK_HEAD = struct.Struct('<QQQI')
_BLOCK = 2 ** 20

Record = Union[Header, Footer, Schema, Channel, Message, Chunk]


class CutShort(Exception):
    """The file ends inside a record: what a writer killed mid-write leaves."""


class _Malformed(Exception):
    """A field runs past its record."""


def open_regular(path: str) -> BinaryIO:
    """Open path for reading if it is a regular file (never blocking on a FIFO or device)."""
    try:
        descriptor = os.open(path, os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC)
    except OSError as error:
        if error.errno in (errno.ENXIO, errno.EWOULDBLOCK):  # a socket, a FIFO without writer
            raise BagError(f'{path}: not a regular file') from None
        raise
    mode = os.fstat(descriptor).st_mode
    if not stat.S_ISREG(mode):
        os.close(descriptor)
        kind = 'a FIFO' if stat.S_ISFIFO(mode) else 'a directory' if stat.S_ISDIR(mode) \
            else 'a device' if stat.S_ISCHR(mode) or stat.S_ISBLK(mode) else 'special'
        raise BagError(f'{path}: not a regular file ({kind})')
    os.set_blocking(descriptor, True)
    return os.fdopen(descriptor, 'rb')


def read_bounded(path: str, limit: int = MAX_TEXT_BYTES) -> bytes:
    """The whole of a regular file of at most limit bytes."""
    with open_regular(path) as stream:
        data = stream.read(limit + 1)
    if len(data) > limit:
        raise BagError(f'{path}: over {limit} bytes; not a file a bag holds')
    return data


class _Fields:
    """Little-endian fields of one record's body, each checked against its end."""

    def __init__(self, body: memoryview) -> None:
        self.body = body
        self.offset = 0

    def take(self, layout: struct.Struct) -> tuple:
        if self.offset + layout.size > len(self.body):
            raise _Malformed()
        values = layout.unpack_from(self.body, self.offset)
        self.offset += layout.size
        return values

    def raw(self, length_layout: struct.Struct) -> bytes:
        (length,) = self.take(length_layout)
        if length > len(self.body) - self.offset:
            raise _Malformed()
        data = bytes(self.body[self.offset:self.offset + length])
        self.offset += length
        return data

    def text(self) -> str:
        try:
            return self.raw(_U32).decode()
        except UnicodeDecodeError:
            raise _Malformed() from None

    def mapping(self) -> dict:
        end = self.offset + self.take(_U32)[0] + _U32.size
        if end > len(self.body):
            raise _Malformed()
        pairs = {}
        while self.offset < end:
            key = self.text()
            pairs[key] = self.text()
        if self.offset != end:
            raise _Malformed()
        return pairs

    def rest(self) -> bytes:
        data = bytes(self.body[self.offset:])
        self.offset = len(self.body)
        return data


_U16, _U32, _U64 = struct.Struct('<H'), struct.Struct('<I'), struct.Struct('<Q')


def _parse(opcode: int, body: memoryview):
    """The record of opcode from its body; None for one this reader has no use for."""
    fields = _Fields(body)
    if opcode == 0x05:
        channel_id, sequence, log_time, publish_time = fields.take(_MESSAGE_HEAD)
        return Message(channel_id=channel_id, sequence=sequence, log_time=log_time,
                       publish_time=publish_time, data=fields.rest())
    if opcode == 0x04:
        (channel_id, schema_id) = fields.take(struct.Struct('<HH'))
        return Channel(id=channel_id, schema_id=schema_id, topic=fields.text(),
                       message_encoding=fields.text(), metadata=fields.mapping())
    if opcode == 0x03:
        (schema_id,) = fields.take(_U16)
        return Schema(id=schema_id, name=fields.text(), encoding=fields.text(),
                      data=fields.raw(_U32))
    if opcode == 0x06:
        start, end, size, crc = fields.take(_CHUNK_HEAD)
        compression = fields.text()
        return Chunk(message_start_time=start, message_end_time=end, uncompressed_size=size,
                     uncompressed_crc=crc, compression=compression, data=fields.raw(_U64))
    if opcode == 0x01:
        return Header(profile=fields.text(), library=fields.text())
    if opcode == 0x02:
        summary_start, summary_offset_start, crc = fields.take(struct.Struct('<QQI'))
        return Footer(summary_start=summary_start, summary_offset_start=summary_offset_start,
                      summary_crc=crc)
    return None


def _zero_to_the_end(stream: BinaryIO, head: bytes, remaining: int) -> bool:
    """Whether head and the remaining bytes are zeros a crash can leave: no more than the
    largest record (a tail the file system had allocated but not yet written)."""
    if head.strip(b'\0') or remaining > MAX_RECORD_BYTES:
        return False
    while True:
        block = stream.read(_BLOCK)
        if not block:
            return True
        if block.strip(b'\0'):
            return False


def records(stream: BinaryIO, size: int, name: str) -> Iterator[Tuple[int, Record]]:
    """(byte offset, record) of a file's records after its magic, to its footer.

    Raises CutShort where the file ends inside a record, BagError where it stops being
    MCAP (an unknown opcode that does not fit, a length over MAX_RECORD_BYTES, a record
    whose fields run past it, or no Header first).
    """
    offset = stream.tell()
    first = True
    while True:
        head = stream.read(_RECORD_HEAD.size)
        remaining = size - offset - len(head)
        if len(head) < _RECORD_HEAD.size:
            if not head or 0 < head[0] <= _LAST_SPEC_OPCODE or _zero_to_the_end(stream, head,
                                                                                0):
                raise CutShort(f'ends at byte {offset + len(head)}')
            raise BagError(f'{name}: not MCAP from byte {offset} (opcode {head[0]:#04x})')
        opcode, length = _RECORD_HEAD.unpack(head)
        if opcode == 0:
            if _zero_to_the_end(stream, head, remaining):
                raise CutShort(f'zeros from byte {offset}')  # a tail the crash never wrote
            raise BagError(f'{name}: not MCAP from byte {offset} (opcode 0x00)')
        if first and opcode != 0x01:
            raise BagError(f'{name}: not MCAP (no Header record at byte {offset})')
        fits = length <= remaining
        # a writer stopped mid-record leaves a record it knows, of a length it could write
        if opcode > _LAST_SPEC_OPCODE and not fits:
            raise BagError(f'{name}: not MCAP from byte {offset} (opcode {opcode:#04x})')
        if length > MAX_RECORD_BYTES:
            raise BagError(f'{name}: a record at byte {offset} claims {length} bytes, over '
                           f'the {MAX_RECORD_BYTES} this reader takes')
        if not fits:
            raise CutShort(f'ends inside the record at byte {offset}')
        body = stream.read(length)
        if len(body) < length:  # (the file shrank while it was read)
            raise CutShort(f'ends inside the record at byte {offset}')
        try:
            record = _parse(opcode, memoryview(body))
        except _Malformed:
            raise BagError(f'{name}: the record at byte {offset} (opcode {opcode:#04x}) is '
                           'malformed: a field runs past its end') from None
        first = False
        if record is not None:
            yield offset, record
        if isinstance(record, Footer):
            return
        offset += len(head) + length


def _decompressed(chunk: Chunk, where: str) -> bytes:
    claim = chunk.uncompressed_size
    if claim > MAX_CHUNK_BYTES:
        raise BagError(f'{where} claims {claim} bytes uncompressed, over the '
                       f'{MAX_CHUNK_BYTES} this reader takes')
    try:
        if chunk.compression == '':
            data = chunk.data
        elif chunk.compression == 'zstd':
            import zstandard
            with zstandard.ZstdDecompressor().stream_reader(chunk.data) as source:
                data = source.read(claim + 1)
        elif chunk.compression == 'lz4':
            import lz4.frame
            data = lz4.frame.LZ4FrameDecompressor().decompress(chunk.data, max_length=claim + 1)
        else:
            raise BagError(f'{where}: compression {chunk.compression!r} is not supported')
    except BagError:
        raise
    except Exception as error:  # noqa: B902 - whatever a decompressor raises is a refusal
        raise BagError(f'{where} does not decompress ({error.__class__.__name__})') from None
    if len(data) != claim:
        raise BagError(f'{where} holds {"more" if len(data) > claim else len(data)} bytes, '
                       f'not the {claim} it claims')
    if chunk.uncompressed_crc and zlib.crc32(data) != chunk.uncompressed_crc:
        raise BagError(f'{where} fails its CRC')
    return data


def chunk_records(chunk: Chunk, name: str, offset: int) -> Iterator[Record]:
    """The Schema, Channel and Message records of a chunk, decompressed within bounds."""
    where = f'{name}: the chunk at byte {offset}'
    data = memoryview(_decompressed(chunk, where))
    position = 0
    while position < len(data):
        if position + _RECORD_HEAD.size > len(data):
            raise BagError(f'{where} ends inside a record')
        opcode, length = _RECORD_HEAD.unpack_from(data, position)
        position += _RECORD_HEAD.size
        if length > len(data) - position:
            raise BagError(f'{where}: a record claims {length} bytes, past the chunk')
        if opcode in (0x03, 0x04, 0x05):
            try:
                yield _parse(opcode, data[position:position + length])
            except _Malformed:
                raise BagError(f'{where}: a record (opcode {opcode:#04x}) is malformed: a '
                               'field runs past its end') from None
        position += length
