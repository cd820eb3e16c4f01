"""A receding-horizon nonlinear MPC baseline on the same nominal model (CasADi + IPOPT).

The decision variable is the thrust acceleration a = g_hat(u) u, which is monotonic in
u = Omega|Omega| even though the thrust coefficient changes with the direction, so the
problem stays smooth: states [x, xdot], xddot = f_hat(xdot) + a, a in
[-g_back U, g_fwd U]. Direct multiple shooting with one RK4 step per interval; the cost sums
w_x (x - r)^2 + w_v (xdot - rdot)^2 over the horizon and w_a a^2 over the inputs. Like NPC,
it sees the reference of the sample only: the horizon's reference is its Taylor expansion
r(tau) = x_d + xdot_d tau + xddot_d tau^2 / 2. Each solve is warm-started from the previous
one, shifted by a step.
"""

from dataclasses import dataclass
import time

from uwr_control.base import ControlOutput, check_inputs, saturate
from uwr_control.errors import ConfigError
from uwr_control.model import NominalModel
from uwr_control.trajectory import Reference
from uwr_msgs_json.parameters import require_positive

__all__ = ['NMPCConfig', 'NMPC']


@dataclass(frozen=True)
class NMPCConfig:
    """Horizon [s] and intervals, weights (SI: 1/m^2, s^2/m^2, s^4/m^2), IPOPT iteration cap,
    and the wall-time budget of one solve [s] (0: none): a solve that runs out of it gives
    the safe command, 0, for its step."""

    horizon: float = 1.0
    steps: int = 20
    weight_x: float = 1e6
    weight_v: float = 1e3
    weight_a: float = 1.0
    max_iterations: int = 50
    max_solve_time: float = 0.0

    def __post_init__(self) -> None:
        """Reject non-positive horizon, steps, position weight, iteration cap."""
        require_positive('horizon', self.horizon, ConfigError)
        if isinstance(self.steps, bool) or not isinstance(self.steps, int) or self.steps < 1:
            raise ConfigError(f'steps must be a positive integer, got {self.steps!r}')
        require_positive('weight_x', self.weight_x, ConfigError)
        for name in ('weight_v', 'weight_a'):
            if getattr(self, name) < 0.0:
                raise ConfigError(f'{name} must be >= 0, got {getattr(self, name)!r}')
        if self.max_iterations < 1:
            raise ConfigError(f'max_iterations must be >= 1, got {self.max_iterations!r}')
        if self.max_solve_time < 0.0:
            raise ConfigError(f'max_solve_time must be >= 0, got {self.max_solve_time!r}')


class NMPC:
    """Solves the horizon problem at every sample and applies the first input."""

    name = 'nmpc'

    def __init__(self, config: NMPCConfig = NMPCConfig(),
                 model: NominalModel = NominalModel()) -> None:
        """Build the NLP once (CasADi is imported here, so other controllers never need it)."""
        import casadi
        self.config = config
        self.model = model
        steps, dt = config.steps, config.horizon / config.steps
        self._dt = dt
        drag = model.drag_per_mass
        states = casadi.SX.sym('X', 2, steps + 1)
        inputs = casadi.SX.sym('A', steps)
        parameters = casadi.SX.sym('p', 5)  # x0, xdot0, x_d, xdot_d, xddot_d

        def rate(state, a):
            return casadi.vertcat(state[1], -drag * state[1] * casadi.fabs(state[1]) + a)

        cost = 0
        constraints = [states[:, 0] - parameters[0:2]]
        for k in range(steps):
            state, a = states[:, k], inputs[k]
            k1 = rate(state, a)
            k2 = rate(state + 0.5 * dt * k1, a)
            k3 = rate(state + 0.5 * dt * k2, a)
            k4 = rate(state + dt * k3, a)
            constraints.append(states[:, k + 1] - (state + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)))
            tau = (k + 1) * dt
            r = parameters[2] + parameters[3] * tau + 0.5 * parameters[4] * tau * tau
            rdot = parameters[3] + parameters[4] * tau
            cost += (config.weight_x * (states[0, k + 1] - r) ** 2
                     + config.weight_v * (states[1, k + 1] - rdot) ** 2
                     + config.weight_a * a * a)
        variables = casadi.vertcat(casadi.reshape(states, -1, 1), inputs)
        problem = {'x': variables, 'f': cost, 'g': casadi.vertcat(*constraints),
                   'p': parameters}
        options = {'ipopt.print_level': 0, 'print_time': False, 'ipopt.sb': 'yes',
                   'ipopt.max_iter': config.max_iterations, 'ipopt.tol': 1e-8,
                   'ipopt.warm_start_init_point': 'yes'}
        if config.max_solve_time > 0.0:
            options['ipopt.max_wall_time'] = config.max_solve_time
        self._solver = casadi.nlpsol('uwr_nmpc', 'ipopt', problem, options)
        limit = model.input_limit
        n_states = 2 * (steps + 1)
        infinity = float('inf')
        self._lbx = [-infinity] * n_states + [-model.g_backward * limit] * steps
        self._ubx = [infinity] * n_states + [model.g_forward * limit] * steps
        self._n_constraints = 2 * (steps + 1)
        self._steps = steps
        self.solver_failures = 0
        self.budget_exceeded = 0  # solves that ran out of max_solve_time: 0 commanded
        self.solver_status = 'ok'
        self.last_solve_time_s = 0.0
        self.reset()

    def reset(self) -> None:
        """Forget the warm start."""
        self._guess = None
        self._multipliers = None

    def compute(self, t: float, x: float, xdot: float, reference: Reference) -> ControlOutput:
        """Solve from (x, xdot) and return the first input as a thruster command."""
        check_inputs(t, x, xdot, reference)
        steps = self._steps
        if self._guess is None:
            self._guess = [x, xdot] * (steps + 1) + [0.0] * steps
        started = time.perf_counter()
        arguments = {'x0': self._guess, 'lbx': self._lbx, 'ubx': self._ubx,
                     'lbg': [0.0] * self._n_constraints, 'ubg': [0.0] * self._n_constraints,
                     'p': [x, xdot, *reference]}
        if self._multipliers is not None:
            arguments['lam_x0'], arguments['lam_g0'] = self._multipliers
        solution = self._solver(**arguments)
        self.last_solve_time_s = time.perf_counter() - started
        stats = self._solver.stats()
        if stats.get('success', False):
            self.solver_status = 'ok'
        else:
            self.solver_failures += 1
            self.solver_status = f'failed: {stats.get("return_status", "unknown")}'
            if stats.get('return_status') == 'Maximum_WallTime_Exceeded':
                self.budget_exceeded += 1
                self.reset()  # the iterate is no warm start
                return ControlOutput(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, False)
        values = solution['x'].full().ravel().tolist()
        a = values[2 * (steps + 1)]
        # warm start: shift by one interval, repeat the last
        states, inputs = values[:2 * (steps + 1)], values[2 * (steps + 1):]
        self._guess = [*states[2:], *states[-2:], *inputs[1:], inputs[-1]]
        self._multipliers = (solution['lam_x'], solution['lam_g'])
        u_c = a / self.model.g_hat(a)
        u, omega_ref, saturated = saturate(u_c, self.model.input_limit)
        return ControlOutput(omega_ref, u, u_c, 0.0, 0.0, 0.0, saturated)
