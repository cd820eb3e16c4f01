"""uwr_analyze: a bag -> the metrics of uwr_experiment --json, a CSV trace, and plots."""

import argparse
import json
import os
import sys
from typing import Optional, Sequence

from uwr_bag.analysis import load_loop, loop_metrics, plot_loop, summary, write_csv
from uwr_msgs_json.cli import run_cli

__all__ = ['build_parser', 'main']

PROGRAM = 'uwr_analyze'


def build_parser() -> argparse.ArgumentParser:
    """The uwr_analyze argument parser."""
    parser = argparse.ArgumentParser(
        prog=PROGRAM, description='Metrics, CSV trace and plots of a recorded closed loop. '
        'Prints the metrics as JSON (the keys of uwr_experiment --json).')
    parser.add_argument('bag', help='bag directory (or one .mcap file)')
    parser.add_argument('--csv', help='write the trace here (columns of uwr_experiment '
                        '--trace)')
    parser.add_argument('--plot', help='write a PNG of tracking, error, command and '
                        'controller internals here')
    parser.add_argument('--report', help='write a JSON report (metrics, counts, problems)')
    return parser


def _check_new(path: Optional[str], option: str, bag: str) -> None:
    if path is None:
        return
    if os.path.abspath(path).startswith(os.path.abspath(bag) + os.sep) or \
            os.path.abspath(path) == os.path.abspath(bag):
        raise ValueError(f'{option} {path}: would write into the bag')
    folder = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(folder):
        raise OSError(f'{option}: folder {folder} does not exist')


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Entry point of uwr_analyze."""
    args = build_parser().parse_args(argv)

    def body() -> int:
        for path, option in ((args.csv, '--csv'), (args.plot, '--plot'),
                             (args.report, '--report')):
            _check_new(path, option, args.bag)
        record = load_loop(args.bag)
        metrics = loop_metrics(record)
        if not record.complete:
            print(f'{PROGRAM}: warning: {args.bag} is incomplete, read as far as it goes '
                  f'({record.steps} samples): {"; ".join(record.problems)}', file=sys.stderr)
        if args.csv:
            write_csv(record, args.csv)
        if args.plot:
            plot_loop(record, args.plot)
        if args.report:
            with open(args.report, 'w') as stream:
                stream.write(summary(record, metrics) + '\n')
        print(json.dumps(metrics, sort_keys=True))
        return 0

    return run_cli(PROGRAM, body)


if __name__ == '__main__':
    sys.exit(main())
