"""The paper's study: orderings it reports, the s_lim trend, and the study command."""

import json
import os

import pytest

from uwr_msgs_json.contract import TRACE_COLUMNS
from uwr_msgs_json.parameters import MOTOR_SPEED_LIMIT
from uwr_sim.identification_study import NOISE_LEVELS
from uwr_sim.study import S_LIM_SWEEP, run_case, run_study, written_line

pytestmark = pytest.mark.xdist_group('study')  # one worker: the module's fixture once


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


@pytest.mark.slow
def test_study_writes_plots_tables_and_json(tmp_path):
    stages = []
    results = run_study(str(tmp_path), duration=2.0, plots=True, monte_carlo_runs=60,
                        nmpc_runs=1, sweep_runs=3, identification_runs=2,
                        progress=stages.append)
    assert stages == [  # each long step is announced as it starts
        "the paper's 9 cases and the s_lim sweep", 'plots',
        'Monte Carlo: 5 laws on 60 drawn plants', 'NMPC on 1 of them (its solves are slow)',
        'the h x s_lim map: 20 cells of 3 plants',
        'uwr_identify against sensor noise (2 plants per level)']
    # the layout; the README's figures: above
    names = sorted(os.listdir(tmp_path))
    for stem in ('fig3_pi_nominal', 'fig4_pi_paper', 'fig5_smc_paper', 'fig6_npc_paper',
                 'fig7_rnpc_paper', 'slim_sweep', 'sweep', 'identification_noise'):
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
    assert written_line(str(tmp_path), results) == (
        f'wrote {tmp_path / "results.md"}, 8 plots, sweep.csv to {tmp_path}/')
    assert 'uwr_identify against sensor noise, 2 drawn constant plants' in table
    assert [row['std_xdot'] for row in stored['identification']] == [
        level[1] for level in NOISE_LEVELS]
    assert len(TRACE_COLUMNS) == 15


def _readme_study_block() -> str:
    from conftest import REPO
    with open(os.path.join(REPO, 'README.md')) as stream:
        text = stream.read()
    return text[text.index('<!-- study-table:start -->'):text.index('<!-- study-table:end -->')]


def _without_timing(line: str) -> str:
    return line.rsplit(' | ', 1)[0]  # the loop µs/step column is this machine's


def test_the_readme_study_tables_and_findings_are_what_the_code_computes_now():
    """Every row of the README's case and s_lim tables (NMPC's aside: benchmarks/
    study_check.py) and the findings stated under them, recomputed."""
    from uwr_sim.study import CASES, markdown_table, sweep_table
    block = _readme_study_block()
    readme_rows = {line.split(' | ')[0][2:]: line for line in block.splitlines()
                   if line.startswith('| ')}
    metrics = {}
    for label, controller, scenario, settings in CASES:
        if controller == 'nmpc':
            continue
        metrics[label] = run_case(controller, scenario, **settings).metrics
        row = markdown_table([{'case': label, **metrics[label]}]).splitlines()[-1]
        assert _without_timing(readme_rows[label]) == _without_timing(row), label
    sweep = {bound: [dict(s_lim=s_lim, **run_case('rnpc', 'paper', s_lim=s_lim,
                                                  bound=bound).metrics)
                     for s_lim in S_LIM_SWEEP] for bound in ('paper', 'rigorous')}
    assert sweep_table(sweep) in block
    rms = {label: m['rms_error_m'] * 1e3 for label, m in metrics.items()}
    pi, npc, smc = rms['PI, eq. 29 (Fig. 4)'], rms['NPC, eq. 29 (Fig. 6)'], rms[
        'sliding mode, eq. 29 (Fig. 5)']
    rnpc, rigorous = rms['RNPC paper bound, eq. 29 (Fig. 7)'], rms['RNPC rigorous bound, eq. 29']
    assert pi < npc and rigorous < smc < rnpc  # PI beats NPC; rigorous RNPC beats SMC
    with open(os.path.join(os.path.dirname(os.path.dirname(__file__)), 'README.md')) as stream:
        text = ' '.join(stream.read().split())
    for claim in (f'({npc / smc:.1f}× the sliding-mode error)',
                  f'(RNPC {npc / rnpc:.1f}× better than NPC)', f'({rnpc / smc:.2f}× its RMS',
                  f'({rigorous:.1f} mm against {smc:.1f} mm)',
                  f'({rms["PI, nominal (Fig. 3)"]:.1f} → {pi:.1f} mm)',
                  f'({pi:.1f} against {npc:.1f} mm)'):
        assert claim in text, claim
    for bound in ('paper', 'rigorous'):  # the five-fold chattering jump, 1e-4 -> 1e-5
        tv = {row['s_lim']: row['control_total_variation'] for row in sweep[bound]}
        assert tv[1e-5] >= 5 * tv[1e-4], (bound, tv)
    assert 'jumps five-fold already between 1e-4 and 1e-5' in text


@pytest.mark.slow
def test_the_readme_monte_carlo_tables_are_what_the_code_computes_now():
    """benchmarks/study_check.py --quick: the 1000-plant Monte Carlo and its regions."""
    import subprocess
    import sys

    from conftest import REPO
    done = subprocess.run([sys.executable, os.path.join(REPO, 'benchmarks', 'study_check.py'),
                           '--quick'], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stdout + done.stderr
    assert 'are what the code computes' in done.stdout
