"""uwr_estop: publish the e-stop (or its release) on /uwr/estop, as an operator's button does.

Reliable and transient-local: every node running gets it at once; with --hold the publisher
stays (until SIGINT or SIGTERM), so a node started meanwhile gets it too.
"""

import argparse
import sys
import time
from typing import Optional, Sequence

import rclpy
from rclpy.context import Context
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions
from std_msgs.msg import Bool

from uwr_msgs_json import contract, early_signals
from uwr_msgs_json.ros.support import end_process_keeping_participant, qos_profile

__all__ = ['main', 'interrupted_at_start']


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Publish true (or false with --release); 0 once every subscriber acknowledged it."""
    parser = argparse.ArgumentParser(
        prog='uwr_estop', description=f'Publish the e-stop on {contract.ESTOP.name}: the '
        'controller and the bridge command zero and stay disarmed until it is released and '
        'they are activated again.')
    parser.add_argument('--release', action='store_true', help='publish false (clear it)')
    parser.add_argument('--hold', action='store_true',
                        help='keep publishing once a second until SIGINT or SIGTERM, so nodes '
                        'started meanwhile get it too')
    parser.add_argument('--namespace', default='', metavar='NS', help="the loop's namespace")
    parser.add_argument('--timeout', type=float, default=5.0,
                        help='seconds to wait for the subscribers to acknowledge [s]')
    args = parser.parse_args(argv)
    stop = early_signals.STOP
    early_signals.install()
    context = Context()
    rclpy.init(context=context, signal_handler_options=SignalHandlerOptions.NO)
    node = Node('uwr_estop', context=context, namespace='/' + args.namespace.strip('/'),
                start_parameter_services=False)
    publisher = node.create_publisher(Bool, contract.ESTOP.endpoint_name,
                                      qos_profile(contract.ESTOP))
    message = Bool(data=not args.release)
    word = 'released' if args.release else 'e-stop'
    try:
        deadline = time.monotonic() + args.timeout
        while publisher.get_subscription_count() == 0 and time.monotonic() < deadline \
                and not stop.is_set():
            time.sleep(0.05)
        publisher.publish(message)
        acked = publisher.wait_for_all_acked(Duration(seconds=args.timeout))
        count = publisher.get_subscription_count()
        print(f'uwr_estop: {word} published to {count} subscriber(s)'
              + ('' if acked else ', not all acknowledged'), file=sys.stderr)
        while args.hold and not stop.is_set():
            stop.wait(1.0)
            publisher.publish(message)
        code = 0 if acked and count else 1
    finally:
        node.destroy_node()  # its endpoints: the subscribers unmatch them at once
    if early_signals.PROCESS_ENTRY.is_set():  # its own process: leave it as the nodes do
        end_process_keeping_participant(code)
    rclpy.try_shutdown(context=context)
    return code


def interrupted_at_start() -> int:
    """A signal before main ran: nothing was published (exit code 1, as for no subscriber)."""
    print('uwr_estop: interrupted before anything was published', file=sys.stderr)
    return 1
