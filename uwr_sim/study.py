"""uwr_reproduce_paper: the paper's simulation study (Figs. 3-7) and the s_lim sweep."""

import argparse
import dataclasses
import json
import os
import sys
import time
from typing import Callable, List, Optional, Sequence

from uwr_control.controllers import ControllerSettings
from uwr_msgs_json.cli import run_cli
from uwr_sim.closed_loop import ExperimentConfig, ExperimentResult, PlantConfig, run_experiment
from uwr_sim.identification_study import NoiseRow, noise_monte_carlo, noise_table, plot_noise
from uwr_sim.sweeps import SweepRunner, add_runner_arguments, runner_from_args

__all__ = ['FIGURES', 'S_LIM_SWEEP', 'CASES', 'run_case', 'run_study', 'markdown_table',
           'sweep_table', 'monte_carlo_tables', 'identification_table', 'render_markdown',
           'MC_CONTROLLERS', 'IDENTIFICATION_RUNS', 'main']

PROGRAM = 'uwr_reproduce_paper'
#: Drawn plants per noise level of uwr_identify's Monte Carlo.
IDENTIFICATION_RUNS = 40

#: (file stem, title, [(controller, scenario), ...]) for each of the paper's figures.
FIGURES = (
    ('fig3_pi_nominal', 'Fig. 3: PI, nominal plant', [('pi', 'nominal')]),
    ('fig4_pi_paper', 'Fig. 4: PI under eq. (29)', [('pi', 'paper')]),
    ('fig5_smc_paper', 'Fig. 5: sliding mode under eq. (29)', [('smc', 'paper')]),
    ('fig6_npc_paper', 'Fig. 6: NPC under eq. (29)', [('npc', 'paper')]),
    ('fig7_rnpc_paper', 'Fig. 7: RNPC (h = 1 s, s_lim = 1e-4) under eq. (29)',
     [('rnpc', 'paper'), ('smc', 'paper'), ('npc', 'paper')]),
)
S_LIM_SWEEP = (1e-3, 1e-4, 1e-5, 1e-6, 1e-7)
#: The study table's rows: (label, controller, scenario, settings).
CASES = (('PI, nominal (Fig. 3)', 'pi', 'nominal', {}),
         ('PI, eq. 29 (Fig. 4)', 'pi', 'paper', {}),
         ('sliding mode, eq. 29 (Fig. 5)', 'smc', 'paper', {}),
         ('NPC, eq. 29 (Fig. 6)', 'npc', 'paper', {}),
         ('RNPC paper bound, eq. 29 (Fig. 7)', 'rnpc', 'paper', {}),
         ('RNPC rigorous bound, eq. 29', 'rnpc', 'paper', {'bound': 'rigorous'}),
         ('RNPC covering C_T (rnpc_ct), eq. 29', 'rnpc_ct', 'paper', {}),
         ('RNPC, h = 0.1 s, eq. 29', 'rnpc', 'paper', {'h': 0.1}),
         ('NMPC (IPOPT, 1 s horizon), eq. 29', 'nmpc', 'paper', {}))


def run_case(controller: str, scenario: str, duration: float = 20.0,
             **settings) -> ExperimentResult:
    """Run one controller on one scenario with the paper's settings (h = 1 s, s_lim = 1e-4)."""
    return run_experiment(ExperimentConfig(
        plant=PlantConfig(scenario=scenario),
        controller=ControllerSettings(controller=controller, **settings),
        duration=duration))


def markdown_table(rows: List[dict]) -> str:
    """Render metric rows (case, controller, scenario and metrics) as a markdown table."""
    lines = ['| case | RMS error [mm] | max error [mm] | control TV [rad/s] | saturated | '
             'loop µs/step |', '|---|---:|---:|---:|---:|---:|']
    for row in rows:
        lines.append(f'| {row["case"]} | {row["rms_error_m"] * 1000:.3f} | '
                     f'{row["max_abs_error_m"] * 1000:.3f} | '
                     f'{row["control_total_variation"]:.1f} | '
                     f'{row["saturated_fraction"]:.1%} | '
                     f'{row.get("loop_us_per_step", float("nan")):.0f} |')
    return '\n'.join(lines)


def run_study(out: str, duration: float = 20.0, plots: bool = True,
              monte_carlo_runs: int = 1000, nmpc_runs: int = 20,
              sweep_runs: int = 200, identification_runs: int = IDENTIFICATION_RUNS,
              progress: Callable[[str], None] = lambda stage: None,
              runner: Optional[SweepRunner] = None) -> dict:
    """Run every case, write plots, results.md and results.json under out; return results.

    Beyond the paper: NMPC and the C_T-covering RNPC on eq. (29); a Monte Carlo of
    monte_carlo_runs drawn time-varying plants (NMPC on the first nmpc_runs of them, its
    solves being slow); an h x s_lim robustness map over sweep_runs plants; uwr_identify's
    error against the sensor noise over identification_runs drawn plants per level.
    progress(stage) is called as each stage starts; the Monte Carlo stages' tasks run where
    runner says (serial by default).
    """
    os.makedirs(out, exist_ok=True)
    progress(f"the paper's {len(CASES)} cases and the s_lim sweep")
    cases = {}

    def case(controller: str, scenario: str, **settings) -> ExperimentResult:
        key = (controller, scenario) + tuple(sorted(settings.items()))
        if key not in cases:
            cases[key] = run_case(controller, scenario, duration, **settings)
        return cases[key]

    rows = []
    for label, controller, scenario, settings in CASES:
        result = case(controller, scenario, **settings)
        rows.append({'case': label, 'controller': controller, 'scenario': scenario,
                     **settings, **result.metrics,
                     'loop_us_per_step': 1e6 * result.wall_time / result.metrics['steps']})
    sweep = {}
    for bound in ('paper', 'rigorous'):
        sweep[bound] = [dict(s_lim=s_lim, **case('rnpc', 'paper', s_lim=s_lim,
                                                 bound=bound).metrics)
                        for s_lim in S_LIM_SWEEP]
    files = []
    if plots:
        progress('plots')
        from uwr_sim.plots import plot_runs, plot_sweep
        for stem, title, members in FIGURES:
            runs = [(controller, case(controller, scenario).trace)
                    for controller, scenario in members]
            files.append(plot_runs(runs, os.path.join(out, stem + '.png'), title))
        series = {f'{bound} bound': ([m['rms_error_m'] for m in sweep[bound]],
                                     [m['control_total_variation'] for m in sweep[bound]])
                  for bound in sweep}
        files.append(plot_sweep(S_LIM_SWEEP, series, os.path.join(out, 'slim_sweep.png')))
    robustness = _robustness(out, monte_carlo_runs, nmpc_runs, sweep_runs, plots,
                             round(duration / 0.01), progress, runner)
    files += robustness.pop('files')
    if identification_runs:
        progress(f'uwr_identify against sensor noise ({identification_runs} plants per level)')
    identification = (noise_monte_carlo(runs=identification_runs, runner=runner)
                      if identification_runs else [])
    if plots and identification:
        files.append(plot_noise(identification, os.path.join(out, 'identification_noise.png')))
    results = {'duration_s': duration, 'control_period_s': 0.01, 'h_s': 1.0,
               'cases': rows, 's_lim_sweep': sweep, **robustness,
               'identification': [dataclasses.asdict(row) for row in identification],
               'files': [os.path.basename(f) for f in files]}
    with open(os.path.join(out, 'results.json'), 'w') as stream:
        json.dump(results, stream, indent=2, sort_keys=True)
    with open(os.path.join(out, 'results.md'), 'w') as stream:
        stream.write(render_markdown(results) + '\n')
    return results


MC_CONTROLLERS = ('rnpc', 'rnpc_ct', 'smc', 'npc', 'pi')
SWEEP_GRID = {'h': [0.1, 0.2, 0.5, 1.0, 2.0], 's_lim': [1e-6, 1e-5, 1e-4, 1e-3]}


def _robustness(out: str, runs: int, nmpc_runs: int, sweep_runs: int, plots: bool,
                steps: int, progress: Callable[[str], None],
                runner: Optional[SweepRunner]) -> dict:
    from uwr_sim import montecarlo
    uncertainty = montecarlo.UncertaintyModel(time_varying=1)
    progress(f'Monte Carlo: {len(MC_CONTROLLERS)} laws on {runs} drawn plants')
    report = montecarlo.monte_carlo(MC_CONTROLLERS, runs, 0, uncertainty, steps=steps,
                                    runner=runner)
    if nmpc_runs:
        progress(f'NMPC on {nmpc_runs} of them (its solves are slow)')
    nmpc = montecarlo.monte_carlo(('rnpc', 'nmpc'), nmpc_runs, 0, uncertainty,
                                  steps=steps, runner=runner) if nmpc_runs else None
    cells = len(SWEEP_GRID['h']) * len(SWEEP_GRID['s_lim'])
    progress(f'the h x s_lim map: {cells} cells of {sweep_runs} plants')
    rows = montecarlo.sweep(SWEEP_GRID, 'rnpc', sweep_runs, 0, uncertainty, steps=steps,
                            runner=runner)
    files = (montecarlo.write_sweep(rows, SWEEP_GRID, out, f'RNPC: median RMS over '
                                    f'{sweep_runs} drawn time-varying plants')
             if plots else [])
    return {'monte_carlo': {'runs': runs, 'seed': 0, 'uncertainty': 'time-varying draws',
                            'summary': report['summary'], 'regions': report['regions'],
                            'nmpc_subset': nmpc and {'runs': nmpc_runs,
                                                     'summary': nmpc['summary']}},
            'sweep': rows, 'files': files}


def _mc_rows(summary: List[dict]) -> List[str]:
    lines = []
    for row in summary:
        rms, peak = row['rms_error_m'], row['max_abs_error_m']
        lines.append(f'| {row["controller"]} | {rms["median"] * 1e3:.2f} | '
                     f'{rms["p95"] * 1e3:.2f} | {rms["worst"] * 1e3:.2f} | '
                     f'{peak["median"] * 1e3:.2f} | '
                     f'{row["control_total_variation"]["median"]:.0f} | '
                     f'{row["saturated_fraction"]["median"]:.1%} | {row["failures"]} |')
    return lines


def sweep_table(sweep: dict) -> str:
    """The s_lim sweep ({'paper': rows, 'rigorous': rows}) as a markdown table."""
    lines = ['| s_lim | RMS paper bound [mm] | TV paper bound [rad/s] | '
             'RMS rigorous [mm] | TV rigorous [rad/s] |', '|---:|---:|---:|---:|---:|']
    for paper, rigorous in zip(sweep['paper'], sweep['rigorous']):
        lines.append(f'| {paper["s_lim"]:.0e} | {paper["rms_error_m"] * 1000:.3f} | '
                     f'{paper["control_total_variation"]:.1f} | '
                     f'{rigorous["rms_error_m"] * 1000:.3f} | '
                     f'{rigorous["control_total_variation"]:.1f} |')
    return '\n'.join(lines)


def monte_carlo_tables(mc: dict) -> str:
    """The Monte Carlo's tables as markdown: controllers, NMPC's subset, regions."""
    lines: List[str] = []
    header = ('| controller | RMS median [mm] | RMS p95 [mm] | RMS worst [mm] | '
              'max abs e median [mm] | TV median [rad/s] | saturated | failures |')
    lines += ['', f'Monte Carlo, {mc["runs"]} time-varying plants (seed {mc["seed"]}):',
              '', header, '|---|---:|---:|---:|---:|---:|---:|---:|',
              *_mc_rows(mc['summary'])]
    if mc.get('nmpc_subset'):
        subset = mc['nmpc_subset']
        lines += ['', f'The first {subset["runs"]} of those plants, with NMPC:', '',
                  header, '|---|---:|---:|---:|---:|---:|---:|---:|',
                  *_mc_rows(subset['summary'])]
    names = list(mc['regions'][0]['median_rms_m'])
    lines += ['', 'Median RMS [mm] by region of the draws (mass tercile; forward C_T '
              'below or above the nominal 0.00167):', '',
              '| mass | thrust | runs | ' + ' | '.join(names) + ' | best |',
              '|---|---|---:|' + '---:|' * len(names) + '---|']
    for region in mc['regions']:
        lines.append(f'| {region["mass"]} | {region["thrust"]} | {region["runs"]} | '
                     + ' | '.join(f'{region["median_rms_m"][name] * 1e3:.2f}'
                                  for name in names) + f' | {region["best"]} |')
    return '\n'.join(lines[1:])  # without the blank line before the first table


def render_markdown(results: dict) -> str:
    """The study's tables as markdown: the figures' cases, the s_lim sweep, the Monte
    Carlo and its regions."""
    lines = [markdown_table(results['cases']), '', sweep_table(results['s_lim_sweep'])]
    if results.get('monte_carlo'):
        lines += ['', monte_carlo_tables(results['monte_carlo'])]
    if results.get('identification'):
        lines += ['', identification_table([NoiseRow(**row)
                                            for row in results['identification']])]
    return '\n'.join(lines)


def identification_table(rows: Sequence[NoiseRow]) -> str:
    """uwr_identify's Monte Carlo with its heading line."""
    return (f'uwr_identify against sensor noise, {rows[0].runs} drawn constant plants per '
            'level (M 40-120 kg, C_D 7-35, C_T +-30 %, T_v 0.02-0.1 s; RNPC on one sweep of '
            'the excitation path, 20 s; |relative error| median / p95):\n\n' + noise_table(rows))


def written_line(out: str, results: dict) -> str:
    """What the study wrote: results.md, how many plots, and the other files by name."""
    plots = [name for name in results['files'] if name.endswith('.png')]
    others = [name for name in results['files'] if not name.endswith('.png')]
    return (f'wrote {os.path.join(out, "results.md")}, {len(plots)} plots'
            + ''.join(f', {name}' for name in others) + f' to {out}/')


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Entry point of uwr_reproduce_paper."""
    parser = argparse.ArgumentParser(
        prog=PROGRAM, description="Reproduce the paper's Figs. 3-7 and the s_lim sweep.")
    parser.add_argument('--out', default='results/paper', help='output folder')
    parser.add_argument('--duration', type=float, default=20.0, help='simulated time [s]')
    parser.add_argument('--no-plots', action='store_true', help='skip the PNG plots')
    parser.add_argument('--monte-carlo', type=int, default=1000,
                        help='drawn plants of the Monte Carlo')
    parser.add_argument('--nmpc-runs', type=int, default=20,
                        help='plants NMPC runs on (about 7 s each)')
    parser.add_argument('--sweep-runs', type=int, default=200,
                        help='plants per point of the h x s_lim map')
    parser.add_argument('--identification-runs', type=int, default=IDENTIFICATION_RUNS,
                        help="plants per noise level of uwr_identify's Monte Carlo; 0: none")
    add_runner_arguments(parser)
    args = parser.parse_args(argv)

    started = time.monotonic()

    def progress(stage: str) -> None:
        print(f'{PROGRAM}: {time.monotonic() - started:5.0f} s: {stage}', file=sys.stderr,
              flush=True)

    def body() -> int:
        with runner_from_args(args) as runner:
            results = run_study(args.out, args.duration, not args.no_plots, args.monte_carlo,
                                args.nmpc_runs, args.sweep_runs, args.identification_runs,
                                progress, runner)
        print(render_markdown(results))
        print('\n' + written_line(args.out, results))
        return 0

    return run_cli(PROGRAM, body)


if __name__ == '__main__':
    sys.exit(main())
