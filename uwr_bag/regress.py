"""uwr_regress: replay a bag's states and references into a fresh controller, compare commands.

The replay goes through the controller node's own decision code (`ControlLoop`): every
state sample the node answered (its command is in the bag) is answered again, in order, with
the references received so far. Equal parameters give the recorded commands bit for bit
(lockstep runs; in realtime the reference a sample used can depend on arrival order, which
the recorder sees only approximately). A loaded recorder takes each subscription's
backlog in a burst, so hundreds of references can reach the bag before the states they
follow, or after the states and commands they served. So a reference stamped after every
sample offered so far is held back until a sample of its time is offered (fed at once, the
burst would push out of the controller's reference buffer the windows those states need; a
reference never spans a time before its stamp), and the samples the node answered are
answered in order, each waiting for a reference that spans it.
Exit code 0 when every command matches, 1 when some differ (the report says where and by
how much), 2 on bad input.
"""

import argparse
import collections
from dataclasses import dataclass, field
import heapq
import itertools
import json
import math
import sys
from typing import Dict, List, Optional, Sequence

from uwr_bag.analysis import loop_topic_names
from uwr_bag.errors import BagError
from uwr_bag.reader import BagReader, check_intact
from uwr_control.control_loop import (
    CONTROLLER_NODE_PARAMETERS,
    DEFAULT_STATE_TIMEOUT,
    Answer,
    ControlLoop,
    controller_from_values,
)
from uwr_msgs_json import cdr, contract
from uwr_msgs_json.cli import run_cli
from uwr_msgs_json.codec import StateSample
from uwr_msgs_json.errors import ContractError
from uwr_msgs_json.params_files import ParameterTable, ParamsError, parse_override
from uwr_msgs_json.status import decode_status

__all__ = ['Mismatch', 'RegressionReport', 'open_loop_bag', 'replay', 'controller_parameters',
           'bag_namespace', 'main']

PROGRAM = 'uwr_regress'
NODE = 'uwr_controller_node'
#: What a params file may name: the controller's parameters checked, other nodes' skipped.
SCHEMA = {**{name: () for name in contract.NODE_NAMES}, NODE: CONTROLLER_NODE_PARAMETERS}


@dataclass(frozen=True)
class Mismatch:
    """A replayed command that differs from the recorded one."""

    stamp_ns: int
    recorded: float
    replayed: float

    @property
    def difference(self) -> float:
        """replayed - recorded [rad/s]."""
        return self.replayed - self.recorded


@dataclass
class RegressionReport:
    """What the replay found."""

    controller: str
    compared: int = 0
    equal: int = 0
    mismatches: List[Mismatch] = field(default_factory=list)
    not_replayed: int = 0  # recorded commands the replay produced no answer for
    not_recorded: int = 0  # replayed answers with no recorded command
    complete: bool = True
    #: where the replay stopped, if it did: the sample left waiting for a reference [ns]
    #: and the reference stamps the bag still held back then (what was missing)
    stuck_at_ns: Optional[int] = None
    held_references_ns: List[int] = field(default_factory=list)

    @property
    def max_abs_difference(self) -> float:
        """Largest |replayed - recorded| [rad/s] (0 when all equal)."""
        return max((abs(m.difference) for m in self.mismatches), default=0.0)

    def as_dict(self) -> dict:
        """JSON-ready summary (the first 10 mismatches)."""
        return {'controller': self.controller, 'compared': self.compared, 'equal': self.equal,
                'mismatched': len(self.mismatches), 'max_abs_difference': self.max_abs_difference,
                'first_mismatches': [{'t': m.stamp_ns * 1e-9, 'recorded': m.recorded,
                                      'replayed': m.replayed, 'difference': m.difference}
                                     for m in self.mismatches[:10]],
                'not_replayed': self.not_replayed, 'not_recorded': self.not_recorded,
                'stuck_at': None if self.stuck_at_ns is None else self.stuck_at_ns * 1e-9,
                'held_references': [stamp * 1e-9 for stamp in self.held_references_ns[:10]],
                'bit_for_bit': self.compared > 0 and not self.mismatches
                and not self.not_replayed, 'complete': self.complete}


def recorded_controller(reader: BagReader) -> Optional[str]:
    """The controller name the bag's first controller status gives, if any."""
    status = loop_topic_names(reader.scan().topics).get(contract.CONTROLLER_STATUS.name)
    for message in reader.messages([status] if status else []):
        try:
            return decode_status(cdr.decode_string(message.data))['controller']
        except ValueError:
            continue
    return None


def open_loop_bag(path: str) -> BagReader:
    """The bag at path, read once and refused as the other bag tools refuse it (damaged,
    truncated, a count that does not match, a file outside its folder)."""
    return check_intact(BagReader(path).scan())


def replay(reader: BagReader, parameters: Dict[str, object]) -> RegressionReport:
    """Replay a bag (open_loop_bag) through a fresh controller built from parameters."""
    path = reader.path
    needed = {contract.STATE.name, contract.COMMAND.name}
    if not needed <= set(loop_topic_names(reader.topics)):
        raise BagError(f'{path}: no closed loop recorded (needs {" and ".join(sorted(needed))})'
                       ': nothing to replay')
    values = dict(parameters)
    if 'controller' not in values:
        values['controller'] = recorded_controller(reader) or 'rnpc'
    loop = ControlLoop(controller_from_values(values),
                       float(values.get('state_timeout', DEFAULT_STATE_TIMEOUT)))
    recorded: Dict[int, float] = {}
    replayed: Dict[int, float] = {}
    states: Dict[int, StateSample] = {}
    held: list = []  # heap of (stamp, arrival, window): references ahead of every sample
    arrivals = itertools.count()
    due: collections.deque = collections.deque()  # samples the node answered, in order

    def answer(answered: Optional[Answer]) -> None:
        if answered is not None:
            replayed[answered.sample.stamp_ns] = answered.output.omega_ref

    def release(upto_ns: int) -> None:
        """Give the loop the held references of stamp <= upto_ns."""
        while held and held[0][0] <= upto_ns:
            answer(loop.add_reference(heapq.heappop(held)[2])[1])

    def advance() -> None:
        """Answer the due samples in order; stop at one whose reference is still missing
        (the loop keeps it pending: it is answered when the reference comes)."""
        while due and loop.pending is None:
            sample = due.popleft()
            release(sample.stamp_ns)
            answer(loop.offer(sample))

    def make_due(stamp: int) -> None:
        # The node answered this sample (its command is in the bag): answer it as well, in
        # order, with the references received so far (or the next one that spans it).
        last = due[-1].stamp_ns if due else (loop.pending.stamp_ns if loop.pending
                                             else loop.last_stamp_ns)
        if stamp in states and stamp in recorded and (last is None or stamp > last):
            due.append(states.pop(stamp))
            advance()

    in_bag = loop_topic_names(reader.topics)  # a loop in a namespace too
    canonical = {bag: name for name, bag in in_bag.items()}
    topics = [in_bag[spec.name] for spec in (contract.STATE, contract.REFERENCE,
                                             contract.COMMAND) if spec.name in in_bag]
    for message in reader.in_log_time_order(topics):
        topic = canonical[message.topic]
        try:  # the nodes' own decoders, on the bytes they received
            if topic == contract.COMMAND.name:
                command, frame_id = cdr.decode_command(message.data)
                if frame_id in contract.ZERO_FRAME_IDS:
                    continue
                if command.stamp_ns in recorded:
                    continue  # a lockstep resend answered again
                recorded[command.stamp_ns] = float(command.omega_ref)
                make_due(command.stamp_ns)
            elif topic == contract.REFERENCE.name:
                window = cdr.decode_reference(message.data)
                heapq.heappush(held, (window.stamp_ns, next(arrivals), window))
                pending = loop.pending  # a sample waiting for its reference takes it now
                release(pending.stamp_ns if pending is not None
                        else loop.last_stamp_ns if loop.last_stamp_ns is not None else -1)
                advance()
            else:
                sample = cdr.decode_state(message.data)
                states.setdefault(sample.stamp_ns, sample)
                make_due(sample.stamp_ns)
        except ContractError:
            continue  # the node refuses these too
    report = RegressionReport(controller=loop.controller.name,
                              complete=reader.complete and not reader.problems)
    if loop.pending is not None:  # no reference the bag holds ever spanned this sample
        report.stuck_at_ns = loop.pending.stamp_ns
        report.held_references_ns = sorted(stamp for stamp, _, _ in held)
    for stamp in sorted(recorded):
        if stamp not in replayed:
            report.not_replayed += 1
            continue
        report.compared += 1
        a, b = recorded[stamp], replayed[stamp]
        if a == b or (math.isnan(a) and math.isnan(b)):
            report.equal += 1
        else:
            report.mismatches.append(Mismatch(stamp, a, b))
    report.not_recorded = len(replayed.keys() - recorded.keys())
    return report


def controller_parameters(params_files: Sequence[str], overrides: Sequence[str],
                          namespace: str = '') -> dict:
    """uwr_controller_node parameters from ROS params files, read as rcl reads them (the
    node in namespace), then name=value overrides; BagError in one line naming the nearest
    valid name for a key or parameter no node has."""
    try:
        table = ParameterTable.of(params_files)
        table.check(SCHEMA, namespace, nodes=[NODE])
        values = table.for_node(f'/{namespace}/{NODE}' if namespace else f'/{NODE}')
        given = ParameterTable()
        for item in overrides:
            name, sep, text = item.partition('=')
            if not sep or not name.rstrip(':'):
                raise BagError(f'-p {item}: expected name=value')
            _, rule_name, value = parse_override(f'{name.rstrip(":")}:={text}')
            given.add(f'/**/{NODE}', {rule_name: value}, f'-p {item}')
        given.check(SCHEMA, namespace, nodes=[NODE])
    except ParamsError as error:
        raise BagError(str(error)) from None
    values.update(given.for_node(f'/{NODE}'))  # the overrides win, whatever the files' order
    return values


def bag_namespace(reader: BagReader) -> str:
    """The namespace of the loop a bag (open_loop_bag) holds ('' at the root)."""
    topics = loop_topic_names(reader.topics)
    state = topics.get(contract.STATE.name, contract.STATE.name)
    return state[:-len(contract.STATE.name)].strip('/')


def build_parser() -> argparse.ArgumentParser:
    """The uwr_regress argument parser."""
    parser = argparse.ArgumentParser(
        prog=PROGRAM, description="Replay a bag's states and references into a fresh "
        'controller and compare its commands with the recorded ones.')
    parser.add_argument('bag', help='bag directory (or one .mcap file)')
    parser.add_argument('--params', action='append', default=[], metavar='FILE',
                        help='ROS parameters file, read as the node reads it (/**, '
                        'wildcards, the namespace; repeatable, as --params-file: the run '
                        "took config/uwr.yaml then its own); default: the node's defaults")
    parser.add_argument('-p', '--param', action='append', default=[], metavar='NAME=VALUE',
                        help='override one controller parameter (repeatable); the '
                        "controller defaults to the one the bag's status names")
    return parser


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Entry point of uwr_regress."""
    args = build_parser().parse_args(argv)

    def body() -> int:
        reader = open_loop_bag(args.bag)
        report = replay(reader, controller_parameters(args.params, args.param,
                                                      bag_namespace(reader)))
        summary = report.as_dict()
        print(json.dumps(summary, sort_keys=True))
        if summary['bit_for_bit']:
            print(f'{PROGRAM}: {report.compared} commands replayed bit for bit '
                  f'({report.controller})', file=sys.stderr)
            return 0
        first = report.mismatches[0] if report.mismatches else None
        where = (f'; first at t = {first.stamp_ns * 1e-9:.6f} s ({first.recorded!r} recorded, '
                 f'{first.replayed!r} replayed)' if first else '')
        if report.stuck_at_ns is not None:
            where += (f'; the replay waited from t = {report.stuck_at_ns * 1e-9:.6f} s on for '
                      'a reference spanning it')
        if (not args.params and not args.param and report.compared
                and len(report.mismatches) == report.compared):
            where += ('; replayed with the node defaults: if the run took --params files, '
                      'give uwr_regress the same ones, in the same order')
        print(f'{PROGRAM}: {len(report.mismatches)} of {report.compared} commands differ, '
              f'max |difference| {report.max_abs_difference:.6g} rad/s, '
              f'{report.not_replayed} not replayed{where}', file=sys.stderr)
        return 1

    return run_cli(PROGRAM, body)


if __name__ == '__main__':
    sys.exit(main())
