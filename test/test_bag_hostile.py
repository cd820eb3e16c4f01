"""The six bag tools on files made to take them down: one line and exit 2, bounded, nothing
written (uwr_bag info, uwr_bag reindex, uwr_analyze, uwr_identify, uwr_regress, uwr_player)."""

import functools
import json
import os
import random
import re
import stat
import struct
import subprocess
import sys
import zlib

from conftest import REPO
from domains import reserve
import pytest
from test_bag import write_bag
import yaml
import zstandard

from uwr_bag.mcap_records import MAX_CHUNK_BYTES
from uwr_bag.msgdefs import message_definition
from uwr_msgs_json import contract

#: The most a refusal may add to the peak memory of a run on a small valid bag [KiB]; a
#: reader that decompressed the bomb's claim would take 512 MiB more.
MEMORY_MARGIN_KIB = 48 * 1024
BOMB_BYTES = 512 * 2 ** 20
STATE_DEFINITION = message_definition(contract.STATE.type_name)[1]


def _string(text: str) -> bytes:
    data = text.encode()
    return struct.pack('<I', len(data)) + data


def _record(opcode: int, body: bytes) -> bytes:
    return struct.pack('<BQ', opcode, len(body)) + body


def _message(length: int, channel_id: int = 1) -> bytes:
    """The head of a Message record whose data is length bytes (they follow it)."""
    return struct.pack('<BQHIQQ', 0x05, 22 + length, channel_id, 0, 10 ** 9, 10 ** 9)


def _chunk(data: bytes, claim: int, compression: str = 'zstd', crc: int = 0) -> bytes:
    return _record(0x06, struct.pack('<QQQI', 10 ** 9, 10 ** 9, claim, crc)
                   + _string(compression) + struct.pack('<Q', len(data)) + data)


MAGIC_AND_HEADER = b'\x89MCAP0\r\n' + _record(0x01, _string('ros2') + _string('hostile'))


def mcap(*records: bytes, topic: str = contract.STATE.name) -> bytes:
    """An MCAP file: magic, a ros2 Header, the state's Schema and Channel, then records."""
    schema = _record(0x03, struct.pack('<H', 1) + _string(contract.STATE.type_name)
                     + _string('ros2msg') + struct.pack('<I', len(STATE_DEFINITION))
                     + STATE_DEFINITION)
    channel = _record(0x04, struct.pack('<HH', 1, 1) + _string(topic) + _string('cdr')
                      + struct.pack('<I', 0))
    return MAGIC_AND_HEADER + schema + channel + b''.join(records)


@functools.lru_cache(maxsize=1)
def zstd_bomb() -> bytes:
    """One zstd frame (its header states the size) of a 512 MiB state message's record."""
    compressor = zstandard.ZstdCompressor(level=1, write_content_size=True)
    stream = compressor.compressobj(size=len(_message(0)) + BOMB_BYTES)
    zeros = bytes(2 ** 20)
    parts = [stream.compress(_message(BOMB_BYTES))]
    parts += [stream.compress(zeros) for _ in range(BOMB_BYTES // len(zeros))]
    return b''.join(parts) + stream.flush()


def _valid(path):
    """A valid closed bag at path (its parents made)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    write_bag(path)
    return path


def _folder(tmp_path, kind: str, data: bytes = None):
    bag = tmp_path / kind / 'bag'
    bag.mkdir(parents=True)
    if data is not None:
        (bag / 'bag_0.mcap').write_bytes(data)
    return bag


def _outside(tmp_path, kind: str, name_for) -> object:
    """A bag whose metadata.yaml names the .mcap of a bag beside it."""
    victim = tmp_path / kind / 'victim'
    _valid(victim)
    bag = _folder(tmp_path, kind)
    document = yaml.safe_load((victim / 'metadata.yaml').read_text())
    body = document['rosbag2_bagfile_information']
    target = name_for(victim / 'victim_0.mcap')
    body['relative_file_paths'] = [target]
    body['files'][0]['path'] = target
    body['message_count'] += 1  # (so a reader that followed it would reindex the victim)
    (bag / 'metadata.yaml').write_text(yaml.safe_dump(document))
    return bag


def signature(folder) -> dict:
    """Every path under folder with its kind, size, inode and modification time: what any
    write, rename or new file changes (without reading a terabyte of sparse zeros)."""
    return {str(path): (stat.S_IFMT(info.st_mode), info.st_size, info.st_ino,
                        info.st_mtime_ns)
            for path in sorted(folder.rglob('*')) for info in (path.lstat(),)}


def _garbage(size: int) -> bytes:
    return random.Random(7).randbytes(size)


def hostile_bags(tmp_path) -> dict:
    """Every hostile bag, by kind: a folder each (reindex takes only folders)."""
    bags = {
        'outside_absolute': _outside(tmp_path, 'outside_absolute', str),
        'outside_relative': _outside(tmp_path, 'outside_relative',
                                     lambda path: f'../victim/{path.name}'),
    }
    bags['fifo'] = _folder(tmp_path, 'fifo')
    os.mkfifo(bags['fifo'] / 'bag_0.mcap')
    bags['fifo_metadata'] = _folder(tmp_path, 'fifo_metadata')
    _valid(tmp_path / 'fifo_metadata' / 'closed')
    os.replace(tmp_path / 'fifo_metadata' / 'closed' / 'closed_0.mcap',
               bags['fifo_metadata'] / 'bag_0.mcap')
    os.mkfifo(bags['fifo_metadata'] / 'metadata.yaml')
    bags['device'] = _folder(tmp_path, 'device')
    os.symlink('/dev/zero', bags['device'] / 'bag_0.mcap')
    bomb = zstd_bomb()
    whole = len(_message(0)) + BOMB_BYTES
    bags['zstd_bomb'] = _folder(tmp_path, 'zstd_bomb', mcap(_chunk(bomb, whole)))
    bags['zstd_bomb_under_a_small_claim'] = _folder(tmp_path, 'zstd_bomb_under_a_small_claim',
                                                    mcap(_chunk(bomb, 4096)))
    tiny = zstandard.ZstdCompressor().compress(_message(8) + bytes(8))
    for kind, claim in (('claims_1_tib', 2 ** 40), ('claims_2_pow_63', 2 ** 63),
                        ('claims_2_pow_64_minus_1', 2 ** 64 - 1)):
        bags[kind] = _folder(tmp_path, kind, mcap(_chunk(tiny, claim)))
    big = _message(2 * contract.MAX_MESSAGE_BYTES) + bytes(2 * contract.MAX_MESSAGE_BYTES)
    bags['message_over_the_contract'] = _folder(
        tmp_path, 'message_over_the_contract', mcap(_chunk(big, len(big), '', zlib.crc32(big))))
    bags['garbage_after_magic'] = _folder(tmp_path, 'garbage_after_magic',
                                          b'\x89MCAP0\r\n' + _garbage(4096))
    bags['garbage_after_header'] = _folder(tmp_path, 'garbage_after_header',
                                           MAGIC_AND_HEADER + _garbage(4096))
    _valid(tmp_path / 'garbage_tail' / 'source')
    source = (tmp_path / 'garbage_tail' / 'source' / 'source_0.mcap').read_bytes()
    bags['garbage_tail'] = _folder(tmp_path, 'garbage_tail',
                                   source[:len(source) // 2] + _garbage(len(source) // 2))
    bags['record_claims_past_the_bound'] = _folder(
        tmp_path, 'record_claims_past_the_bound',
        mcap(struct.pack('<BQ', 0x06, 2 ** 40) + bytes(64)))
    bags['field_past_its_record'] = _folder(
        tmp_path, 'field_past_its_record',
        mcap(_record(0x04, struct.pack('<HH', 2, 1) + struct.pack('<I', 10 ** 6) + b'/x')))
    records = _message(8) + bytes(8)
    bags['chunk_fails_its_crc'] = _folder(tmp_path, 'chunk_fails_its_crc', mcap(
        _chunk(records, len(records), '', zlib.crc32(records) ^ 1)))
    bags['zeros_for_a_tib'] = _folder(tmp_path, 'zeros_for_a_tib', MAGIC_AND_HEADER)
    with open(bags['zeros_for_a_tib'] / 'bag_0.mcap', 'ab') as stream:
        stream.truncate(2 ** 40)  # sparse: no disk taken, and no crash leaves a tail so long
    bags['metadata_over_16_mib'] = _folder(tmp_path, 'metadata_over_16_mib')
    with open(bags['metadata_over_16_mib'] / 'metadata.yaml', 'wb') as stream:
        stream.truncate(17 * 2 ** 20)  # sparse: no disk taken
    return bags


#: Where a file stops being MCAP, the reader says so in one of these ways.
NOT_MCAP = r'not MCAP|does not decompress|fails its CRC|claims \d+ bytes, over the'
#: What the one line says of each hostile bag (a refusal for another reason is no pass).
REASONS = {
    'outside_absolute': 'not a file of the bag folder',
    'outside_relative': 'not a file of the bag folder',
    'fifo': r'not a regular file \(a FIFO\)',
    'fifo_metadata': r'metadata.yaml: not a regular file \(a FIFO\)',
    'device': r'not a regular file \(a device\)',
    'zstd_bomb': f'claims {len(_message(0)) + BOMB_BYTES} bytes uncompressed, over the',
    'zstd_bomb_under_a_small_claim': 'holds more bytes, not the 4096 it claims',
    'claims_1_tib': f'claims {2 ** 40} bytes uncompressed, over the',
    'claims_2_pow_63': f'claims {2 ** 63} bytes uncompressed, over the',
    'claims_2_pow_64_minus_1': f'claims {2 ** 64 - 1} bytes uncompressed, over the',
    'message_over_the_contract': 'over the 1048576 the contract allows',
    'garbage_after_magic': r'not MCAP \(no Header record at byte 8\)',
    'garbage_after_header': NOT_MCAP,
    'garbage_tail': NOT_MCAP,
    'record_claims_past_the_bound': f'claims {2 ** 40} bytes, over the',
    'field_past_its_record': 'is malformed: a field runs past its end',
    'chunk_fails_its_crc': 'fails its CRC',
    'zeros_for_a_tib': r'not MCAP from byte 36 \(opcode 0x00\)',
    'metadata_over_16_mib': 'over 16777216 bytes',
}


def damaged_bags(tmp_path) -> dict:
    """Closed bags that do not hold what their metadata says: info reports them, reindex
    salvages them, the other four refuse them."""
    _valid(tmp_path / 'truncated' / 'bag')
    data = tmp_path / 'truncated' / 'bag' / 'bag_0.mcap'
    os.truncate(data, os.path.getsize(data) // 2)
    _valid(tmp_path / 'wrong_count' / 'bag')
    meta = tmp_path / 'wrong_count' / 'bag' / 'metadata.yaml'
    document = yaml.safe_load(meta.read_text())
    document['rosbag2_bagfile_information']['message_count'] += 5
    meta.write_text(yaml.safe_dump(document))
    return {'truncated': tmp_path / 'truncated' / 'bag',
            'wrong_count': tmp_path / 'wrong_count' / 'bag'}


#: (program, arguments before the bag, arguments after it: {out} is a folder of the case's)
TOOLS = {
    'info': ('uwr_bag', ['info'], []),
    'reindex': ('uwr_bag', ['reindex'], []),
    'analyze': ('uwr_analyze', [], ['--csv', '{out}/trace.csv', '--plot', '{out}/trace.png']),
    'identify': ('uwr_identify', [], ['--out', '{out}/identified.yaml']),
    'regress': ('uwr_regress', [], []),
    'player': ('uwr_player', [], []),
}
#: What the baseline run adds to its arguments: the player reads the valid bag through and
#: refuses, since one that plays ends its process as a node does.
BASELINE_EXTRA = {'player': ['--topics', '/not/in/the/bag']}


def run_tool(tmp_path, tool: str, bags: list, baseline=None) -> list:
    """Each bag through tool (after the baseline bag, if given), in one driver process
    (test/console_driver.py); case i writes to tmp_path/out/i."""
    program, before, after = TOOLS[tool]

    def arguments(index, bag):
        out = tmp_path / 'out' / str(index)
        out.mkdir(parents=True)
        return [*before, str(bag), *(item.format(out=out) for item in after)]
    cases = [arguments(index, bag) for index, bag in enumerate(bags, start=1)]
    if baseline is not None:
        cases.insert(0, [*arguments(0, baseline), *BASELINE_EXTRA.get(tool, [])])
    done = subprocess.run(
        [sys.executable, os.path.join(REPO, 'test', 'console_driver.py'), program],
        input=json.dumps(cases), capture_output=True, text=True, timeout=120,
        env=dict(os.environ, ROS_DOMAIN_ID=str(reserve())))  # (should a case reach DDS)
    assert done.returncode == 0, done.stderr
    results = [json.loads(line) for line in done.stdout.splitlines()]
    assert len(results) == len(cases), done.stderr
    return results


def outputs(tmp_path) -> list:
    """Every file the cases after the baseline wrote to their output folders."""
    return sorted(str(path) for path in (tmp_path / 'out').rglob('*')
                  if path.is_file() and path.relative_to(tmp_path / 'out').parts[0] != '0')


@pytest.mark.parametrize('tool', TOOLS)
def test_a_hostile_bag_is_one_line_exit_2_in_bounded_memory_and_nothing_written(tmp_path,
                                                                               tool):
    baseline = _valid(tmp_path / 'bags' / 'valid' / 'bag')
    bags = hostile_bags(tmp_path / 'bags')
    before = signature(tmp_path / 'bags')
    first, *results = run_tool(tmp_path, tool, list(bags.values()), baseline)
    assert first['code'] != 'traceback', first['stderr']
    program = TOOLS[tool][0]
    for kind, result in zip(bags, results):
        lines = result['stderr'].strip().splitlines()
        assert result['code'] == 2, (kind, result)
        assert len(lines) == 1 and lines[0].startswith(f'{program}: error: '), (kind, result)
        assert re.search(REASONS[kind], lines[0]), (kind, result)
        assert result['peak_kib'] <= first['peak_kib'] + MEMORY_MARGIN_KIB, (kind, result)
    assert signature(tmp_path / 'bags') == before  # the victims of outside_* too
    assert outputs(tmp_path) == []


@pytest.mark.parametrize('tool', TOOLS)
def test_a_damaged_bag_is_reported_salvaged_or_refused(tmp_path, tool):
    bags = damaged_bags(tmp_path / 'bags')

    def beside_the_bags():  # (reindex writes in a bag's folder: there alone)
        return {path: value for path, value in signature(tmp_path / 'bags').items()
                if not (path.endswith(f'{os.sep}bag') or f'{os.sep}bag{os.sep}' in path)}
    before = beside_the_bags()
    results = run_tool(tmp_path, tool, list(bags.values()))
    program = TOOLS[tool][0]
    for kind, result in zip(bags, results):
        if tool == 'info':
            assert result['code'] == 0 and 'Complete:     no' in result['stdout'], result
        elif tool == 'reindex':
            assert result['code'] == 0 and 'reindexed' in result['stdout'], result
        else:  # regress too: not "bit for bit" on what the others refuse
            assert result['code'] == 2, (kind, result)
            assert result['stderr'].startswith(f'{program}: error: '), (kind, result)
            assert 'damaged or truncated' in result['stderr'], (kind, result)
    assert beside_the_bags() == before
    assert outputs(tmp_path) == []


def test_the_bomb_is_what_it_claims():
    """The bomb: a small file that zstd itself decompresses to the 512 MiB message."""
    bomb = zstd_bomb()
    assert len(bomb) < 64 * 1024
    assert zstandard.frame_content_size(bomb) == len(_message(0)) + BOMB_BYTES
    assert BOMB_BYTES > 4 * MAX_CHUNK_BYTES


def test_every_hostile_kind_has_its_reason(tmp_path):
    assert list(hostile_bags(tmp_path)) == list(REASONS)
