"""The uwr topic contract, once: names, message types, QoS, units, frames and value limits.

Pure data: no rclpy. The nodes turn `QosSpec` into an rclpy QoSProfile
(`uwr_msgs_json.ros.qos`).
"""

from dataclasses import dataclass
from typing import Dict

from uwr_msgs_json.parameters import MOTOR_SPEED_LIMIT

__all__ = ['MODES', 'QosSpec', 'TopicSpec', 'TOPICS', 'STATE', 'THRUSTER_STATE', 'THRUST',
           'REFERENCE',
           'COMMAND', 'CONTROLLER_STATUS', 'DIAGNOSTICS', 'CLOCK', 'THRUSTER_JOINT',
           'REFERENCE_JOINT', 'STATE_FRAME_ID', 'BODY_FRAME_ID', 'WATCHDOG_FRAME_ID',
           'DISARMED_FRAME_ID', 'ZERO_FRAME_IDS', 'ESTOP', 'OPERATOR_TOPICS', 'is_operator_topic',
           'ALL_TOPICS', 'MAX_MESSAGE_BYTES',
           'LIMITS',
           'TRACE_COLUMNS', 'DIAGNOSTIC_NAMES', 'ENCLAVES', 'OPERATOR_ENCLAVE',
           'OPERATOR_ARGUMENTS']


@dataclass(frozen=True)
class QosSpec:
    """A QoS profile as plain data (history is always keep-last).

    Publishers offer transient_local when it is set, so an observer (recorder, monitor) that
    joins late still gets the last `depth` samples; a consumer that acts on the data (sim,
    controller, bridge) asks for it only with consumer_history: it never acts on stale data,
    and with consumer_depth it keeps only the newest samples, so one that falls behind (an
    overloaded machine) works on fresh data instead of a backlog.
    """

    depth: int = 10
    reliable: bool = True
    transient_local: bool = False
    consumer_history: bool = False
    consumer_depth: int = 0  # > 0: a consumer keeps only this many (a lagging one skips ahead)


@dataclass(frozen=True)
class TopicSpec:
    """One topic: its name, ROS type, QoS and what its fields mean."""

    name: str  # as a loop in the root namespace has it (bags, counts and tests use this)
    type_name: str  # package/msg/Type
    qos: QosSpec
    meaning: str
    in_namespace: bool = True  # False: a global topic (/clock, /diagnostics)

    @property
    def endpoint_name(self) -> str:
        """The name nodes give their endpoints: relative, so a node's namespace applies
        (uwr/state is /uwr/state in the root namespace, /robot1/uwr/state in robot1), or
        absolute for a global topic (a launcher remaps those per loop: see node_set)."""
        return self.name.lstrip('/') if self.in_namespace else self.name


#: History of the loop's topics: about 4 s of the fastest lockstep loop (~1300 steps/s), so a
#: recorder held up by a slow fsync catches up instead of losing samples.
LOOP_DEPTH = 5000

STATE = TopicSpec(
    '/uwr/state', 'nav_msgs/msg/Odometry',
    QosSpec(depth=LOOP_DEPTH, transient_local=True, consumer_depth=10),
    'pose.pose.position.x = x [m] along the wall path, twist.twist.linear.x = xdot [m/s]; '
    'header.stamp = sample time; frame_id odom, child_frame_id base_link')
THRUSTER_STATE = TopicSpec(
    '/uwr/thruster/state', 'sensor_msgs/msg/JointState',
    QosSpec(depth=LOOP_DEPTH, transient_local=True),
    'name [main_thruster], velocity = motor speed Omega [rad/s]; effort empty (a revolute '
    "joint's effort is a torque, and the shaft's is not modelled: the thrust is on "
    '/uwr/thruster/thrust)')
THRUST = TopicSpec(
    '/uwr/thruster/thrust', 'geometry_msgs/msg/WrenchStamped',
    QosSpec(depth=LOOP_DEPTH, transient_local=True),
    'wrench.force.x = thrust F_T [N] on the vehicle along the wall path (frame_id base_link); '
    'the rest 0; header.stamp = that of the thruster state it goes with')
REFERENCE = TopicSpec(
    '/uwr/reference', 'trajectory_msgs/msg/JointTrajectory',
    QosSpec(depth=LOOP_DEPTH, transient_local=True, consumer_history=True, consumer_depth=20),
    'joint_names [x]; point j holds x_d [m], xdot_d [m/s], xddot_d [m/s^2] for '
    'header.stamp + time_from_start; point 0 is at header.stamp, later points preview')
COMMAND = TopicSpec(
    '/uwr/thruster/command', 'sensor_msgs/msg/JointState',
    QosSpec(depth=LOOP_DEPTH, transient_local=True, consumer_depth=10),
    'name [main_thruster], velocity = Omega_ref [rad/s]; header.stamp = stamp of the '
    "state sample it answers (watchdog zero commands: the node's current time)")
CONTROLLER_STATUS = TopicSpec(
    '/uwr/controller/status', 'std_msgs/msg/String',
    QosSpec(depth=LOOP_DEPTH, transient_local=True),
    'JSON document uwr.controller_status (see uwr_msgs_json.status)')
DIAGNOSTICS = TopicSpec(
    '/diagnostics', 'diagnostic_msgs/msg/DiagnosticArray',
    QosSpec(depth=10, transient_local=True),
    'one DiagnosticStatus per node, about once a second', in_namespace=False)
CLOCK = TopicSpec(
    '/clock', 'rosgraph_msgs/msg/Clock', QosSpec(depth=LOOP_DEPTH, transient_local=True),
    'simulated time, from uwr_sim_node in lockstep mode', in_namespace=False)

TOPICS: Dict[str, TopicSpec] = {spec.name: spec for spec in (
    STATE, THRUSTER_STATE, THRUST, REFERENCE, COMMAND, CONTROLLER_STATUS, DIAGNOSTICS,
    CLOCK)}

ESTOP = TopicSpec(
    '/uwr/estop', 'std_msgs/msg/Bool',
    QosSpec(depth=1, transient_local=True, consumer_history=True),
    'data true: emergency stop, latched (the controller and the bridge command zero and stay '
    'disarmed until false is published and they are activated again); false: cleared. '
    'Transient-local: a node started later still gets the last one')
#: Largest serialized message of any contract topic [B]: the largest valid one is a
#: reference of 10 000 preview points (trajectory preview_points' maximum), about 0.6 MB.
#: Readers of outside bytes (bags) refuse a larger one.
MAX_MESSAGE_BYTES = 2 ** 20

#: Topics an operator publishes (the loop's nodes only read them): in bags, not in the loop.
OPERATOR_TOPICS: Dict[str, TopicSpec] = {ESTOP.name: ESTOP}


def is_operator_topic(name: str) -> bool:
    """True for an operator's topic under any namespace (/uwr/estop, /robot1/uwr/estop): what a
    player never replays unless it is asked for by name."""
    return any(name.endswith(spec.name) for spec in OPERATOR_TOPICS.values())


#: Every contract topic: the loop's and the operator's.
ALL_TOPICS: Dict[str, TopicSpec] = {**TOPICS, **OPERATOR_TOPICS}

THRUSTER_JOINT = 'main_thruster'
REFERENCE_JOINT = 'x'
STATE_FRAME_ID = 'odom'
BODY_FRAME_ID = 'base_link'
#: header.frame_id of the controller's watchdog zero commands, which answer no state sample.
WATCHDOG_FRAME_ID = 'watchdog'
#: header.frame_id of the zero commands of a controller that is not active (or e-stopped).
DISARMED_FRAME_ID = 'disarmed'
#: Zero commands that answer no state sample: the plant applies them, nothing replays them.
ZERO_FRAME_IDS = frozenset({WATCHDOG_FRAME_ID, DISARMED_FRAME_ID})
#: How the plant side runs: lockstep (it owns /clock, one step per command) | realtime.
MODES = ('lockstep', 'realtime')

#: Largest magnitude accepted on receipt for each field (beyond it a message is refused).
LIMITS = {
    'x': 100.0,  # m: far beyond the 7.62 m pool
    'xdot': 10.0,  # m/s
    'omega': MOTOR_SPEED_LIMIT,  # rad/s
    'thrust_force': 1000.0,  # N
    'x_d': 100.0,  # m
    'xdot_d': 10.0,  # m/s
    'xddot_d': 100.0,  # m/s^2
    'omega_ref': MOTOR_SPEED_LIMIT,  # rad/s
}

#: The columns of a loop trace, one row a control step: uwr_experiment's runs and the trace
#: uwr_analyze reads back from a bag alike (SI units; u = Omega|Omega| [rad^2/s^2]).
TRACE_COLUMNS = ('t', 'x', 'xdot', 'omega', 'thrust_force', 'x_d', 'xdot_d', 'xddot_d',
                 'omega_ref', 'u', 'u_c', 'u_s', 's', 'bound', 'saturated')

#: The name of each node's /diagnostics status, by executable (the launcher reads them; a
#: fault relay names its status after its topic: 'uwr_fault_relay: <topic>').
DIAGNOSTIC_NAMES = {
    'uwr_sim_node': 'uwr_sim_node: plant',
    'uwr_station_bridge': 'uwr_station_bridge: link',
    'uwr_controller_node': 'uwr_controller_node: control',
    'uwr_trajectory_node': 'uwr_trajectory_node: reference',
    'uwr_recorder': 'uwr_recorder: bag',
    'uwr_foxglove': 'uwr_foxglove: server',
}

#: The SROS2 enclave of each node process (config/sros2/policy.xml grants each what it may
#: do: only the controller's may publish thruster commands, only the operator's the e-stop's
#: release and the lifecycle calls). Used only where ROS_SECURITY_ENABLE=true (docs/ros.md).
ENCLAVES = {
    'uwr_sim_node': '/uwr/sim',
    'uwr_trajectory_node': '/uwr/trajectory',
    'uwr_controller_node': '/uwr/controller',
    'uwr_recorder': '/uwr/recorder',
    'uwr_station_bridge': '/uwr/bridge',
    'uwr_foxglove': '/uwr/foxglove',
}
#: Every uwr node that takes parameters (the reliability tests' fault relay too): the node
#: keys config/uwr.yaml holds.
NODE_NAMES = (*ENCLAVES, 'uwr_fault_relay')
#: The enclave of the operator's tools (uwr_estop, uwr_lifecycle, uwr_closed_loop's monitor,
#: `ros2 lifecycle set` in an operator's shell): the one that arms, stops and releases.
OPERATOR_ENCLAVE = '/uwr/operator'
#: --ros-args that put an operator's tool in its enclave.
OPERATOR_ARGUMENTS = ('--ros-args', '--enclave', OPERATOR_ENCLAVE)
