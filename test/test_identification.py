"""uwr_identify without DDS: the estimator on offline runs, the bounds of eq. (29), bad bags."""

import json
import math
import os
import subprocess

from conftest import console_script
import numpy as np
import pytest
import yaml

from uwr_bag.identify import load_samples, params_text, report
from uwr_control.identification import (
    IdentificationError,
    IdentifySettings,
    LoopSamples,
    _input_integrals,
    _Segment,
    identify,
)
from uwr_control.trajectory import CosinePath, SweepSettings, make_path
from uwr_msgs_json import contract
from uwr_sim.closed_loop import PlantConfig
from uwr_sim.commissioning import HEAVY_CONSTANT
from uwr_sim.identification_study import simulated_samples, write_samples_bag
from uwr_sim.plant import PaperVariation

EXCITATION = make_path(CosinePath(), SweepSettings('excitation'))
HEAVY = HEAVY_CONSTANT
LIGHT = PlantConfig(scenario='constant', mass_kg=40.0, drag_coefficient=8.0,
                    thrust_forward=0.0012, thrust_backward=0.0022, thruster_tau=0.03)


def truth(plant: PlantConfig) -> dict:
    """The ratios and T_v of a constant plant."""
    return {'g_forward': plant.thrust_forward / plant.mass_kg,
            'g_backward': plant.thrust_backward / plant.mass_kg,
            'drag_per_mass': plant.drag_coefficient / plant.mass_kg,
            'thruster_tau': plant.thruster_tau}


@pytest.mark.parametrize('plant', [HEAVY, LIGHT], ids=['heavy', 'light'])
@pytest.mark.parametrize('path', [CosinePath(), EXCITATION], ids=['cosine', 'excitation'])
def test_noise_free_runs_give_the_plant_to_rounding(plant, path):
    """The integrated model is the plant's own: without noise only quadrature error is left."""
    result = identify([simulated_samples(plant, path)])
    estimates = {**result.ratios, 'thruster_tau': result.thruster_tau}
    for name, value in truth(plant).items():
        assert estimates[name].value == pytest.approx(value, rel=1e-4), name


def test_noisy_runs_are_unbiased_and_their_intervals_cover_the_truth():
    """20 noise draws on one plant: mean error within its standard error, and the 95 %
    intervals hold the truth in at least 17 of 20 (binomial: 17 or fewer has probability
    1.6 % for a calibrated interval; every draw is seeded, so the count is fixed)."""
    noisy = [simulated_samples(PlantConfig(**{**HEAVY.__dict__, 'noise_std_x': 5e-4,
                                              'noise_std_xdot': 2e-3, 'noise_seed': seed}))
             for seed in range(20)]
    results = [identify([samples], IdentifySettings(window=0.0, seed=seed))
               for seed, samples in enumerate(noisy)]
    for name, value in truth(HEAVY).items():
        if name == 'thruster_tau':
            continue
        errors = np.array([r.ratios[name].value / value - 1.0 for r in results])
        assert abs(errors.mean()) < 3 * errors.std() / math.sqrt(len(errors)), name
        covered = sum(r.ratios[name].ci95[0] <= value <= r.ratios[name].ci95[1]
                      for r in results)
        assert covered >= 17, (name, covered)


def test_a_step_where_the_thrust_switches_direction_is_split_where_omega_is_zero():
    """Omega from +50 toward -100 rad/s crosses 0 inside the step: each side's integral of
    Omega|Omega| equals a dense quadrature of eq. (3)'s response."""
    period, tau = 0.01, 0.02
    a = math.exp(-period / tau)
    segment = _Segment(np.array([0.0, period]), np.zeros(2), np.zeros(2),
                       np.array([50.0, 0.0]), np.array([-100.0, -100.0]))
    forward, backward, moment_f, moment_b = (v[0] for v in _input_integrals(segment, a, period))
    s = np.linspace(0.0, period, 200_001)
    omega = -100.0 + 150.0 * np.exp(-s / tau)
    u = omega * np.abs(omega)
    assert forward == pytest.approx(np.trapezoid(np.where(u > 0, u, 0), s), rel=1e-6)
    assert backward == pytest.approx(np.trapezoid(np.where(u < 0, u, 0), s), rel=1e-6)
    assert moment_f == pytest.approx(np.trapezoid(np.where(u > 0, u, 0) * (period - s), s),
                                     rel=1e-6)
    assert moment_b == pytest.approx(np.trapezoid(np.where(u < 0, u, 0) * (period - s), s),
                                     rel=1e-6)


def _true_ranges(samples: LoopSamples) -> dict:
    coefficients = [PaperVariation().coefficients(t, v) for t, v in zip(samples.t,
                                                                           samples.xdot)]
    return {name: (min(getattr(c, field) for c in coefficients),
                   max(getattr(c, field) for c in coefficients))
            for name, field in (('mass', 'mass_kg'), ('drag', 'drag_coefficient'),
                                ('thrust_forward', 'thrust_coefficient_forward'),
                                ('thrust_backward', 'thrust_coefficient_backward'))}


def assert_bounds_contain(bounds: dict, ranges: dict) -> None:
    """RNPC's derived bounds hold the true ranges of M, C_D and both C_T."""
    assert bounds['mass_min'] <= ranges['mass'][0] and bounds['mass_max'] >= ranges['mass'][1]
    assert bounds['drag_max'] >= ranges['drag'][1]
    for name in ('thrust_forward', 'thrust_backward'):
        assert bounds[name + '_min'] <= ranges[name][0], name
        assert bounds[name + '_max'] >= ranges[name][1], name


@pytest.mark.parametrize('path', [CosinePath(), EXCITATION], ids=['cosine', 'excitation'])
def test_eq29_bounds_contain_the_true_ranges_over_the_run(path):
    """Noise-free samples: then the recorded xdot is the true one and the true ranges of
    eq. (29) over the run can be computed from the samples themselves."""
    samples = simulated_samples(PlantConfig(scenario='paper'), path)
    result = identify([samples])
    assert_bounds_contain(result.bounds(85.0), _true_ranges(samples))
    # a constant plant's bounds are tight around it by comparison
    constant = identify([simulated_samples(HEAVY, path)]).bounds(HEAVY.mass_kg)
    assert constant['beta'] < result.bounds(85.0)['beta']
    assert constant['mass_min'] <= HEAVY.mass_kg <= constant['mass_max']


def test_the_params_file_is_yaml_every_value_a_double_and_the_ratios_kept():
    """rcl and PyYAML read every value as a double; model_* give back the ratios at the
    reference mass when none is known, the true values when the mass is given."""
    result = identify([simulated_samples(HEAVY, EXCITATION)])
    for mass, model_mass in ((None, 70.0), (HEAVY.mass_kg, HEAVY.mass_kg)):
        document = report(result, mass)
        parameters = yaml.safe_load(params_text(result, document))[
            '/**/uwr_controller_node']['ros__parameters']
        assert all(isinstance(value, float) for value in parameters.values()), parameters
        assert parameters['model_mass_kg'] == model_mass
        assert parameters['model_thrust_forward'] / model_mass == pytest.approx(
            truth(HEAVY)['g_forward'], rel=1e-4)
        assert parameters['model_drag_coefficient'] / model_mass == pytest.approx(
            truth(HEAVY)['drag_per_mass'], rel=1e-3)
        assert parameters['mass_min'] < model_mass < parameters['mass_max']
        assert parameters['thrust_forward_min'] < parameters['model_thrust_forward'] \
            < parameters['thrust_forward_max']
    given_thrust = report(result, thrust_forward=HEAVY.thrust_forward)
    assert given_thrust['mass_kg'] == pytest.approx(HEAVY.mass_kg, rel=1e-4)
    low, high = given_thrust['mass_kg_ci95']
    assert low < given_thrust['mass_kg'] < high


# --- bad input ---------------------------------------------------------------------------

@pytest.fixture(scope='module')
def loop_samples():
    """8 s of the heavy plant on the excitation path."""
    return simulated_samples(HEAVY, EXCITATION, duration=8.0)


def _forward_only(samples):
    omega_ref = np.abs(samples.omega_ref)
    return LoopSamples(samples.t, samples.x, samples.xdot, np.abs(samples.omega), omega_ref)


BAD = {
    'no_thruster_state': (lambda s: s, lambda topic, step, v: None
                          if topic == contract.THRUSTER_STATE.name else v,
                          'no /uwr/thruster/state'),
    'too_short': (lambda s: LoopSamples(*(np.asarray(c)[:300] for c in (
        s.t, s.x, s.xdot, s.omega, s.omega_ref))), None, 'too short'),
    'forward_only': (_forward_only, None, 'never backward'),
    'non_finite': (lambda s: s, lambda topic, step, v: (float('nan'), v[1])
                   if topic == contract.STATE.name and step == 40 else v,
                   'not finite or out of range'),
    'malformed_cdr': (lambda s: s, lambda topic, step, v: b'\x00\x01\x00\x00garbage'
                      if topic == contract.THRUSTER_STATE.name and step == 40 else v,
                      'refused by the contract (malformed'),
}


@pytest.mark.parametrize('kind', sorted(BAD))
def test_bad_bags_are_one_line_exit_2_and_nothing_written(tmp_path, loop_samples, kind):
    change, edit, reason = BAD[kind]
    bag = write_samples_bag(tmp_path / 'bag', change(loop_samples), edit)
    out = tmp_path / 'identified.yaml'
    done = subprocess.run([console_script('uwr_identify'), bag, '--out', str(out), '--json'],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 2, done.stderr
    assert done.stdout == ''
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith('uwr_identify: error: '), done.stderr
    assert reason in lines[0]
    assert not out.exists() and not [p for p in os.listdir(tmp_path) if p.startswith('.')]


def test_a_good_bag_gives_json_and_the_params_file(tmp_path, loop_samples):
    """The same bag unedited: exit 0, the JSON's keys, the file written."""
    bag = write_samples_bag(tmp_path / 'bag', loop_samples)
    out = tmp_path / 'identified.yaml'
    done = subprocess.run([console_script('uwr_identify'), bag, '--mass-kg', '120', '--out',
                           str(out), '--json'], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    document = json.loads(done.stdout)
    for name in ('mass_kg', 'drag_coefficient', 'thrust_forward', 'thrust_backward',
                 'thruster_tau', 'g_forward', 'g_backward', 'drag_per_mass'):
        low, high = document[name + '_ci95']
        assert low <= document[name] <= high, name
    assert document['drag_coefficient'] == pytest.approx(HEAVY.drag_coefficient, rel=0.01)
    assert set(document['residual_rms']) == {'x', 'xdot', 'omega'}
    assert yaml.safe_load(out.read_text())['/**/uwr_controller_node']['ros__parameters'][
        'model_mass_kg'] == 120.0
    assert load_samples(bag).t[0] == 0.0


def test_settings_out_of_range_are_refused():
    with pytest.raises(IdentificationError, match='segment must be within'):
        IdentifySettings(segment=0.0)


def test_an_interval_that_spans_zero_is_warned_of():
    """A drag interval of -8.9 .. 50.2 tells nothing of the drag: the summary says so."""
    from uwr_bag.identify import _summary
    document = report(identify([simulated_samples(HEAVY, EXCITATION)]))
    assert 'warning' not in _summary(document)
    document['drag_per_mass_ci95'] = [-8.9, 50.2]
    warned = [line for line in _summary(document).splitlines() if line.startswith('warning')]
    assert len(warned) == 1 and 'drag_per_mass spans 0' in warned[0]
