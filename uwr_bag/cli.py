"""uwr_bag: `info` (what a bag holds) and `reindex` (salvage a bag the recorder never closed)."""

import argparse
import datetime
import os
import shutil
import sys
from typing import Optional, Sequence

from uwr_bag.errors import BagError
from uwr_bag.reader import BagReader
from uwr_bag.writer import METADATA_FILE, BagWriter, WriterOptions
from uwr_msgs_json.cli import run_cli

__all__ = ['info_text', 'reindex', 'main']

PROGRAM = 'uwr_bag'
#: The folder, inside the bag, that reindex writes the new files to before moving them up.
REINDEXING = '.reindexing'


def _utc(time_ns: int) -> str:
    """A receive time [ns since the epoch] as UTC date and time ('?' past the calendar)."""
    try:
        moment = datetime.datetime.fromtimestamp(time_ns // 1_000_000_000, datetime.timezone.utc)
    except (OverflowError, ValueError, OSError):  # a bag's claim, not a time
        return '?'
    return moment.strftime('%Y-%m-%d %H:%M:%S') + f'.{time_ns % 1_000_000_000:09d} UTC'


def info_text(path: str) -> str:
    """A `ros2 bag info`-like summary of the bag, from its files."""
    reader = BagReader(path).scan()
    info = reader.info()
    lines = [f'Bag:          {os.path.abspath(path)}',
             f'Files:        {", ".join(item.path for item in info.files)}',
             f'Duration:     {info.duration_ns * 1e-9:.3f} s of receive time (the '
             "recorder's wall clock; a lockstep run's sim time is in the stamps)",
             f'Start:        {_utc(info.starting_time_ns)} '
             f'({info.starting_time_ns * 1e-9:.9f} s since the epoch)',
             f'Messages:     {info.message_count}',
             f'Complete:     {"yes" if reader.complete and not reader.problems else "no"}']
    lines += [f'Problem:      {problem}' for problem in reader.problems]
    lines.append('Topics:')
    lines += [f'  {topic.name} | {topic.type} | {topic.message_count} messages | '
              f'{topic.serialization_format}' for topic in info.topics]
    return '\n'.join(lines)


def reindex(path: str) -> str:
    """Rewrite a bag from every readable message, in its folder; the originals are kept
    there as *.orig.

    Returns what was done. A bag that is already intact is left alone.
    """
    if not os.path.isdir(path):
        raise BagError(f'{path}: not a bag directory')
    reader = BagReader(path).scan()
    if reader.complete and not reader.problems:
        return f'{path}: intact, nothing to do'
    stem = os.path.basename(os.path.normpath(path))
    temporary = os.path.join(path, REINDEXING)  # inside: nothing is written outside the bag
    if os.path.exists(temporary):
        raise BagError(f'{temporary}: exists (an interrupted reindex?); remove it first')
    writer = BagWriter(temporary, WriterOptions(), stem=stem)
    try:
        for topic in reader.topics.values():
            writer.add_topic(topic.name, topic.type, topic.offered_qos_profiles,
                             topic.type_description_hash)
        for message in reader.messages():
            writer.write(message.topic, message.log_time_ns, message.data,
                         message.publish_time_ns)
        info = writer.close()
    except BaseException:
        shutil.rmtree(temporary, ignore_errors=True)
        raise
    for name in [*reader.files, os.path.join(path, METADATA_FILE)]:
        if os.path.exists(name):
            os.replace(name, name + '.orig')
    for name in os.listdir(temporary):
        os.replace(os.path.join(temporary, name), os.path.join(path, name))
    os.rmdir(temporary)
    return (f'{path}: reindexed {info.message_count} messages on {len(info.topics)} topics '
            f'(was: {"; ".join(reader.problems)}); originals kept as *.orig')


def build_parser() -> argparse.ArgumentParser:
    """The uwr_bag argument parser."""
    parser = argparse.ArgumentParser(prog=PROGRAM, description='Inspect or repair a bag.')
    commands = parser.add_subparsers(dest='command', required=True)
    commands.add_parser('info', help='what the bag holds').add_argument('bag')
    commands.add_parser('reindex', help='rebuild summary and metadata.yaml of a bag the '
                        'recorder never closed').add_argument('bag')
    return parser


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Entry point of uwr_bag."""
    args = build_parser().parse_args(argv)

    def body() -> int:
        print(info_text(args.bag) if args.command == 'info' else reindex(args.bag))
        return 0

    return run_cli(PROGRAM, body)


if __name__ == '__main__':
    sys.exit(main())
