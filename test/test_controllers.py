"""The four controllers: the laws of the paper, their internals, limits and bad input."""

import math
import random

import numpy as np
import pytest

from uwr_control.controllers import CONTROLLERS, ControllerSettings, make_controller
from uwr_control.errors import ConfigError, ControlError, InputError
from uwr_control.lyapunov import error_dynamics_matrix, npc_lyapunov_matrix, solve_lyapunov
from uwr_control.model import NominalModel, UncertaintyBounds
from uwr_control.npc import NPC, NPCConfig
from uwr_control.pi import PIController
from uwr_control.rnpc import RNPC, RNPCConfig
from uwr_control.smc import SlidingMode, SMCConfig
from uwr_control.trajectory import CosinePath, Reference
from uwr_msgs_json.parameters import INPUT_LIMIT, MOTOR_SPEED_LIMIT
from uwr_sim.closed_loop import ExperimentConfig, PlantConfig, run_experiment

MODEL = NominalModel()


@pytest.mark.parametrize('h', [0.5, 1.0, 2.0])
def test_npc_with_exact_model_has_the_error_dynamics_of_eq12(h):
    """Fit e'' = -a1 e' - a0 e to the simulated error: damping 0.707, frequency sqrt(2)/h."""
    config = ExperimentConfig(
        plant=PlantConfig(scenario='nominal', thruster_tau=0.0, substeps=4, initial_x=0.02),
        path=CosinePath(amplitude=0.0),
        controller=ControllerSettings(controller='npc', h=h),
        duration=4.0 * h, control_period=0.001)
    trace = run_experiment(config).trace
    e = np.array(trace['x'])
    edot = np.array(trace['xdot'])
    eddot = np.gradient(edot, 0.001)
    inner = slice(5, -5)
    coefficients, *_ = np.linalg.lstsq(np.column_stack([edot[inner], e[inner]]),
                                       -eddot[inner], rcond=None)
    a1, a0 = coefficients
    natural_frequency = math.sqrt(a0)
    damping = a1 / (2.0 * natural_frequency)
    assert natural_frequency == pytest.approx(math.sqrt(2.0) / h, rel=0.01)
    assert damping == pytest.approx(1.0 / math.sqrt(2.0), rel=0.01)


@pytest.mark.parametrize('h', [0.1, 0.5, 1.0, 3.0])
@pytest.mark.parametrize('q', [((1.0, 0.0), (0.0, 1.0)), ((4.0, 0.5), (0.5, 0.2))])
def test_lyapunov_matrix_solves_the_lyapunov_equation(h, q):
    p = npc_lyapunov_matrix(h, q)
    a = error_dynamics_matrix(h)
    np.testing.assert_allclose(a.T @ p + p @ a, -np.array(q), atol=1e-12, rtol=0)
    assert np.all(np.linalg.eigvalsh(p) > 0.0)
    np.testing.assert_array_equal(p, p.T)


def test_lyapunov_rejects_bad_weights():
    a = error_dynamics_matrix(1.0)
    with pytest.raises(ConfigError, match='Q must be positive definite'):
        solve_lyapunov(a, [[1.0, 0.0], [0.0, -1.0]])
    with pytest.raises(ConfigError, match='Q must be finite and symmetric'):
        solve_lyapunov(a, [[1.0, 0.3], [0.0, 1.0]])
    with pytest.raises(ConfigError, match='h must be positive'):
        error_dynamics_matrix(0.0)


def test_npc_law_is_eq13_and_divides_by_the_gain_of_its_direction():
    npc = NPC(NPCConfig(h=0.8))
    reference = Reference(0.1, 0.02, 0.05)
    for x, xdot in [(0.0, 0.0), (0.3, 0.1), (0.12, -0.2)]:
        output = npc.compute(0.0, x, xdot, reference)
        e, edot = x - reference.x_d, xdot - reference.xdot_d
        acceleration = -(2.0 / 0.64 * e + 2.0 / 0.8 * edot + MODEL.f_hat(xdot)
                         - reference.xddot_d)
        g_hat = MODEL.g_forward if acceleration >= 0 else MODEL.g_backward
        assert output.u_c == pytest.approx(acceleration / g_hat, rel=1e-12)
        assert output.omega_ref == pytest.approx(math.copysign(math.sqrt(abs(output.u)),
                                                               output.u))


def test_npc_with_lambda_uses_the_gain_of_eq10():
    lam = 1e-9
    npc = NPC(NPCConfig(h=1.0, lam=lam))
    output = npc.compute(0.0, -0.01, 0.0, Reference())
    scaled = 0.5 * MODEL.g_forward
    assert output.u_c == pytest.approx(scaled / (scaled ** 2 + lam) * 0.01, rel=1e-12)
    assert abs(output.u_c) < abs(NPC().compute(0.0, -0.01, 0.0, Reference()).u_c)


@pytest.mark.parametrize('bound', ['paper', 'rigorous'])
def test_rnpc_supervisory_control_is_eq28(bound):
    bounds = UncertaintyBounds.from_ranges()
    rnpc = RNPC(RNPCConfig(s_lim=1e-3, bound=bound, bounds=bounds))
    p = npc_lyapunov_matrix(1.0)
    factor = (bounds.beta - 1.0) if bound == 'rigorous' else (1.0 - 1.0 / bounds.beta)
    reference = Reference(0.2, 0.1, -0.03)
    for x, xdot in [(0.2001, 0.1), (0.25, 0.3), (0.1, -0.1), (0.2, 0.1)]:
        output = rnpc.compute(0.0, x, xdot, reference)
        e, edot = x - reference.x_d, xdot - reference.xdot_d
        s = p[0, 1] * e + p[1, 1] * edot
        f_hat = MODEL.f_hat(xdot)
        mismatch = (factor * (abs(2.0 * (e + edot) - reference.xddot_d) + abs(f_hat))
                    + bounds.beta * bounds.drift_bound(xdot))
        sat = max(-1.0, min(1.0, s / 1e-3))
        acceleration = -(2.0 * e + 2.0 * edot + f_hat - reference.xddot_d) - sat * mismatch
        g_hat = MODEL.g_forward if acceleration >= 0 else MODEL.g_backward
        assert output.s == pytest.approx(s, abs=1e-15)
        assert output.bound == pytest.approx(mismatch / g_hat, rel=1e-12)
        assert output.u_s == pytest.approx(-sat * mismatch / g_hat, rel=1e-12, abs=1e-12)
        assert output.u_c + output.u_s == pytest.approx(acceleration / g_hat, rel=1e-12)


def test_rigorous_bound_is_larger_than_the_paper_bound():
    paper = RNPC(RNPCConfig(bound='paper')).compute(0.0, 0.1, 0.2, Reference())
    rigorous = RNPC(RNPCConfig(bound='rigorous')).compute(0.0, 0.1, 0.2, Reference())
    assert rigorous.bound > paper.bound > 0.0


def test_bounds_follow_the_paper():
    bounds = UncertaintyBounds.from_ranges(120.0, 50.0, 40.0)
    assert bounds.beta == pytest.approx(math.sqrt(120.0 / 50.0))
    assert bounds.drift_bound(0.5) == pytest.approx(
        abs(bounds.beta * 40.0 - 14.0) / 70.0 * 0.25)
    direct = ControllerSettings(beta=2.0, drift_gain=0.3).uncertainty_bounds(MODEL)
    assert (direct.beta, direct.drift_gain) == (2.0, 0.3)


def test_sliding_mode_law():
    bounds = UncertaintyBounds.from_ranges()
    smc = SlidingMode(SMCConfig(lam=2.0, eta=0.1, phi=0.05, bounds=bounds))
    reference = Reference(0.1, 0.05, 0.02)
    output = smc.compute(0.0, 0.12, 0.0, reference)
    e, edot = 0.02, -0.05
    s = edot + 2.0 * e
    u_hat = -MODEL.f_hat(0.0) + 0.02 - 2.0 * edot
    gain = bounds.beta * (0.0 + 0.1) + (bounds.beta - 1.0) * abs(u_hat)
    acceleration = u_hat - gain * max(-1.0, min(1.0, s / 0.05))
    g_hat = MODEL.g_forward if acceleration >= 0 else MODEL.g_backward
    assert output.s == pytest.approx(s)
    assert output.u == pytest.approx(acceleration / g_hat, rel=1e-12)


def test_pi_integrates_and_stops_integrating_while_saturated():
    pi = PIController()
    first = pi.compute(0.0, -0.01, 0.0, Reference())
    second = pi.compute(1.0, -0.01, 0.0, Reference())
    assert second.u > first.u > 0.0  # the integrator pushes on
    windup = PIController()
    for step in range(200):
        output = windup.compute(0.1 * step, -5.0, 0.0, Reference())
        assert output.saturated
    recovered = windup.compute(20.1, 0.0, 0.0, Reference())
    assert not recovered.saturated  # no wound-up integrator holding it at the limit
    with pytest.raises(InputError, match='t must not go backwards'):
        windup.compute(1.0, 0.0, 0.0, Reference())
    windup.reset()
    windup.compute(1.0, 0.0, 0.0, Reference())


@pytest.mark.parametrize('name', CONTROLLERS)
def test_no_command_beyond_the_motor_limit_ever(name):
    controller = make_controller(ControllerSettings(controller=name, s_lim=1e-9))
    rng = random.Random(7)
    # an NMPC draw is an IPOPT solve (1-40 ms; the other laws ~10 µs): the same ranges, fewer
    # (its limit is saturate's, applied after every solve, failed or not, as for the others)
    for step in range(150 if name == 'nmpc' else 3000):
        x = rng.uniform(-1, 1) * 10.0 ** rng.uniform(-6, 6)
        xdot = rng.uniform(-1, 1) * 10.0 ** rng.uniform(-6, 4)
        reference = Reference(rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(-1, 1))
        output = controller.compute(0.01 * step, x, xdot, reference)
        assert abs(output.omega_ref) <= MOTOR_SPEED_LIMIT
        assert abs(output.u) <= INPUT_LIMIT
        assert math.isfinite(output.omega_ref)


@pytest.mark.parametrize('name', CONTROLLERS)
@pytest.mark.parametrize('field, value', [('x', math.nan), ('xdot', math.inf),
                                          ('x_d', -math.inf), ('xddot_d', math.nan)])
def test_non_finite_input_is_refused_naming_it(name, field, value):
    controller = make_controller(ControllerSettings(controller=name))
    values = {'x': 0.0, 'xdot': 0.0, 'x_d': 0.0, 'xdot_d': 0.0, 'xddot_d': 0.0, field: value}
    with pytest.raises(InputError, match=f'{field} must be finite'):
        controller.compute(0.0, values['x'], values['xdot'],
                           Reference(values['x_d'], values['xdot_d'], values['xddot_d']))


@pytest.mark.parametrize('settings, match', [
    ({'h': 0.0}, 'h must be within'),
    ({'s_lim': -1e-4}, 's_lim must be within'),
    ({'controller': 'lqr'}, 'controller must be one of'),
    ({'bound': 'loose'}, 'bound must be one of'),
    ({'mass_min': 130.0}, 'mass_min must be < mass_max'),
    ({'h': math.nan}, 'h must be finite'),
])
def test_bad_settings_are_refused_naming_the_parameter(settings, match):
    with pytest.raises(ConfigError, match=match):
        make_controller(ControllerSettings(**settings))


def test_pure_api_errors_are_value_errors_naming_the_parameter():
    with pytest.raises(ValueError, match='h must be positive'):
        NPCConfig(h=-1.0)
    with pytest.raises(ValueError, match='s_lim must be positive'):
        RNPCConfig(s_lim=0.0)
    with pytest.raises(ControlError, match='mass_min must be < mass_max'):
        UncertaintyBounds.from_ranges(mass_max=50.0, mass_min=50.0)


def test_the_control_loop_orders_states_against_the_newest_admitted_fresh_or_stale():
    """A copy of a state still waiting for its reference is a duplicate, one older than a
    state refused as stale is late: the order of what came is counted whatever was answered."""
    from uwr_control.control_loop import ControlLoop
    from uwr_control.reference_buffer import DUPLICATE, LATE, NEW
    from uwr_msgs_json.codec import StateSample
    loop = ControlLoop(make_controller(ControllerSettings(controller='pi')))
    assert [loop.admit(stamp) for stamp in (10, 10, 20, 15, 20, 30)] == [
        NEW, DUPLICATE, NEW, LATE, DUPLICATE, NEW]
    assert loop.offer(StateSample(30, 0.0, 0.0)) is None  # no reference: pending
    assert loop.admit(30) == DUPLICATE and loop.pending.stamp_ns == 30
    loop.reset()  # time went back: what came before is forgotten
    assert loop.admit(5) == NEW


def test_an_nmpc_solve_over_its_budget_commands_zero():
    """A law's work per step is bounded: the heaviest NMPC the ranges allow, with a 1 ms
    budget, gives the safe command 0 for the step whose solve ran out (and says so)."""
    from uwr_control.nmpc import NMPC, NMPCConfig
    from uwr_control.trajectory import Reference
    law = NMPC(NMPCConfig(steps=200, max_iterations=500, max_solve_time=1e-3))
    output = law.compute(0.0, 0.0, 0.0, Reference(2.0, 0.0, 0.0))
    assert output.omega_ref == 0.0 and law.budget_exceeded == 1
    assert 'Maximum_WallTime_Exceeded' in law.solver_status
    unbounded = NMPC(NMPCConfig(steps=20))
    assert unbounded.compute(0.0, 0.0, 0.0, Reference(2.0, 0.0, 0.0)).omega_ref > 0.0
    with pytest.raises(ConfigError, match='nmpc_steps'):
        ControllerSettings(controller='nmpc', nmpc_steps=201)
    with pytest.raises(ConfigError, match='nmpc_max_iterations'):
        ControllerSettings(controller='nmpc', nmpc_max_iterations=501)
