"""uwr_player over real DDS: timing, --rate, --start-offset, --topics, --loop, /clock."""

import os
import signal
import subprocess
import time

from conftest import console_script
import pytest
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, ReliabilityPolicy
from ros_helpers import RosContext, SpinningExecutor
from rosgraph_msgs.msg import Clock

from uwr_bag.metadata import QosProfile
from uwr_bag.msgdefs import serialize
from uwr_bag.writer import BagWriter
from uwr_msgs_json import contract
from uwr_msgs_json.ros.messages import encode_command, encode_state, time_to_ns
from uwr_msgs_json.ros.qos import qos_profile

# one pytest-xdist worker runs the module: its fixtures are made once
pytestmark = [pytest.mark.ros, pytest.mark.xdist_group('ros_player')]

COUNT = 100
SPACING_NS = 10_000_000
START_NS = 1_700_000_000_000_000_000


@pytest.fixture(scope='module')
def bag(tmp_path_factory):
    """1 s of states and commands, 10 ms apart, without /clock."""
    path = tmp_path_factory.mktemp('player') / 'bag'
    with BagWriter(str(path)) as writer:
        for spec in (contract.STATE, contract.COMMAND):
            writer.add_topic(spec.name, spec.type_name,
                             [QosProfile(depth=1000, durability='transient_local')])
        for index in range(COUNT):
            log = START_NS + index * SPACING_NS
            writer.write(contract.STATE.name, log, serialize(
                encode_state(index * SPACING_NS, 0.001 * index, 0.0), contract.STATE.type_name))
            writer.write(contract.COMMAND.name, log + 1, serialize(
                encode_command(index * SPACING_NS, float(index)), contract.COMMAND.type_name))
    return path


class Listener(Node):
    """States with the time the player sent each, commands, and the clock values."""

    def __init__(self, context) -> None:
        """Subscribe to state, command and /clock, as an observer: it keeps every message (a
        consumer keeps the newest 10, and a listener held up by a loaded host would lose some)."""
        super().__init__('player_listener', context=context)
        self.states, self.commands, self.clock = [], [], []
        state_type, command_type = type(encode_state(0, 0, 0)), type(encode_command(0, 0))
        self.create_subscription(state_type, contract.STATE.name,
                                 self._on_state, qos_profile(contract.STATE, 'observer'))
        self.create_subscription(command_type, contract.COMMAND.name,
                                 lambda m: self.commands.append(m),
                                 qos_profile(contract.COMMAND, 'observer'))
        self.create_subscription(Clock, contract.CLOCK.name,
                                 lambda m: self.clock.append(time_to_ns(m.clock)), 100)

    def _on_state(self, message, info) -> None:
        """Keep the state with its source timestamp [s]: when the player wrote it, so the
        pace is the player's, not this listener's (late in a loaded test process)."""
        self.states.append((info['source_timestamp'] * 1e-9, message))


@pytest.fixture
def listener():
    """A Listener spinning on a domain of its own; yields (node, env)."""
    ros = RosContext()
    node = Listener(ros.context)
    executor = SingleThreadedExecutor(context=ros.context)
    executor.add_node(node)
    spinner = SpinningExecutor(executor)
    env = {**os.environ, 'ROS_DOMAIN_ID': str(ros.domain_id),
           'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST'}
    yield node, env, spinner
    spinner.stop()
    node.destroy_node()
    ros.close()


def play(bag, env, *arguments):
    """Run uwr_player to the end."""
    done = subprocess.run([console_script('uwr_player'), str(bag), '--wait-for-subscribers',
                           '20', *arguments], capture_output=True, text=True, timeout=60,
                          env=env)
    assert done.returncode == 0, done.stderr
    return done


@pytest.mark.slow
def test_rate_keeps_the_recorded_pace_scaled_and_generates_clock(bag, listener):
    node, env, spinner = listener
    play(bag, env, '--rate', '2')
    assert spinner.wait_for(lambda: len(node.states) == COUNT, 10)
    span = node.states[-1][0] - node.states[0][0]
    assert 0.35 < span < 0.9  # 0.99 s of bag at 2x
    assert [time_to_ns(m.header.stamp) for _, m in node.states] == [
        i * SPACING_NS for i in range(COUNT)]
    assert node.clock == sorted(node.clock) and len(node.clock) > 10
    assert START_NS <= node.clock[0] and node.clock[-1] <= START_NS + COUNT * SPACING_NS * 1.2


def test_start_offset_and_topics_select(bag, listener):
    node, env, spinner = listener
    play(bag, env, '--start-offset', '0.5', '--topics', contract.STATE.name)
    assert spinner.wait_for(lambda: len(node.states) == COUNT // 2, 10)
    time.sleep(0.2)
    assert len(node.states) == COUNT // 2 and node.commands == []
    assert time_to_ns(node.states[0][1].header.stamp) == (COUNT // 2) * SPACING_NS


def test_loop_plays_again_until_sigint(bag, listener):
    node, env, spinner = listener
    player = subprocess.Popen([console_script('uwr_player'), str(bag), '--loop', '--rate', '5',
                               '--wait-for-subscribers', '20'], env=env,
                              stderr=subprocess.PIPE, text=True)
    try:
        assert spinner.wait_for(lambda: len(node.states) > 2 * COUNT, 30)
        offered = node.get_publishers_info_by_topic(contract.STATE.name)[0].qos_profile
        assert offered.durability == DurabilityPolicy.TRANSIENT_LOCAL  # as recorded
        assert offered.reliability == ReliabilityPolicy.RELIABLE
    finally:
        player.send_signal(signal.SIGINT)
        _, errors = player.communicate(timeout=20)
    assert player.returncode == 0 and 'Traceback' not in errors


def test_unknown_topic_is_refused(bag):
    done = subprocess.run([console_script('uwr_player'), str(bag), '--topics', '/nope'],
                          capture_output=True, text=True, timeout=30)
    assert done.returncode == 2
    assert done.stderr.strip() == 'uwr_player: error: --topics: not in the bag: /nope'


def test_an_estop_under_any_namespace_is_played_only_when_named(tmp_path):
    """A bag of robot1's loop holds /robot1/uwr/estop: replayed, its true and false reached
    the live loop's e-stop (only the exact /uwr/estop was left out)."""
    from std_msgs.msg import Bool

    from uwr_bag.nodes.player_node import Player, _check, build_parser
    path = tmp_path / 'bag'
    estops = ('/uwr/estop', '/robot1/uwr/estop', '/robot1/robot2/uwr/estop')
    with BagWriter(str(path)) as writer:
        writer.add_topic(contract.STATE.name, contract.STATE.type_name, [])
        for name in estops:
            writer.add_topic(name, contract.ESTOP.type_name, [])
            writer.write(name, START_NS, serialize(Bool(data=True), contract.ESTOP.type_name))
        writer.write(contract.STATE.name, START_NS, serialize(
            encode_state(0, 0.0, 0.0), contract.STATE.type_name))
    ros = RosContext()
    node = Node('uwr_test_player', context=ros.context)
    try:
        for argv, topics in (([], [contract.STATE.name]),
                             (['--topics', '/robot1/uwr/estop'], ['/robot1/uwr/estop'])):
            args = build_parser().parse_args([str(path), *argv])
            assert Player(node, _check(args), args).topics == topics
    finally:
        node.destroy_node()
        ros.close()
    assert [name for name in (*estops, '/uwr/estop_log', '/uwr/state')
            if contract.is_operator_topic(name)] == list(estops)
