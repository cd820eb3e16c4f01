"""The paper's study: orderings it reports, the s_lim trend, and the study command."""

import json
import os

import pytest

from uwr_sim.closed_loop import TRACE_COLUMNS
from uwr_sim.parameters import MOTOR_SPEED_LIMIT
from uwr_sim.study import S_LIM_SWEEP, run_case, run_study


@pytest.fixture(scope='module')
def paper_rms():
    """RMS tracking error of each controller under eq. (29) with the paper's settings."""
    cases = {name: run_case(name, 'paper') for name in ('pi', 'npc', 'smc', 'rnpc')}
    cases['rnpc_rigorous'] = run_case('rnpc', 'paper', bound='rigorous')
    cases['pi_nominal'] = run_case('pi', 'nominal')
    for result in cases.values():
        assert max(abs(value) for value in result.trace['omega_ref']) <= MOTOR_SPEED_LIMIT
    return {name: result.metrics['rms_error_m'] for name, result in cases.items()}


def test_orderings_the_paper_reports_under_eq29(paper_rms):
    assert paper_rms['npc'] > paper_rms['smc']  # Fig. 6 vs Fig. 5
    assert paper_rms['rnpc'] < paper_rms['npc']  # Fig. 7: supervisory control helps
    assert paper_rms['rnpc'] <= 1.5 * paper_rms['smc']  # "similar" to sliding mode
    assert paper_rms['rnpc_rigorous'] <= paper_rms['rnpc']


def test_pi_degrades_under_eq29_and_loses_to_the_robust_controllers(paper_rms):
    """Our PI (tuned on the nominal model to the NPC's dynamics) beats NPC: see README."""
    assert paper_rms['pi'] > 1.5 * paper_rms['pi_nominal']
    assert paper_rms['pi'] > paper_rms['smc']
    assert paper_rms['pi'] > paper_rms['rnpc']


@pytest.mark.parametrize('bound', ['paper', 'rigorous'])
def test_shrinking_s_lim_keeps_the_error_and_raises_the_control_variation(bound):
    coarse = run_case('rnpc', 'paper', s_lim=1e-3, bound=bound).metrics
    fine = run_case('rnpc', 'paper', s_lim=1e-6, bound=bound).metrics
    assert fine['rms_error_m'] <= coarse['rms_error_m']
    assert fine['control_total_variation'] > 2.0 * coarse['control_total_variation']


def test_study_writes_plots_tables_and_json(tmp_path):
    results = run_study(str(tmp_path), duration=20.0, plots=True, monte_carlo_runs=60,
                        nmpc_runs=2, sweep_runs=10)
    names = sorted(os.listdir(tmp_path))
    for stem in ('fig3_pi_nominal', 'fig4_pi_paper', 'fig5_smc_paper', 'fig6_npc_paper',
                 'fig7_rnpc_paper', 'slim_sweep', 'sweep'):
        with open(tmp_path / f'{stem}.png', 'rb') as stream:
            assert stream.read(8) == b'\x89PNG\r\n\x1a\n'
    assert 'results.md' in names
    stored = json.loads((tmp_path / 'results.json').read_text())
    assert stored == json.loads(json.dumps(results))
    assert [row['s_lim'] for row in stored['s_lim_sweep']['rigorous']] == list(S_LIM_SWEEP)
    table = (tmp_path / 'results.md').read_text()
    assert '| RNPC rigorous bound, eq. 29 |' in table
    assert '| NMPC (IPOPT, 1 s horizon), eq. 29 |' in table
    assert 'Monte Carlo, 60 time-varying plants' in table and '| heavy |' in table
    assert [row['controller'] for row in stored['monte_carlo']['summary']] == [
        'rnpc', 'rnpc_ct', 'smc', 'npc', 'pi']
    assert len(stored['sweep']) == 20 and (tmp_path / 'sweep.csv').exists()
    assert len(TRACE_COLUMNS) == 15
