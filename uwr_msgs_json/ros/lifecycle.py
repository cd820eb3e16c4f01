"""Drive managed nodes through their standard lifecycle services, as a lifecycle manager (or
`ros2 lifecycle set`) does; and uwr_lifecycle, that command for a machine without ros2cli."""

import argparse
import collections
import sys
import threading
import time
from typing import Callable, Dict, Iterable, Optional, Sequence

from lifecycle_msgs.msg import Transition
from lifecycle_msgs.srv import ChangeState, GetState
from rcl_interfaces.msg import Log
from rcl_interfaces.srv import SetParameters
import rclpy
from rclpy.context import Context
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions

from uwr_msgs_json import contract
from uwr_msgs_json.ros.executors import BackgroundSpinner, make_executor

__all__ = ['TRANSITIONS', 'LifecycleError', 'LifecycleInterrupted', 'LifecycleClient', 'main']

#: The transitions a manager asks for, by the label `ros2 lifecycle set` takes.
TRANSITIONS = {'configure': Transition.TRANSITION_CONFIGURE,
               'activate': Transition.TRANSITION_ACTIVATE,
               'deactivate': Transition.TRANSITION_DEACTIVATE,
               'cleanup': Transition.TRANSITION_CLEANUP,
               'shutdown': None}  # by label: its id depends on the state it leaves
#: The state each transition ends in when it succeeds.
GOALS = {'configure': 'inactive', 'activate': 'active', 'deactivate': 'inactive',
         'cleanup': 'unconfigured', 'shutdown': 'finalized'}
#: How long one call waits for its answer before it is asked again [s]: a request or a
#: response can be lost to a server that was just (re)started, whose endpoints the client's
#: participant has not fully matched yet, and a service call is never resent by DDS.
ATTEMPT_S = 2.0
#: How long a refusal waits for the node's own reason on /rosout [s] (it is logged before the
#: answer is sent, but comes on a topic of its own).
REASON_WAIT_S = 1.0
#: As rcl publishes /rosout (reliable, transient-local): a line logged before this
#: subscription matched still comes.
ROSOUT_QOS = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.TRANSIENT_LOCAL)


class LifecycleError(RuntimeError):
    """A lifecycle service did not answer, or refused the transition; the text says which."""


class LifecycleInterrupted(LifecycleError):
    """A call given up because the caller was interrupted (a signal), not for its answer."""


class LifecycleClient:
    """change_state and get_state clients of managed nodes (and set_parameters of any node),
    made on a node that another thread spins (the calls wait on their futures)."""

    def __init__(self, node: Node, names: Iterable[str],
                 interrupted: Callable[[], bool] = lambda: False) -> None:
        """Clients for each node name (relative names resolve in node's namespace); a call
        waiting for an answer ends with LifecycleInterrupted once interrupted() is true."""
        self.retries = 0  # calls asked again after ATTEMPT_S without an answer
        self._node = node
        self._interrupted = interrupted
        self._set: Dict[str, object] = {}
        self._change: Dict[str, object] = {}
        self._get: Dict[str, object] = {}
        self._logged: Dict[str, collections.deque] = {}  # logger -> its recent (time, line)
        for name in names:
            self._change[name] = node.create_client(ChangeState, f'{name}/change_state')
            self._get[name] = node.create_client(GetState, f'{name}/get_state')
            self._logged[self._logger_name(name)] = collections.deque(maxlen=20)
        node.create_subscription(Log, '/rosout', self._on_log, ROSOUT_QOS)

    def _fully_qualified(self, name: str) -> str:
        if name.startswith('/'):
            return name
        return f'{self._node.get_namespace().rstrip("/")}/{name}'

    def _logger_name(self, name: str) -> str:
        """The logger name of the node called name: rcl's, namespace dots and all."""
        return self._fully_qualified(name).lstrip('/').replace('/', '.')

    def _on_log(self, line: Log) -> None:
        lines = self._logged.get(line.name)
        if lines is not None and line.level >= Log.ERROR:
            lines.append((line.stamp.sec * 1_000_000_000 + line.stamp.nanosec, line.msg))

    def _refusal(self, name: str, transition: str, state: str, asked_ns: int) -> str:
        """Why name refused: another node of its name on the domain, else the error it
        logged since asked_ns (its wall clock), else where to look."""
        fully_qualified = self._fully_qualified(name)
        twins = sum(1 for node, namespace in self._node.get_node_names_and_namespaces()
                    if f'{namespace.rstrip("/")}/{node}' == fully_qualified)
        head = f'{name} refused {transition} (in state {state})'
        if twins > 1:
            return (f'{head}: {twins} nodes named {fully_qualified} are on ROS_DOMAIN_ID '
                    f'{self._node.context.get_domain_id()}: another loop runs there; give '
                    'each loop its own --domain-id (or --namespace)')
        lines = self._logged[self._logger_name(name)]
        deadline = time.monotonic() + REASON_WAIT_S
        while True:
            said = [text for stamp, text in list(lines) if stamp >= asked_ns]
            if said:
                return f'{head}: {said[-1]}'
            if time.monotonic() >= deadline or self._interrupted():
                return f'{head}; its log says why'
            time.sleep(0.05)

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
        deadline = time.monotonic() + timeout
        asked_ns = time.time_ns() - 50_000_000  # (another machine's clock may be a bit behind)
        while True:
            response = self._call(self._change[name], request, name, deadline, once=True)
            if response is not None and response.success:
                return
            # refused, or no answer: the request or only its response may have been lost
            state = self.state(name, max(0.0, deadline - time.monotonic()))
            if state == GOALS[transition]:
                return  # it took the transition; the answer was what got lost
            if response is not None:
                raise LifecycleError(self._refusal(name, transition, state, asked_ns))
            if time.monotonic() >= deadline:
                raise LifecycleError(f'{name}: no answer to {transition} within '
                                     f'{timeout:g} s (in state {state})')
            self.retries += 1

    def set_parameters(self, name: str, values: Dict[str, object],
                       timeout: float = 10.0) -> None:
        """Set name's parameters as `ros2 param set` does (asked again when no answer came:
        setting a value twice is setting it once); LifecycleError with the node's reason
        when it refused one."""
        if name not in self._set:
            self._set[name] = self._node.create_client(SetParameters, f'{name}/set_parameters')
        request = SetParameters.Request(parameters=[
            Parameter(key, value=value).to_parameter_msg() for key, value in values.items()])
        response = self._call(self._set[name], request, name, time.monotonic() + timeout)
        for key, result in zip(values, response.results):
            if not result.successful:
                raise LifecycleError(f'{name} refused {key}: {result.reason}')

    def state(self, name: str, timeout: float = 10.0) -> str:
        """name's current lifecycle state label."""
        response = self._call(self._get[name], GetState.Request(), name,
                              time.monotonic() + timeout)
        return response.current_state.label

    def _call(self, client, request, name: str, deadline: float, once: bool = False):
        """The response, asking again every ATTEMPT_S until deadline (once: None after one
        unanswered attempt); LifecycleError when the service never came up or answered."""
        if not client.wait_for_service(timeout_sec=max(0.0, deadline - time.monotonic())):
            raise LifecycleError(f'{client.srv_name} did not come up in time '
                                 f'(is {name} running, and a managed node?)')
        while True:
            done = threading.Event()
            future = client.call_async(request)
            future.add_done_callback(lambda _, done=done: done.set())
            answered = self._wait(done, max(0.0, min(ATTEMPT_S, deadline - time.monotonic())))
            if answered:
                return future.result()
            future.cancel()
            client.remove_pending_request(future)
            if answered is None:
                raise LifecycleInterrupted(f'{client.srv_name}: interrupted while waiting for '
                                           'its answer')
            if once:
                return None
            if time.monotonic() >= deadline:
                raise LifecycleError(f'{client.srv_name} did not answer in time')
            self.retries += 1

    def _wait(self, done: threading.Event, timeout: float) -> Optional[bool]:
        """Whether done was set within timeout [s]; None once interrupted() (checked every
        0.1 s)."""
        deadline = time.monotonic() + timeout
        while not done.wait(max(0.0, min(0.1, deadline - time.monotonic()))):
            if self._interrupted():
                return None
            if time.monotonic() >= deadline:
                return False
        return True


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
    rclpy.init(context=context, args=list(contract.OPERATOR_ARGUMENTS),
               signal_handler_options=SignalHandlerOptions.NO)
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
