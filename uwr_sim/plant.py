"""The UWR plant: vehicle eq. (1) driven by a thruster model of eq. (2) or (3), RK4-integrated."""

from dataclasses import dataclass
import math
from typing import NamedTuple, Protocol, Union

from uwr_msgs_json.errors import ParameterError
from uwr_msgs_json.parameters import (
    MOTOR_SPEED_LIMIT,
    NOMINAL_PARAMETERS,
    VehicleParameters,
    require_finite,
    require_positive,
)
from uwr_sim.errors import StateError

__all__ = [
    'SCENARIOS',
    'THRUSTER_MODELS',
    'PlantState',
    'Scenario',
    'ConstantScenario',
    'PaperVariation',
    'VaryingScenario',
    'make_scenario',
    'VelocityThruster',
    'TorqueThruster',
    'make_thruster',
    'UWRPlant',
]

SCENARIOS = ('nominal', 'paper', 'constant')
THRUSTER_MODELS = ('velocity', 'torque')


class PlantState(NamedTuple):
    """Position x [m], velocity xdot [m/s] and motor angular velocity omega [rad/s]."""

    x: float = 0.0
    xdot: float = 0.0
    omega: float = 0.0


class Scenario(Protocol):
    """How the vehicle's parameters evolve; gives the acceleration and thrust of eq. (1)."""

    name: str

    def acceleration(self, t: float, xdot: float, omega: float) -> float:
        """Return xddot [m/s^2] at time t [s] for velocity xdot and motor speed omega."""

    def thrust(self, t: float, xdot: float, omega: float) -> float:
        """Return the thrust force F_T [N]."""


class ConstantScenario:
    """Time-invariant parameters: the nominal plant, or any user-given constant set."""

    def __init__(self, parameters: VehicleParameters = NOMINAL_PARAMETERS,
                 name: str = 'constant') -> None:
        """Hold the given parameters for the whole run."""
        self.name = name
        self.parameters = parameters
        self._inv_mass = 1.0 / parameters.mass_kg
        self._drag = parameters.drag_coefficient
        self._ct_forward = parameters.thrust_coefficient_forward
        self._ct_backward = parameters.thrust_coefficient_backward

    def thrust(self, t: float, xdot: float, omega: float) -> float:
        """Return F_T = C_T omega |omega| with the C_T of the direction of omega."""
        ct = self._ct_forward if omega >= 0.0 else self._ct_backward
        return ct * omega * abs(omega)

    def acceleration(self, t: float, xdot: float, omega: float) -> float:
        """Return (F_T - C_D xdot |xdot|) / M."""
        ct = self._ct_forward if omega >= 0.0 else self._ct_backward
        return (ct * omega * abs(omega) - self._drag * xdot * abs(xdot)) * self._inv_mass


class PaperVariation:
    """The parameter variation of eq. (29), used by the paper to test robustness."""

    name = 'paper'

    def coefficients(self, t: float, xdot: float) -> VehicleParameters:
        """Return M, C_D and both C_T at time t [s] and velocity xdot [m/s]."""
        wave = math.sin(abs(xdot) * t)
        ct_offset = 0.0005 * math.cos(t)
        return VehicleParameters(85.0 + 35.0 * wave, 25.0 + 15.0 * wave,
                                 0.00167 + ct_offset, 0.00293 + ct_offset)

    def thrust(self, t: float, xdot: float, omega: float) -> float:
        """Return F_T with C_T(t) of eq. (29c, d)."""
        ct = (0.00167 if omega >= 0.0 else 0.00293) + 0.0005 * math.cos(t)
        return ct * omega * abs(omega)

    def acceleration(self, t: float, xdot: float, omega: float) -> float:
        """Return xddot with M(t), C_D(t), C_T(t) of eq. (29)."""
        wave = math.sin(abs(xdot) * t)
        ct = (0.00167 if omega >= 0.0 else 0.00293) + 0.0005 * math.cos(t)
        force = ct * omega * abs(omega) - (25.0 + 15.0 * wave) * xdot * abs(xdot)
        return force / (85.0 + 35.0 * wave)


@dataclass(frozen=True)
class VaryingScenario:
    """Eq. (29)'s shape around any centre, plus a constant current force (Monte Carlo draws).

    M = mass + mass_wave sin(|xdot| t), C_D = drag + drag_wave sin(|xdot| t),
    C_T = C_T,dir + thrust_wave cos t, and F_c [N] (a water current along the wall) adds to
    the thrust. Eq. (29) is VaryingScenario(85, 25, 0.00167, 0.00293, 35, 15, 0.0005).
    """

    mass: float
    drag: float
    thrust_forward: float
    thrust_backward: float
    mass_wave: float = 0.0
    drag_wave: float = 0.0
    thrust_wave: float = 0.0
    current_force: float = 0.0
    name: str = 'varying'

    def thrust(self, t: float, xdot: float, omega: float) -> float:
        """Return F_T with C_T(t)."""
        ct = (self.thrust_forward if omega >= 0.0 else self.thrust_backward) \
            + self.thrust_wave * math.cos(t)
        return ct * omega * abs(omega)

    def acceleration(self, t: float, xdot: float, omega: float) -> float:
        """Return xddot = (F_T + F_c - C_D(t) xdot|xdot|) / M(t)."""
        wave = math.sin(abs(xdot) * t)
        ct = (self.thrust_forward if omega >= 0.0 else self.thrust_backward) \
            + self.thrust_wave * math.cos(t)
        force = (ct * omega * abs(omega) + self.current_force
                 - (self.drag + self.drag_wave * wave) * xdot * abs(xdot))
        return force / (self.mass + self.mass_wave * wave)


def make_scenario(name: str,
                  parameters: Union[VehicleParameters, None] = None) -> Scenario:
    """Return the scenario called name: nominal, paper (eq. 29) or constant (parameters)."""
    if name == 'nominal':
        return ConstantScenario(NOMINAL_PARAMETERS, 'nominal')
    if name == 'paper':
        return PaperVariation()
    if name == 'constant':
        if parameters is None:
            raise ParameterError('scenario constant needs its vehicle parameters')
        return ConstantScenario(parameters, 'constant')
    raise ParameterError(f'scenario must be one of {", ".join(SCENARIOS)}, got {name!r}')


@dataclass(frozen=True)
class VelocityThruster:
    """Velocity-controlled thruster, eq. (3a): T_v dOmega/dt + Omega = Omega_ref."""

    time_constant: float = 0.05  # s; 0 means an ideal servo (Omega = Omega_ref at once)

    def __post_init__(self) -> None:
        """Reject a negative or non-finite time constant."""
        tau = require_finite('thruster_tau', self.time_constant)
        if tau < 0.0:
            raise ParameterError(f'thruster_tau must be >= 0, got {self.time_constant!r}')

    @property
    def ideal(self) -> bool:
        """True when the thruster follows its command without lag."""
        return self.time_constant == 0.0

    def omega_rate(self, omega: float, omega_ref: float) -> float:
        """Return dOmega/dt [rad/s^2]."""
        return (omega_ref - omega) / self.time_constant


@dataclass(frozen=True)
class TorqueThruster:
    """Torque-controlled thruster, eq. (2a): dOmega/dt = beta tau - alpha Omega |Omega|.

    The motor driver turns the speed command into the torque that holds it in steady state,
    tau = (alpha / beta) Omega_ref |Omega_ref|, so beta cancels and the response is slow near
    zero speed and fast at high speed (the nonlinearity eq. (2) models).
    """

    alpha: float = 0.1  # 1/rad: propeller quadratic damping

    def __post_init__(self) -> None:
        """Reject a non-positive alpha."""
        require_positive('thruster_alpha', self.alpha)

    ideal = False

    def omega_rate(self, omega: float, omega_ref: float) -> float:
        """Return dOmega/dt [rad/s^2]."""
        return self.alpha * (omega_ref * abs(omega_ref) - omega * abs(omega))


Thruster = Union[VelocityThruster, TorqueThruster]


def make_thruster(model: str, time_constant: float = 0.05, alpha: float = 0.1) -> Thruster:
    """Return the thruster model called model: velocity (eq. 3) or torque (eq. 2)."""
    if model == 'velocity':
        return VelocityThruster(time_constant)
    if model == 'torque':
        return TorqueThruster(alpha)
    raise ParameterError(
        f'thruster_model must be one of {", ".join(THRUSTER_MODELS)}, got {model!r}')


class UWRPlant:
    """Translational UWR dynamics; the command is held over each advance (zero-order hold)."""

    def __init__(self, scenario: Scenario, thruster: Thruster, substeps: int = 10,
                 initial_state: PlantState = PlantState(), start_time: float = 0.0) -> None:
        """Build the plant at initial_state and start_time [s]; substeps RK4 steps a period."""
        if isinstance(substeps, bool) or not isinstance(substeps, int) or substeps < 1:
            raise ParameterError(f'substeps must be an integer >= 1, got {substeps!r}')
        self.scenario = scenario
        self.thruster = thruster
        self.substeps = substeps
        self.reset(initial_state, start_time)

    def reset(self, state: PlantState, time: float = 0.0) -> None:
        """Put the plant at state and time [s]."""
        self._check_state(state)
        self._state = PlantState(*(float(value) for value in state))
        self._time = require_finite('start_time', time, StateError)

    @staticmethod
    def _check_state(state: PlantState) -> None:
        for name, value in zip(PlantState._fields, state):
            require_finite(name, value, StateError)
        if abs(state.omega) > MOTOR_SPEED_LIMIT:
            raise StateError(f'omega must be within +-{MOTOR_SPEED_LIMIT} rad/s, '
                             f'got {state.omega!r}')

    @property
    def state(self) -> PlantState:
        """The current state."""
        return self._state

    @property
    def time(self) -> float:
        """The current time [s]."""
        return self._time

    def thrust_force(self) -> float:
        """Return the thrust force F_T [N] at the current state."""
        return self.scenario.thrust(self._time, self._state.xdot, self._state.omega)

    def advance(self, omega_ref: float, duration: float) -> PlantState:
        """Hold omega_ref [rad/s] (clamped to the motor limit) for duration [s]; return state."""
        omega_ref = require_finite('omega_ref', omega_ref, StateError)
        duration = require_positive('duration', duration)
        omega_ref = max(-MOTOR_SPEED_LIMIT, min(MOTOR_SPEED_LIMIT, omega_ref))
        accel = self.scenario.acceleration
        t = self._time
        x, v, w = self._state
        n = self.substeps
        dt = duration / n
        half = 0.5 * dt
        sixth = dt / 6.0
        if self.thruster.ideal:
            w = omega_ref
            for i in range(n):
                t0 = self._time + i * dt
                a1 = accel(t0, v, w)
                v2 = v + half * a1
                a2 = accel(t0 + half, v2, w)
                v3 = v + half * a2
                a3 = accel(t0 + half, v3, w)
                v4 = v + dt * a3
                a4 = accel(t0 + dt, v4, w)
                x += sixth * (v + 2.0 * (v2 + v3) + v4)
                v += sixth * (a1 + 2.0 * (a2 + a3) + a4)
        else:
            rate = self.thruster.omega_rate
            for i in range(n):
                t0 = self._time + i * dt
                a1 = accel(t0, v, w)
                r1 = rate(w, omega_ref)
                v2 = v + half * a1
                w2 = w + half * r1
                a2 = accel(t0 + half, v2, w2)
                r2 = rate(w2, omega_ref)
                v3 = v + half * a2
                w3 = w + half * r2
                a3 = accel(t0 + half, v3, w3)
                r3 = rate(w3, omega_ref)
                v4 = v + dt * a3
                w4 = w + dt * r3
                a4 = accel(t0 + dt, v4, w4)
                r4 = rate(w4, omega_ref)
                x += sixth * (v + 2.0 * (v2 + v3) + v4)
                v += sixth * (a1 + 2.0 * (a2 + a3) + a4)
                w += sixth * (r1 + 2.0 * (r2 + r3) + r4)
        t += duration
        if not (math.isfinite(x) and math.isfinite(v) and math.isfinite(w)):
            raise StateError(f'integration diverged at t={t:.6g} s: reduce the period or '
                             'raise substeps')
        self._time = t
        self._state = PlantState(x, v, w)
        return self._state
