"""The contract's samples, validated: every decoder (CDR bytes in `cdr`, message objects in
`ros.messages`) builds them through these functions, so each field has one rule (no ROS here)."""

import math
from typing import NamedTuple, Sequence, Tuple

from uwr_msgs_json.contract import LIMITS, REFERENCE_JOINT, THRUSTER_JOINT
from uwr_msgs_json.errors import ContractError

__all__ = [
    'StateSample', 'ThrusterSample', 'ThrustSample', 'CommandSample', 'ReferenceWindow',
    'check_value', 'check_stamp', 'check_finite', 'state_sample', 'thruster_sample',
    'thrust_sample', 'command_sample', 'reference_window',
]


class StateSample(NamedTuple):
    """A vehicle state sample: stamp [ns], x [m], xdot [m/s]."""

    stamp_ns: int
    x: float
    xdot: float


class ThrusterSample(NamedTuple):
    """A thruster state sample: stamp [ns], motor speed [rad/s]."""

    stamp_ns: int
    omega: float


class ThrustSample(NamedTuple):
    """The thruster's force on the vehicle: stamp [ns], thrust along the wall path [N]."""

    stamp_ns: int
    thrust_force: float


class CommandSample(NamedTuple):
    """A thruster command: stamp of the state it answers [ns], Omega_ref [rad/s]."""

    stamp_ns: int
    omega_ref: float


class ReferenceWindow(NamedTuple):
    """The points of one reference message: absolute times [ns] and (x_d, xdot_d, xddot_d)."""

    stamp_ns: int
    times_ns: Tuple[int, ...]
    points: Tuple[Tuple[float, float, float], ...]


def check_value(field: str, value: float) -> float:
    """Return value, or raise ContractError when it is not finite or beyond LIMITS[field]."""
    if not math.isfinite(value):
        raise ContractError(f'{field} must be finite, got {value!r}')
    if abs(value) > LIMITS[field]:
        raise ContractError(f'{field} must be within +-{LIMITS[field]}, got {value!r}')
    return value


def check_stamp(what: str, stamp_ns: int) -> int:
    """Return stamp_ns, or raise ContractError when it is before time 0."""
    if stamp_ns < 0:
        raise ContractError(f'{what}: stamp must be >= 0, got {stamp_ns * 1e-9:.9f} s')
    return stamp_ns


def check_finite(what: str, values: Sequence[float]) -> None:
    """Raise ContractError unless every value is finite: the fields a node does not use
    too, so a corrupted message is refused whole."""
    if math.isfinite(sum(values)):  # one pass: NaN and inf make the sum non-finite
        return
    for index, value in enumerate(values):
        if not math.isfinite(value):
            raise ContractError(f'{what}: value {index} must be finite, got {value!r}')
    raise ContractError(f'{what}: values too large (their sum overflows)')


def state_sample(stamp_ns: int, x: float, xdot: float,
                 every_value: Sequence[float] = ()) -> StateSample:
    """A StateSample from field values, refusing non-finite or out-of-range ones (and a
    message with any non-finite value in every_value, all its floating-point fields)."""
    check_finite('state', every_value)
    return StateSample(check_stamp('state', stamp_ns), check_value('x', x),
                       check_value('xdot', xdot))


def _thruster_index(names: Sequence[str], velocities: Sequence[float], topic: str) -> int:
    try:
        index = list(names).index(THRUSTER_JOINT)
    except ValueError:
        raise ContractError(f'{topic}: no joint named {THRUSTER_JOINT}') from None
    if len(velocities) <= index:
        raise ContractError(f'{topic}: {THRUSTER_JOINT} has no velocity')
    return index


def thruster_sample(stamp_ns: int, names: Sequence[str], velocities: Sequence[float],
                    efforts: Sequence[float], positions: Sequence[float] = ()) -> ThrusterSample:
    """A ThrusterSample from JointState fields: Omega of main_thruster, validated (and
    every position, velocity and effort of every joint finite)."""
    check_stamp('thruster state', stamp_ns)
    check_finite('thruster state', [*positions, *velocities, *efforts])
    index = _thruster_index(names, velocities, 'thruster state')
    return ThrusterSample(stamp_ns, check_value('omega', velocities[index]))


def thrust_sample(stamp_ns: int, force: Sequence[float], torque: Sequence[float]
                  ) -> ThrustSample:
    """A ThrustSample from a Wrench's force and torque: F_T = force.x, validated (and all
    six finite)."""
    check_stamp('thrust', stamp_ns)
    check_finite('thrust', [*force, *torque])
    return ThrustSample(stamp_ns, check_value('thrust_force', force[0]))


def command_sample(stamp_ns: int, names: Sequence[str], velocities: Sequence[float],
                   positions: Sequence[float] = (), efforts: Sequence[float] = ()
                   ) -> CommandSample:
    """A CommandSample from JointState fields: Omega_ref of main_thruster, validated
    (and every position, velocity and effort of every joint finite)."""
    check_stamp('command', stamp_ns)
    check_finite('command', [*positions, *velocities, *efforts])
    index = _thruster_index(names, velocities, 'command')
    return CommandSample(stamp_ns, check_value('omega_ref', velocities[index]))


def reference_window(stamp_ns: int, joint_names: Sequence[str],
                     points: Sequence[Tuple[int, Sequence[float], Sequence[float],
                                            Sequence[float], Sequence[float]]]
                     ) -> ReferenceWindow:
    """A ReferenceWindow from JointTrajectory fields, points as (time_from_start [ns],
    positions, velocities, accelerations, effort); times must start at the stamp and
    increase; every value must be finite."""
    check_stamp('reference', stamp_ns)
    if list(joint_names) != [REFERENCE_JOINT]:
        raise ContractError(f'reference: joint_names must be [{REFERENCE_JOINT!r}], '
                            f'got {list(joint_names)!r}')
    if not points:
        raise ContractError('reference: no points')
    times, values = [], []
    previous = -1
    for index, (offset, positions, velocities, accelerations, effort) in enumerate(points):
        check_finite(f'reference: point {index} effort', effort)
        if offset < 0 or offset <= previous:
            raise ContractError(f'reference: point {index} time_from_start must increase '
                                'from >= 0')
        if (len(positions), len(velocities), len(accelerations)) != (1, 1, 1):
            raise ContractError(f'reference: point {index} needs one position, velocity '
                                'and acceleration')
        previous = offset
        times.append(stamp_ns + offset)
        values.append((check_value('x_d', positions[0]), check_value('xdot_d', velocities[0]),
                       check_value('xddot_d', accelerations[0])))
    if times[0] != stamp_ns:
        raise ContractError('reference: point 0 must be at header.stamp (time_from_start 0)')
    return ReferenceWindow(stamp_ns, tuple(times), tuple(values))
