"""The plant: RK4 accuracy, thruster models, scenarios and rejection of bad input."""

import math

import numpy as np
import pytest

from uwr_msgs_json.errors import ParameterError
from uwr_msgs_json.parameters import MOTOR_SPEED_LIMIT, VehicleParameters
from uwr_sim.errors import PlantError, StateError
from uwr_sim.plant import (
    ConstantScenario,
    PaperVariation,
    PlantState,
    TorqueThruster,
    UWRPlant,
    VelocityThruster,
    make_scenario,
    make_thruster,
)
from uwr_sim.plant_config import PlantConfig, make_plant

DRAGLESS = VehicleParameters(mass_kg=50.0, drag_coefficient=0.0)


def test_ideal_thruster_without_drag_is_constant_acceleration():
    plant = UWRPlant(ConstantScenario(DRAGLESS), VelocityThruster(0.0), substeps=3)
    omega = 100.0
    acceleration = DRAGLESS.thrust_coefficient_forward * omega ** 2 / DRAGLESS.mass_kg
    for _ in range(50):
        plant.advance(omega, 0.02)
    t = 50 * 0.02
    np.testing.assert_allclose(plant.state.x, 0.5 * acceleration * t ** 2, rtol=1e-12)
    np.testing.assert_allclose(plant.state.xdot, acceleration * t, rtol=1e-12)
    assert plant.state.omega == omega


def test_velocity_thruster_follows_first_order_lag():
    tau = 0.05
    plant = UWRPlant(ConstantScenario(DRAGLESS), VelocityThruster(tau), substeps=10)
    plant.advance(-150.0, 0.1)
    np.testing.assert_allclose(plant.state.omega, -150.0 * (1.0 - math.exp(-0.1 / tau)),
                               rtol=1e-4)


def test_rk4_converges_at_fourth_order_under_eq29():
    def final_state(substeps):
        plant = make_plant(PlantConfig(scenario='paper', substeps=substeps))
        for step in range(100):
            plant.advance(120.0 * math.sin(0.5 * step), 0.01)
        return np.array(plant.state)

    reference = final_state(256)
    coarse = np.abs(final_state(2) - reference).max()
    fine = np.abs(final_state(4) - reference).max()
    assert coarse / fine > 10.0  # 16 for an exact fourth-order method


def test_thrust_uses_the_coefficient_of_the_direction():
    scenario = make_scenario('nominal')
    assert scenario.thrust(0.0, 0.0, 100.0) == pytest.approx(0.00167 * 1e4)
    assert scenario.thrust(0.0, 0.0, -100.0) == pytest.approx(-0.00293 * 1e4)


def test_paper_variation_matches_eq29():
    scenario = PaperVariation()
    t, xdot = 3.0, 0.2
    coefficients = scenario.coefficients(t, xdot)
    wave = math.sin(abs(xdot) * t)
    assert coefficients.mass_kg == pytest.approx(85.0 + 35.0 * wave)
    assert coefficients.drag_coefficient == pytest.approx(25.0 + 15.0 * wave)
    assert coefficients.thrust_coefficient_forward == pytest.approx(
        0.00167 + 0.0005 * math.cos(t))
    expected = ((0.00293 + 0.0005 * math.cos(t)) * -2500.0
                - coefficients.drag_coefficient * xdot * abs(xdot)) / coefficients.mass_kg
    assert scenario.acceleration(t, xdot, -50.0) == pytest.approx(expected)


def test_torque_thruster_settles_on_the_command_and_is_slow_near_zero():
    thruster = TorqueThruster(alpha=0.1)
    fast = UWRPlant(ConstantScenario(), thruster, substeps=20)
    fast.reset(PlantState(0.0, 0.0, 100.0))
    fast.advance(120.0, 0.05)
    slow = UWRPlant(ConstantScenario(), thruster, substeps=20)
    slow.advance(20.0, 0.05)
    assert (fast.state.omega - 100.0) / 20.0 > slow.state.omega / 20.0
    for _ in range(100):
        fast.advance(120.0, 0.05)
    assert fast.state.omega == pytest.approx(120.0, rel=1e-6)


def test_command_is_clamped_to_the_motor_limit():
    plant = UWRPlant(ConstantScenario(), VelocityThruster(0.0))
    plant.advance(1e6, 0.01)
    assert plant.state.omega == MOTOR_SPEED_LIMIT
    plant.advance(-1e6, 0.01)
    assert plant.state.omega == -MOTOR_SPEED_LIMIT


@pytest.mark.parametrize('state, match', [
    (PlantState(math.nan, 0.0, 0.0), 'x must be finite'),
    (PlantState(0.0, math.inf, 0.0), 'xdot must be finite'),
    (PlantState(0.0, 0.0, 500.0), 'omega must be within'),
])
def test_bad_state_is_refused(state, match):
    with pytest.raises(StateError, match=match):
        UWRPlant(ConstantScenario(), VelocityThruster(), initial_state=state)


def test_bad_command_and_parameters_are_refused():
    plant = UWRPlant(ConstantScenario(), VelocityThruster())
    with pytest.raises(StateError, match='omega_ref must be finite'):
        plant.advance(math.nan, 0.01)
    with pytest.raises(ParameterError, match='duration must be positive'):
        plant.advance(1.0, 0.0)
    assert plant.state == PlantState()  # a refused call changes nothing
    with pytest.raises(ParameterError, match='substeps'):
        UWRPlant(ConstantScenario(), VelocityThruster(), substeps=0)
    with pytest.raises(ParameterError, match='thruster_tau'):
        VelocityThruster(-1.0)
    with pytest.raises(ParameterError, match='thruster_alpha'):
        make_thruster('torque', alpha=0.0)
    with pytest.raises(ParameterError, match='thruster_model'):
        make_thruster('jet')
    with pytest.raises(ParameterError, match='scenario must be one of'):
        make_scenario('ocean')
    with pytest.raises(ParameterError, match='mass_kg must be positive'):
        VehicleParameters(mass_kg=-1.0)
    with pytest.raises(ParameterError, match='substeps must be an integer'):
        PlantConfig(substeps=2.5)
    with pytest.raises(ParameterError, match='thruster_tau must be finite'):
        PlantConfig(thruster_tau=math.nan)
    assert issubclass(PlantError, ValueError)


def test_constant_scenario_uses_the_given_parameters():
    plant = make_plant(PlantConfig(scenario='constant', mass_kg=100.0, drag_coefficient=0.0,
                                   thruster_tau=0.0))
    plant.advance(100.0, 1.0)
    assert plant.state.xdot == pytest.approx(0.00167 * 1e4 / 100.0)
