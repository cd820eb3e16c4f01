"""uwr_estop: publish the e-stop (or its release) on /uwr/estop, as an operator's button does,
and wait until the nodes that act on it say they took it.

Reliable and transient-local: every node running gets it at once; with --hold the publisher
stays (until SIGINT or SIGTERM), so a node started meanwhile gets it too. Each acting node's
e-stop guard acknowledges the message it took on /diagnostics (status `<node>: estop`, with
the message's source timestamp): uwr_estop names the nodes that confirmed and exits 1 when
one it waited for did not (the controller always; the sim and the bridge when they run).
"""

import argparse
import sys
import time
from typing import Dict, Optional, Sequence

from diagnostic_msgs.msg import DiagnosticArray
import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions
from std_msgs.msg import Bool

from uwr_msgs_json import contract, early_signals
from uwr_msgs_json.ros.estop_guard import GUARD_SUFFIX, estop_status_name
from uwr_msgs_json.ros.middleware import end_process_keeping_participant
from uwr_msgs_json.ros.qos import qos_profile

__all__ = ['main', 'interrupted_at_start', 'ACTING_NODES', 'REQUIRED_NODES']

#: The nodes that act on the e-stop (each runs an e-stop guard).
ACTING_NODES = ('uwr_controller_node', 'uwr_sim_node', 'uwr_station_bridge')
#: Waited for whether or not they are seen running: the one node that commands the thrusters.
REQUIRED_NODES = ('uwr_controller_node',)


def _acting_nodes_seen(node: Node, topic: str) -> set:
    """The acting nodes whose e-stop guard subscribes to topic."""
    return {info.node_name[:-len(GUARD_SUFFIX)]
            for info in node.get_subscriptions_info_by_topic(topic)
            if info.node_name.endswith(GUARD_SUFFIX)
            and info.node_name[:-len(GUARD_SUFFIX)] in ACTING_NODES}


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Publish true (or false with --release); 0 once every acting node confirmed it."""
    parser = argparse.ArgumentParser(
        prog='uwr_estop', description=f'Publish the e-stop on {contract.ESTOP.name}: the '
        'controller, the sim and the bridge command zero and stay disarmed until it is '
        'released and they are activated again. Waits for each of them to confirm.')
    parser.add_argument('--release', action='store_true', help='publish false (clear it)')
    parser.add_argument('--hold', action='store_true',
                        help='keep publishing once a second until SIGINT or SIGTERM, so nodes '
                        'started meanwhile get it too')
    parser.add_argument('--namespace', default='', metavar='NS', help="the loop's namespace")
    parser.add_argument('--expect', action='append', choices=ACTING_NODES, metavar='NODE',
                        help='wait for this node to confirm (repeatable; default: '
                        f'{", ".join(REQUIRED_NODES)} and every acting node running)')
    parser.add_argument('--timeout', type=float, default=5.0,
                        help='seconds to wait for the nodes to be found and to confirm [s]')
    args = parser.parse_args(argv)
    stop = early_signals.STOP
    early_signals.install()
    context = Context()
    rclpy.init(context=context, args=list(contract.OPERATOR_ARGUMENTS),
               signal_handler_options=SignalHandlerOptions.NO)
    space = args.namespace.strip('/')
    node = Node('uwr_estop', context=context, namespace='/' + space,
                start_parameter_services=False)
    publisher = node.create_publisher(Bool, contract.ESTOP.endpoint_name,
                                      qos_profile(contract.ESTOP))
    wanted = not args.release
    taken: Dict[str, Dict[str, str]] = {}  # node -> the values of its acknowledgement
    window = [0, 0]  # the source timestamp of our message lies in here [ns]

    def on_diagnostics(message: DiagnosticArray) -> None:
        for status in message.status:
            owner = status.hardware_id
            if status.name != estop_status_name(owner):
                continue
            values = {value.key: value.value for value in status.values}
            if window[0] <= int(values.get('taken_stamp_ns', -1)) <= window[1]:
                taken[owner] = values
    # the loop's /diagnostics (a launcher remaps it into the namespace). Transient-local:
    # an acknowledgement sent before this subscription matched the guard's publisher (a
    # separate match from the guard's with the e-stop publisher) comes from its history
    # (a --hold run once waited 5 s for one it had missed); the window picks out ours.
    diagnostics = f'/{space}{contract.DIAGNOSTICS.name}' if space else contract.DIAGNOSTICS.name
    node.create_subscription(DiagnosticArray, diagnostics, on_diagnostics,
                             qos_profile(contract.DIAGNOSTICS, 'observer'))
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    word = 'released' if args.release else 'e-stop'
    try:
        deadline = time.monotonic() + args.timeout
        expected = set(args.expect or REQUIRED_NODES)
        while not stop.is_set() and time.monotonic() < deadline:  # find who acts on it
            seen = _acting_nodes_seen(node, publisher.topic_name)
            if not args.expect:
                expected |= seen
            if expected <= seen and publisher.get_subscription_count() > 0:
                break
            time.sleep(0.05)
        window[0] = time.time_ns()
        publisher.publish(Bool(data=wanted))
        window[1] = time.time_ns()
        confirmed = lambda: {name for name, values in taken.items()  # noqa: E731
                             if values.get('estop') == str(wanted).lower()
                             and (not wanted or values.get('armed') == 'false')}
        while not stop.is_set() and time.monotonic() < deadline \
                and not expected <= confirmed():
            executor.spin_once(timeout_sec=0.05)
        done = confirmed()
        missing = sorted(expected - done)
        print(f'uwr_estop: {word} published; confirmed by '
              f'{", ".join(sorted(done)) or "no node"}'
              + (f'; not confirmed by {", ".join(missing)} within {args.timeout:g} s'
                 if missing else ''), file=sys.stderr)
        while args.hold and not stop.is_set():
            stop.wait(1.0)
            publisher.publish(Bool(data=wanted))
        code = 1 if missing else 0
    finally:
        executor.shutdown()
        node.destroy_node()  # its endpoints: the subscribers unmatch them at once
    if early_signals.PROCESS_ENTRY.is_set():  # its own process: leave it as the nodes do
        end_process_keeping_participant(code)
    rclpy.try_shutdown(context=context)
    return code


def interrupted_at_start() -> int:
    """A signal before main ran: nothing was published (exit code 1, as for no subscriber)."""
    print('uwr_estop: interrupted before anything was published', file=sys.stderr)
    return 1
