"""uwr_player: replays a bag with its original timing, on its recorded QoS, with /clock.

/clock: the recorded /clock is replayed when the bag has one (the sim owned time), else the
player publishes the bag's own timeline (log times) at --clock-hz, so nodes with
use_sim_time follow the bag.
"""

import argparse
import sys
import time
from typing import Dict, Optional, Sequence

import rclpy
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions
from rclpy.utilities import remove_ros_args
from rosgraph_msgs.msg import Clock

from uwr_bag.errors import BagError
from uwr_bag.reader import BagReader, check_intact
from uwr_bag.ros.qos import to_rclpy
from uwr_msgs_json import contract, early_signals
from uwr_msgs_json.errors import ContractError
from uwr_msgs_json.ros.messages import message_class, ns_to_time
from uwr_msgs_json.ros.middleware import end_process_keeping_participant
from uwr_msgs_json.ros.serialized_node import ACK_TIMEOUT_S

__all__ = ['build_parser', 'main']

PROGRAM = 'uwr_player'
CLOCK_MODES = ('auto', 'bag', 'generate', 'none')


def build_parser() -> argparse.ArgumentParser:
    """The uwr_player argument parser."""
    parser = argparse.ArgumentParser(prog=PROGRAM, description='Replay a rosbag2 MCAP bag.')
    parser.add_argument('bag', help='bag directory (or one .mcap file)')
    parser.add_argument('--rate', type=float, default=1.0, help='playback speed factor')
    parser.add_argument('--start-offset', type=float, default=0.0,
                        help='skip this much of the bag [s]')
    parser.add_argument('--loop', action='store_true', help='play again and again')
    parser.add_argument('--topics', nargs='+', help='only these topics')
    parser.add_argument('--clock', choices=CLOCK_MODES, default='auto',
                        help='auto: the recorded /clock if any, else generate')
    parser.add_argument('--clock-hz', type=float, default=100.0,
                        help='rate of a generated /clock [Hz]')
    parser.add_argument('--wait-for-subscribers', type=float, default=0.0, metavar='S',
                        help='wait up to S seconds for every topic to have a subscriber')
    return parser


def _check(args: argparse.Namespace) -> BagReader:
    if not 0.0 < args.rate <= 1000.0:
        raise BagError(f'--rate must be in (0, 1000], got {args.rate}')
    if args.start_offset < 0.0:
        raise BagError(f'--start-offset must be >= 0, got {args.start_offset}')
    if not 0.0 < args.clock_hz <= 10_000.0:
        raise BagError(f'--clock-hz must be in (0, 10000], got {args.clock_hz}')
    reader = BagReader(args.bag)
    check_intact(reader.scan())
    if not reader.complete:
        print(f'{PROGRAM}: warning: {args.bag} was not closed; playing what it holds: '
              f'{"; ".join(reader.problems)}', file=sys.stderr)
    unknown = sorted(set(args.topics or ()) - set(reader.topics))
    if unknown:
        raise BagError(f'--topics: not in the bag: {", ".join(unknown)}')
    return reader


class Player:
    """Publishes a bag's messages on a node, at their recorded pace divided by rate."""

    def __init__(self, node: Node, reader: BagReader, args: argparse.Namespace) -> None:
        """One publisher per played topic, with the recorded (first offered) QoS."""
        self.node = node
        self.reader = reader
        self.args = args
        # an operator's topic (the e-stop, under any namespace) is played only when named in
        # --topics: a replayed stop would latch the live loop's, a replayed release clear it
        self.topics = list(args.topics or [name for name in reader.topics
                                           if not contract.is_operator_topic(name)])
        has_clock = contract.CLOCK.name in reader.topics
        mode = args.clock if args.clock != 'auto' else ('bag' if has_clock else 'generate')
        if mode != 'bag' and contract.CLOCK.name in self.topics:
            self.topics.remove(contract.CLOCK.name)  # one time source only
        self.generate_clock = mode == 'generate'
        self.publishers: Dict[str, object] = {}
        for name in self.topics:
            info = reader.topics[name]
            offered = info.offered_qos_profiles
            qos = to_rclpy(offered[0]) if offered else to_rclpy_default()
            self.publishers[name] = node.create_publisher(message_class(info.type), name, qos)
        self.clock_pub = (node.create_publisher(Clock, contract.CLOCK.name, 10)
                          if self.generate_clock else None)
        self.played = 0

    def wait_for_subscribers(self, timeout: float) -> None:
        """Wait (at most timeout s) until every publisher has a subscriber."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline and not all(
                publisher.get_subscription_count() for publisher in self.publishers.values()):
            time.sleep(0.02)

    def play_once(self, stop) -> None:
        """One pass over the bag."""
        first: Optional[int] = None
        started = time.monotonic()
        offset_ns = round(self.args.start_offset * 1e9)
        next_clock = 0.0
        for message in self.reader.in_log_time_order(self.topics):
            if stop():
                return
            if first is None:
                first = message.log_time_ns
            elapsed_ns = message.log_time_ns - first - offset_ns
            if elapsed_ns < 0:
                continue
            due = started + elapsed_ns * 1e-9 / self.args.rate
            while True:
                now = time.monotonic()
                if self.generate_clock and now >= next_clock:
                    bag_ns = first + offset_ns + round((now - started) * self.args.rate * 1e9)
                    self.clock_pub.publish(Clock(clock=ns_to_time(bag_ns)))
                    next_clock = now + 1.0 / self.args.clock_hz
                if now >= due or stop():
                    break
                time.sleep(min(due - now, max(0.0, next_clock - now) if self.generate_clock
                               else due - now, 0.05))
            self.publishers[message.topic].publish(message.data)
            self.played += 1

    def finish(self) -> None:
        """Let subscribers acknowledge what was sent (ACK_TIMEOUT_S in all, as nodes do)."""
        deadline = time.monotonic() + ACK_TIMEOUT_S
        for publisher in self.publishers.values():
            left = max(0.0, deadline - time.monotonic())
            publisher.wait_for_all_acked(Duration(nanoseconds=int(left * 1e9)))


def to_rclpy_default():
    """The profile for a topic recorded without QoS: reliable, volatile, depth 1000."""
    from uwr_bag.metadata import QosProfile
    return to_rclpy(QosProfile())


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Entry point of uwr_player; exits 0 at the end or on SIGINT/SIGTERM, 2 on bad input."""
    raw = list(sys.argv[1:] if argv is None else argv)
    args = build_parser().parse_args(remove_ros_args(['uwr_player', *raw])[1:])
    try:
        reader = _check(args)
    except (BagError, OSError) as error:
        print(f'{PROGRAM}: error: {error}', file=sys.stderr)
        return 2
    stop = early_signals.STOP  # set already if a signal came while the player started
    early_signals.install()
    rclpy.init(args=['uwr_player', *raw], signal_handler_options=SignalHandlerOptions.NO)
    node = Node('uwr_player')
    code = 0
    try:
        player = Player(node, reader, args)
        if args.wait_for_subscribers > 0:
            player.wait_for_subscribers(args.wait_for_subscribers)
        while not stop.is_set():
            player.play_once(stop.is_set)
            if not args.loop:
                break
        player.finish()
        print(f'{PROGRAM}: played {player.played} messages', file=sys.stderr)
    except (BagError, ContractError) as error:  # ContractError: a type not installed here
        print(f'{PROGRAM}: error: {error}', file=sys.stderr)
        code = 2
    finally:
        node.destroy_node()  # its endpoints; the DDS participant is the context's
    if early_signals.PROCESS_ENTRY.is_set():  # its own process: leave it as nodes do
        end_process_keeping_participant(code)
    rclpy.try_shutdown()
    return code


if __name__ == '__main__':
    sys.exit(main())
