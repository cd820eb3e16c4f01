"""The batch path equals the scalar loop; Monte Carlo, sweeps, NMPC and the C_T-covering RNPC."""

import json
import math
import subprocess
import time

from conftest import console_script
import numpy as np
import pytest

from uwr_control.controllers import BATCH_CONTROLLERS, ControllerSettings, make_controller
from uwr_control.model import NominalModel
from uwr_control.trajectory import CosinePath
from uwr_sim.batch import PlantBatch, RunNoise, run_batch, run_batches
from uwr_sim.closed_loop import ExperimentConfig, PlantConfig, run_closed_loop, run_experiment
from uwr_sim.montecarlo import UncertaintyModel, draw, monte_carlo, parse_sweep, sweep
from uwr_sim.plant import PaperVariation, UWRPlant, VaryingScenario, make_thruster
from uwr_sim.sensors import SensorNoise

METRICS = ('rms_error_m', 'max_abs_error_m', 'control_total_variation', 'saturated_fraction')
EQ29 = VaryingScenario(85.0, 25.0, 0.00167, 0.00293, 35.0, 15.0, 0.0005)


def scalar(scenario, settings, steps=2000, tau=0.05, path=None):
    """run_closed_loop on one scenario (the paper's path unless path)."""
    plant = UWRPlant(scenario, make_thruster('velocity', tau), 10)
    return run_closed_loop(plant, SensorNoise(), make_controller(settings, NominalModel()),
                           path or CosinePath(), steps, 10_000_000)


def test_varying_scenario_with_eq29_values_is_eq29():
    paper = PaperVariation()
    for t, xdot, omega in ((0.3, 0.1, 50.0), (7.0, -0.2, -120.0), (12.5, 0.0, 0.0)):
        assert EQ29.acceleration(t, xdot, omega) == pytest.approx(
            paper.acceleration(t, xdot, omega), rel=1e-15)
        assert EQ29.thrust(t, xdot, omega) == paper.thrust(t, xdot, omega)


@pytest.mark.parametrize('controller', BATCH_CONTROLLERS)
@pytest.mark.parametrize('tau', [0.05, 0.0])
def test_batch_equals_the_scalar_closed_loop_run_by_run(controller, tau):
    batch = draw(UncertaintyModel(time_varying=1, current_max=3.0), 6, seed=7,
                 plant=PlantConfig(thruster_tau=tau))
    settings = ControllerSettings(controller=controller)
    result = run_batch(batch, settings, steps=600)
    for run in range(batch.runs):
        expected = scalar(batch.scenario(run), settings, 600, tau).metrics
        got = result.metrics(run)
        for name in METRICS:
            assert got[name] == pytest.approx(expected[name], rel=1e-12, abs=1e-15), name


@pytest.mark.parametrize('controller', BATCH_CONTROLLERS)
def test_batch_equals_the_scalar_loop_where_the_motor_limit_holds_the_command(controller):
    """Draws that saturate (a path no thruster can follow: 1 m every 2 s): the batch clips at
    the motor limit as the scalar law does, step for step, and every run saturates (without
    the clip no drawn run of the suite saturated, and nothing noticed)."""
    batch = draw(UncertaintyModel(time_varying=1, current_max=3.0), 6, seed=3)
    settings = ControllerSettings(controller=controller)
    path = CosinePath(amplitude=1.0, period=2.0)
    result = run_batch(batch, settings, path=path, steps=600)
    assert np.all(result.saturated_fraction > 0.2), result.saturated_fraction
    for run in range(batch.runs):
        expected = scalar(batch.scenario(run), settings, 600, path=path).metrics
        got = result.metrics(run)
        for name in METRICS:
            assert got[name] == pytest.approx(expected[name], rel=1e-12, abs=1e-15), name


def test_below_h_about_t_v_rnpc_saturates_and_fails():
    """The README's finding, recomputed under eq. (29): h = 0.1 s tracks to a fraction of a
    millimetre without saturating; h = 0.05 s (T_v) saturates most steps and loses the path."""
    def metrics(h):
        return run_experiment(ExperimentConfig(controller=ControllerSettings(h=h))).metrics
    tracking, failing = metrics(0.1), metrics(0.05)
    assert tracking['saturated_fraction'] == 0.0 and tracking['rms_error_m'] < 1e-3
    assert failing['saturated_fraction'] > 0.5
    assert failing['rms_error_m'] > 50 * tracking['rms_error_m']


def test_controllers_in_one_pass_equal_each_run_alone_to_the_last_bit():
    """run_batches integrates every controller's runs at once; each run is what run_batch
    gives it alone, noise included (a stream per run, the same for every controller)."""
    batch = draw(UncertaintyModel(time_varying=1, current_max=3.0), 8, seed=5)
    settings = [ControllerSettings(controller=name) for name in BATCH_CONTROLLERS]
    settings.append(ControllerSettings(h=0.5))  # the same controller twice, other settings
    together = run_batches(batch, settings, steps=300, noise=RunNoise(5e-4, 2e-3, 11, 0, 8))
    for chosen, result in zip(settings, together):
        alone = run_batch(batch, chosen, steps=300, noise=RunNoise(5e-4, 2e-3, 11, 0, 8))
        assert result.controller == chosen.controller
        for name in METRICS + ('failed',):
            assert getattr(result, name).tobytes() == getattr(alone, name).tobytes(), name
    quiet = run_batch(batch, settings[0], steps=300)
    assert quiet.rms_error_m.tobytes() != together[0].rms_error_m.tobytes()  # noise acted
    with pytest.raises(ValueError, match='8 runs need as many noise streams, got 2'):
        run_batches(batch, settings[:2], noise=RunNoise(5e-4, 0.0, 0, 0, 2))
    with pytest.raises(ValueError, match="not 'nmpc'"):
        run_batches(batch, [ControllerSettings(controller='nmpc')])


def test_batch_flags_a_diverging_run_and_keeps_the_others():
    batch = PlantBatch.of([EQ29, VaryingScenario(70.0, 14.0, 0.00167, 0.00293,
                                                 current_force=1e308)])
    result = run_batch(batch, ControllerSettings(), steps=50)
    assert list(result.failed) == [False, True]
    assert math.isnan(result.rms_error_m[1]) and math.isfinite(result.rms_error_m[0])


def test_monte_carlo_is_reproducible_and_reports_every_controller():
    first = monte_carlo(['rnpc', 'smc'], 40, seed=3, steps=300)
    again = monte_carlo(['rnpc', 'smc'], 40, seed=3, steps=300)
    other = monte_carlo(['rnpc', 'smc'], 40, seed=4, steps=300)
    assert first['summary'] == again['summary'] != other['summary']
    row = first['summary'][0]
    assert row['controller'] == 'rnpc' and row['runs'] == 40 and row['failures'] == 0
    assert row['rms_error_m']['median'] <= row['rms_error_m']['p95'] <= \
        row['rms_error_m']['worst']
    assert sum(region['runs'] for region in first['regions']) == 40


def test_sweep_covers_the_grid_on_the_same_draws(tmp_path):
    grid = parse_sweep(['h=0.5,1', 's_lim=1e-4,1e-3'])
    rows = sweep(grid, 'rnpc', 10, seed=1, steps=300)
    assert [(row['h'], row['s_lim']) for row in rows] == [
        (0.5, 1e-4), (0.5, 1e-3), (1.0, 1e-4), (1.0, 1e-3)]
    batch = draw(UncertaintyModel(), 10, 1)
    direct = run_batch(batch, ControllerSettings(h=0.5, s_lim=1e-3), steps=300)
    assert rows[1]['median_rms_m'] == float(np.median(direct.rms_error_m))
    with pytest.raises(ValueError, match='NAME=V1,V2'):
        parse_sweep(['nonsense=1'])
    with pytest.raises(ValueError, match='one or two'):
        parse_sweep(['h=1', 's_lim=1', 'lam=0'])


def test_rnpc_ct_widens_beta_and_tracks_better_under_eq29():
    model = NominalModel()
    paper = ControllerSettings(controller='rnpc')
    covering = ControllerSettings(controller='rnpc_ct')
    assert make_controller(covering, model).config.bounds.beta == pytest.approx(
        make_controller(paper, model).config.bounds.beta * 0.00167 / 0.00117)
    assert make_controller(covering, model).name == 'rnpc_ct'
    results = {name: run_experiment(ExperimentConfig(
        plant=PlantConfig(scenario='paper'), controller=settings)).metrics['rms_error_m']
        for name, settings in (('rnpc', paper), ('rnpc_ct', covering))}
    assert results['rnpc_ct'] < 0.5 * results['rnpc']


def test_nmpc_tracks_reports_its_solver_and_costs_far_more_than_rnpc():
    config = ExperimentConfig(plant=PlantConfig(scenario='nominal'), duration=2.0,
                              controller=ControllerSettings(controller='nmpc'))
    result = run_experiment(config)
    assert result.metrics['rms_error_m'] < 1e-3
    controller = make_controller(ControllerSettings(controller='nmpc'))
    rnpc = make_controller(ControllerSettings(controller='rnpc'))
    reference = CosinePath().sample(1.0)

    def per_call_s(law, calls):
        started = time.perf_counter()
        for _ in range(calls):
            law.compute(1.0, 0.01, 0.02, reference)
        return (time.perf_counter() - started) / calls

    # a ratio measured here, not a time: the best of interleaved rounds on each side, so a
    # stretch of load on a shared machine falls on both (idle: 900-2600 times)
    rounds = [(per_call_s(controller, 4), per_call_s(rnpc, 400)) for _ in range(5)]
    nmpc_s, rnpc_s = (min(times) for times in zip(*rounds))
    assert nmpc_s > 100 * rnpc_s
    assert controller.solver_status == 'ok' and controller.solver_failures == 0
    capped = make_controller(ControllerSettings(controller='nmpc', nmpc_max_iterations=1))
    capped.compute(1.0, 0.05, 0.0, reference)
    assert capped.solver_failures == 1 and capped.solver_status.startswith('failed')


def test_cli_monte_carlo_and_its_errors():
    done = subprocess.run([console_script('uwr_experiment'), '--monte-carlo', '20', '--seed',
                           '5', '--duration', '2', '--json', '--mc-controllers', 'rnpc,pi'],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    report = json.loads(done.stdout)
    assert [row['controller'] for row in report['summary']] == ['rnpc', 'pi']
    bad = subprocess.run([console_script('uwr_experiment'), '--monte-carlo', '5',
                          '--mc-controllers', 'rnpc,lqr'], capture_output=True, text=True,
                         timeout=60)
    assert bad.returncode == 2
    assert bad.stderr.strip() == 'uwr_experiment: error: --mc-controllers: unknown lqr'
