"""Fast decoding of fixed-layout CDR messages into numpy columns.

Messages of one topic whose strings and sequences keep their lengths (all the uwr contract's
messages do) share one byte layout: it is worked out once from the first message of each
length, checked on every message (the length words must match), and every field is then
read for all messages at once with numpy. Field paths are dotted (`pose.pose.position.x`);
sequences and arrays of numbers give 2-D columns, strings object arrays of str.
"""

from dataclasses import dataclass
from typing import Dict, Iterable, List, Optional, Sequence, Tuple

import numpy as np

from uwr_bag import msgdefs
from uwr_bag.errors import BagError

__all__ = ['Leaf', 'layout', 'decode_columns']

PRIMITIVES = {
    'bool': 'u1', 'byte': 'u1', 'char': 'u1', 'uint8': 'u1', 'int8': 'i1',
    'int16': '<i2', 'uint16': '<u2', 'int32': '<i4', 'uint32': '<u4',
    'int64': '<i8', 'uint64': '<u8', 'float32': '<f4', 'float64': '<f8',
}
CDR_LE = (b'\x00\x01', b'\x00\x03')  # plain and parameter-list little-endian
BATCH = 2048  # messages decoded together: 2048 x 724 B of Odometry stays in the L2 cache


@dataclass(frozen=True)
class Leaf:
    """One field in a message's bytes: dtype 'str' for strings (count = bytes without NUL)."""

    path: str
    offset: int
    dtype: str
    count: int
    vector: bool


class _Walker:
    def __init__(self, data: bytes) -> None:
        self.data = data
        self.position = 4
        self.leaves: List[Leaf] = []
        self.words: List[int] = []  # offsets of the length words that fix the layout

    def align(self, size: int) -> None:
        self.position += -(self.position - 4) % size

    def length_word(self) -> int:
        self.align(4)
        if self.position + 4 > len(self.data):
            raise BagError('message shorter than its layout')
        self.words.append(self.position)
        value = int.from_bytes(self.data[self.position:self.position + 4], 'little')
        self.position += 4
        return value

    def walk(self, type_name: str, prefix: str) -> None:
        for name, (kind, detail) in msgdefs.typestore().fielddefs[type_name][1]:
            self.field(prefix + name, kind.name, detail)

    def field(self, path: str, kind: str, detail) -> None:
        if kind == 'NAME':
            self.walk(detail, path + '.')
        elif kind == 'BASE':
            self.base(path, detail[0], 1, False)
        elif kind in ('ARRAY', 'SEQUENCE'):
            (element_kind, element), size = detail
            count = size if kind == 'ARRAY' else self.length_word()
            vector = True
            if element_kind.name == 'BASE' and element[0] in PRIMITIVES:
                self.base(path, element[0], count, vector)
            else:
                for index in range(count):
                    self.field(f'{path}[{index}]', element_kind.name, element)
        else:
            raise BagError(f'{path}: unsupported field kind {kind}')

    def base(self, path: str, type_name: str, count: int, vector: bool) -> None:
        if type_name in ('string', 'wstring'):
            for index in range(count):
                size = self.length_word()
                unit = 4 if type_name == 'wstring' else 1
                self.leaves.append(Leaf(f'{path}[{index}]' if vector else path, self.position,
                                        'str', max(0, size * unit - unit), False))
                self.position += size * unit
            return
        dtype = PRIMITIVES[type_name]
        width = np.dtype(dtype).itemsize
        if count:
            self.align(width)
        self.leaves.append(Leaf(path, self.position, dtype, count, vector))
        self.position += width * count
        if self.position > len(self.data):
            raise BagError('message shorter than its layout')


def layout(type_name: str, data: bytes) -> Tuple[List[Leaf], List[int]]:
    """The leaves of one serialized message and the offsets of its length words."""
    if data[:2] not in CDR_LE:
        raise BagError(f'{type_name}: not little-endian CDR (header {data[:4].hex()})')
    msgdefs.message_definition(type_name)
    walker = _Walker(data)
    walker.walk(type_name, '')
    return walker.leaves, walker.words




def decode_columns(type_name: str, messages: Sequence[bytes],
                   fields: Optional[Iterable[str]] = None) -> Dict[str, np.ndarray]:
    """Every field (or those under the given paths) of every message, in message order.

    Raises BagError when the messages do not share one layout per length or their numeric
    sequences change length (decode those with a generic deserializer instead).
    """
    total = len(messages)
    wanted = None if fields is None else tuple(fields)
    lengths = np.fromiter(map(len, messages), dtype=np.int64, count=total)
    columns: Dict[str, np.ndarray] = {}
    shapes: Dict[str, Tuple[str, int, bool]] = {}
    for length in np.unique(lengths):
        rows = np.flatnonzero(lengths == length)
        first = messages[rows[0]]
        leaves, words = layout(type_name, first)
        leaves = [leaf for leaf in leaves if wanted is None or _selected(leaf.path, wanted)]
        reference = np.frombuffer(first, dtype=np.uint8)
        contiguous = len(rows) == total
        for start in range(0, len(rows), BATCH):  # batches that stay in the CPU cache
            batch = rows[start:start + BATCH]
            block = np.frombuffer(b''.join([messages[i] for i in batch]),
                                  dtype=np.uint8).reshape(len(batch), int(length))
            for offset in (0, *words):
                size = 2 if offset == 0 else 4
                if not (block[:, offset:offset + size]
                        == reference[offset:offset + size]).all():
                    raise BagError(f'{type_name}: messages of {length} bytes differ in layout')
            where = slice(start, start + len(batch)) if contiguous else batch
            for leaf in leaves:
                _fill(columns, shapes, leaf, block, where, total, type_name)
    return columns


def _selected(path: str, wanted: Tuple[str, ...]) -> bool:
    return any(path == prefix or path.startswith((prefix + '.', prefix + '['))
               for prefix in wanted)


def _fill(columns, shapes, leaf: Leaf, block: np.ndarray, where, total: int,
          type_name: str) -> None:
    shape = (leaf.dtype, leaf.count, leaf.vector)
    known = shapes.setdefault(leaf.path, shape)
    if leaf.dtype == 'str':
        if known[0] != 'str':
            raise BagError(f'{type_name}: {leaf.path} changes type')
        column = columns.get(leaf.path)
        if column is None:
            column = columns[leaf.path] = np.full(total, '', dtype=object)
        raw = block[:, leaf.offset:leaf.offset + leaf.count]
        if (raw == raw[0]).all():  # the usual case: one frame id for the whole topic
            column[where] = bytes(raw[0]).decode('utf-8', 'replace')
            return
        unique, inverse = np.unique(raw, axis=0, return_inverse=True)
        texts = np.array([bytes(row).decode('utf-8', 'replace') for row in unique],
                         dtype=object)
        column[where] = texts[inverse.reshape(-1)]
        return
    if known != shape:
        raise BagError(f'{type_name}: {leaf.path} is not fixed-layout (its length changes)')
    width = np.dtype(leaf.dtype).itemsize
    values = np.ndarray((block.shape[0], leaf.count), dtype=leaf.dtype, buffer=block,
                        offset=leaf.offset, strides=(block.shape[1], width))
    column = columns.get(leaf.path)
    if column is None:
        column = columns[leaf.path] = np.empty(
            (total, leaf.count) if leaf.vector else total, dtype=leaf.dtype)
    column[where] = values if leaf.vector else values[:, 0]
