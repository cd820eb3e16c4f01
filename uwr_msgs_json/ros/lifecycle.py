"""Drive managed nodes through their standard lifecycle services, as a lifecycle manager (or
`ros2 lifecycle set`) does; and uwr_lifecycle, that command for a machine without ros2cli."""

import argparse
import sys
import threading
from typing import Dict, Iterable, Optional, Sequence

from lifecycle_msgs.msg import Transition
from lifecycle_msgs.srv import ChangeState, GetState
import rclpy
from rclpy.context import Context
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions

from uwr_msgs_json.ros.support import BackgroundSpinner, make_executor

__all__ = ['TRANSITIONS', 'LifecycleError', 'LifecycleClient', 'main']

#: The transitions a manager asks for, by the label `ros2 lifecycle set` takes.
TRANSITIONS = {'configure': Transition.TRANSITION_CONFIGURE,
               'activate': Transition.TRANSITION_ACTIVATE,
               'deactivate': Transition.TRANSITION_DEACTIVATE,
               'cleanup': Transition.TRANSITION_CLEANUP,
               'shutdown': None}  # by label: its id depends on the state it leaves


class LifecycleError(RuntimeError):
    """A lifecycle service did not answer, or refused the transition; the text says which."""


class LifecycleClient:
    """change_state and get_state clients of managed nodes, made on a node that another
    thread spins (the calls wait on their futures)."""

    def __init__(self, node: Node, names: Iterable[str]) -> None:
        """Clients for each node name (relative names resolve in node's namespace)."""
        self._change: Dict[str, object] = {}
        self._get: Dict[str, object] = {}
        for name in names:
            self._change[name] = node.create_client(ChangeState, f'{name}/change_state')
            self._get[name] = node.create_client(GetState, f'{name}/get_state')

    def wait_for_services(self, name: str, timeout: float) -> bool:
        """True once name's lifecycle services are up (False after timeout [s])."""
        return (self._change[name].wait_for_service(timeout_sec=timeout)
                and self._get[name].wait_for_service(timeout_sec=timeout))

    def change(self, name: str, transition: str, timeout: float = 10.0) -> None:
        """Make name take transition; LifecycleError if it did not."""
        if transition not in TRANSITIONS:
            raise LifecycleError(f'transition must be one of {", ".join(TRANSITIONS)}, '
                                 f'got {transition!r}')
        request = ChangeState.Request()
        if TRANSITIONS[transition] is None:
            request.transition.label = transition
        else:
            request.transition.id = TRANSITIONS[transition]
        response = self._call(self._change[name], request, name, timeout)
        if not response.success:
            raise LifecycleError(f'{name} refused {transition} (in state '
                                 f'{self.state(name, timeout)}; its log says why)')

    def state(self, name: str, timeout: float = 10.0) -> str:
        """name's current lifecycle state label."""
        return self._call(self._get[name], GetState.Request(), name, timeout).current_state.label

    def _call(self, client, request, name: str, timeout: float):
        if not client.wait_for_service(timeout_sec=timeout):
            raise LifecycleError(f'{client.srv_name} did not come up within {timeout:g} s '
                                 f'(is {name} running, and a managed node?)')
        done = threading.Event()
        future = client.call_async(request)
        future.add_done_callback(lambda _: done.set())
        if not done.wait(timeout):
            future.cancel()
            raise LifecycleError(f'{client.srv_name} did not answer within {timeout:g} s')
        return future.result()


def main(argv: Optional[Sequence[str]] = None) -> int:
    """uwr_lifecycle get NODE | set NODE TRANSITION (ros2 lifecycle's two commands)."""
    parser = argparse.ArgumentParser(
        prog='uwr_lifecycle', description="Get or change a managed node's lifecycle state "
        '(what `ros2 lifecycle get/set` do on a full ROS 2 install).')
    commands = parser.add_subparsers(dest='command', required=True)
    get = commands.add_parser('get', help='print the current state')
    get.add_argument('node', help='node name, e.g. /uwr_controller_node')
    change = commands.add_parser('set', help='trigger a transition')
    change.add_argument('node', help='node name, e.g. /uwr_controller_node')
    change.add_argument('transition', choices=list(TRANSITIONS))
    parser.add_argument('--timeout', type=float, default=10.0, help='seconds to wait [s]')
    args = parser.parse_args(argv)
    context = Context()
    rclpy.init(context=context, signal_handler_options=SignalHandlerOptions.NO)
    node = Node('uwr_lifecycle', context=context, start_parameter_services=False)
    client = LifecycleClient(node, [args.node])
    executor = make_executor(context, 'single')
    executor.add_node(node)
    spinner = BackgroundSpinner(executor)
    try:
        if args.command == 'get':
            print(client.state(args.node, args.timeout))
        else:
            client.change(args.node, args.transition, args.timeout)
            print(f'{args.node}: {client.state(args.node, args.timeout)}')
        return 0
    except LifecycleError as error:
        print(f'uwr_lifecycle: error: {error}', file=sys.stderr)
        return 1
    finally:
        spinner.stop()
        node.destroy_node()
        rclpy.try_shutdown(context=context)
