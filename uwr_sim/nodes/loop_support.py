"""What the plant-side nodes (uwr_sim_node, uwr_station_bridge) share on the ROS side: their
loop parameters, their PlantSide built from them, their topics, and the command decode."""

import time
from typing import Callable, Dict, Optional, Tuple

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import WrenchStamped
from nav_msgs.msg import Odometry
from rosgraph_msgs.msg import Clock as ClockMessage
from sensor_msgs.msg import JointState

from uwr_msgs_json import cdr, contract
from uwr_msgs_json.codec import CommandSample
from uwr_msgs_json.contract import MODES
from uwr_msgs_json.errors import ContractError
from uwr_msgs_json.ros.support import (
    declare_parameter,
    declare_realtime_priority,
    diagnostic_array,
)
from uwr_msgs_json.time_base import period_nanoseconds
from uwr_sim.plant_side import PlantSide

__all__ = ['declare_loop_parameters', 'plant_side', 'decode_command', 'PlantTopics']


def declare_loop_parameters(node) -> Tuple[str, int, Optional[int]]:
    """Declare what every plant-side node shares (the sim node, the station bridge).

    Returns (mode, control period [ns], lockstep steps to run or None).
    """
    declare_parameter(node, 'mode', 'lockstep', 'lockstep | realtime', read_only=True)
    declare_parameter(node, 'control_period', 0.01, 'control period [s]', 1e-4, 10.0,
                      read_only=True)
    declare_parameter(node, 'duration', 0.0, 'simulated time to run [s]; 0 runs for ever',
                      0.0, 1e9, read_only=True)
    declare_parameter(node, 'min_state_subscribers', 1,
                      'lockstep: matched /uwr/state subscribers needed to start', 0, 100)
    declare_parameter(node, 'min_clock_subscribers', 0,
                      'lockstep: matched /clock subscribers needed to start', 0, 100)
    declare_parameter(node, 'step_timeout', 1.0,
                      'lockstep: wall time [s] before the current step is sent again',
                      1e-3, 3600.0)
    declare_parameter(node, 'command_timeout', 0.25,
                      'realtime: no command for this long [s] of wall time: thrust '
                      'command 0 (the plant-side fail-safe, as on the robot)', 1e-3, 60.0)
    declare_realtime_priority(node)
    mode = node.get_parameter('mode').value
    if mode not in MODES:
        raise ValueError(f'mode must be one of {", ".join(MODES)}, got {mode!r}')
    period_ns = period_nanoseconds(node.get_parameter('control_period').value)
    duration = node.get_parameter('duration').value
    return mode, period_ns, (round(duration * 1e9) // period_ns if duration > 0 else None)


def plant_side(node, origin_ns: Optional[int] = None) -> PlantSide:
    """The PlantSide of a plant-side node, from the loop parameters it declared."""
    mode, period_ns, total_steps = declare_loop_parameters(node)
    return PlantSide(mode, period_ns, total_steps, node.get_parameter('step_timeout').value,
                     node.get_parameter('command_timeout').value, origin_ns)


def decode_command(node, data: bytes) -> Optional[Tuple[CommandSample, bool]]:
    """(command, is a watchdog zero) of a command's CDR that node.side takes, else None
    (a refusal counted; one that breaks the contract logged, throttled)."""
    try:
        command, frame_id = cdr.decode_command(data)
    except ContractError as error:
        node.side.refused()
        node.warn_throttled('command', f'command refused: {error}')
        return None
    watchdog = frame_id == contract.WATCHDOG_FRAME_ID
    if not node.side.accept(command, watchdog, time.monotonic()):
        return None
    return command, watchdog


class PlantTopics:
    """A plant side's topics: state, thruster state and thrust out (/clock too in lockstep),
    diagnostics, and the command subscription."""

    def __init__(self, node, lockstep: bool, on_command: Callable[[bytes], None]) -> None:
        """Create the publishers and the (raw) command subscription on node."""
        self.node = node
        self.state = node.publisher(Odometry, contract.STATE)
        self.thruster = node.publisher(JointState, contract.THRUSTER_STATE)
        self.thrust = node.publisher(WrenchStamped, contract.THRUST)
        self.diagnostics = node.publisher(DiagnosticArray, contract.DIAGNOSTICS)
        self.clock = node.publisher(ClockMessage, contract.CLOCK) if lockstep else None
        self.command = node.subscribe(JointState, contract.COMMAND, on_command, raw=True)

    def participants_matched(self) -> bool:
        """True when every lockstep participant is matched (the parameters say how many)."""
        value = lambda name: self.node.get_parameter(name).value  # noqa: E731
        return (self.state.get_subscription_count() >= value('min_state_subscribers')
                and self.clock.get_subscription_count() >= value('min_clock_subscribers')
                and self.command.get_publisher_count() >= 1)

    def publish_sample(self, stamp_ns: int, x: float, xdot: float, omega: float,
                       thrust_force: float) -> None:
        """One sample: the state, the thruster state and the thrust, stamped alike."""
        self.state.publish(cdr.encode_state(stamp_ns, x, xdot))
        self.thruster.publish(cdr.encode_thruster_state(stamp_ns, omega))
        self.thrust.publish(cdr.encode_thrust(stamp_ns, thrust_force))

    def publish_clock(self, stamp_ns: int) -> None:
        """/clock at stamp_ns (lockstep)."""
        self.clock.publish(cdr.encode_clock(stamp_ns))

    def publish_report(self, name: str, level: str, message: str,
                       values: Dict[str, object]) -> None:
        """The node's /diagnostics status."""
        self.diagnostics.publish(diagnostic_array(self.node, name, level, message, values))
