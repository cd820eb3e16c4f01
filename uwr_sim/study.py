"""uwr_reproduce_paper: the paper's simulation study (Figs. 3-7) and the s_lim sweep."""

import argparse
import json
import os
import sys
from typing import List, Optional, Sequence

from uwr_control.controllers import ControllerSettings
from uwr_sim.cli import run_cli
from uwr_sim.closed_loop import ExperimentConfig, ExperimentResult, PlantConfig, run_experiment

__all__ = ['FIGURES', 'S_LIM_SWEEP', 'run_case', 'run_study', 'markdown_table', 'main']

PROGRAM = 'uwr_reproduce_paper'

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


def run_case(controller: str, scenario: str, duration: float = 20.0,
             **settings) -> ExperimentResult:
    """Run one controller on one scenario with the paper's settings (h = 1 s, s_lim = 1e-4)."""
    return run_experiment(ExperimentConfig(
        plant=PlantConfig(scenario=scenario),
        controller=ControllerSettings(controller=controller, **settings),
        duration=duration))


def markdown_table(rows: List[dict]) -> str:
    """Render metric rows (case, controller, scenario and metrics) as a markdown table."""
    lines = ['| case | RMS error [mm] | max error [mm] | control TV [rad/s] | saturated |',
             '|---|---:|---:|---:|---:|']
    for row in rows:
        lines.append(f'| {row["case"]} | {row["rms_error_m"] * 1000:.3f} | '
                     f'{row["max_abs_error_m"] * 1000:.3f} | '
                     f'{row["control_total_variation"]:.1f} | '
                     f'{row["saturated_fraction"]:.1%} |')
    return '\n'.join(lines)


def run_study(out: str, duration: float = 20.0, plots: bool = True) -> dict:
    """Run every case, write plots, results.md and results.json under out; return results."""
    os.makedirs(out, exist_ok=True)
    cases = {}

    def case(controller: str, scenario: str, **settings) -> ExperimentResult:
        key = (controller, scenario) + tuple(sorted(settings.items()))
        if key not in cases:
            cases[key] = run_case(controller, scenario, duration, **settings)
        return cases[key]

    rows = []
    labels = [('PI, nominal (Fig. 3)', 'pi', 'nominal', {}),
              ('PI, eq. 29 (Fig. 4)', 'pi', 'paper', {}),
              ('sliding mode, eq. 29 (Fig. 5)', 'smc', 'paper', {}),
              ('NPC, eq. 29 (Fig. 6)', 'npc', 'paper', {}),
              ('RNPC paper bound, eq. 29 (Fig. 7)', 'rnpc', 'paper', {}),
              ('RNPC rigorous bound, eq. 29', 'rnpc', 'paper', {'bound': 'rigorous'})]
    for label, controller, scenario, settings in labels:
        metrics = case(controller, scenario, **settings).metrics
        rows.append({'case': label, 'controller': controller, 'scenario': scenario,
                     **settings, **metrics})
    sweep = {}
    for bound in ('paper', 'rigorous'):
        sweep[bound] = [dict(s_lim=s_lim, **case('rnpc', 'paper', s_lim=s_lim,
                                                 bound=bound).metrics)
                        for s_lim in S_LIM_SWEEP]
    files = []
    if plots:
        from uwr_sim.plots import plot_runs, plot_sweep
        for stem, title, members in FIGURES:
            runs = [(controller, case(controller, scenario).trace)
                    for controller, scenario in members]
            files.append(plot_runs(runs, os.path.join(out, stem + '.png'), title))
        series = {f'{bound} bound': ([m['rms_error_m'] for m in sweep[bound]],
                                     [m['control_total_variation'] for m in sweep[bound]])
                  for bound in sweep}
        files.append(plot_sweep(S_LIM_SWEEP, series, os.path.join(out, 'slim_sweep.png')))
    results = {'duration_s': duration, 'control_period_s': 0.01, 'h_s': 1.0,
               'cases': rows, 's_lim_sweep': sweep, 'files': [os.path.basename(f)
                                                            for f in files]}
    with open(os.path.join(out, 'results.json'), 'w') as stream:
        json.dump(results, stream, indent=2, sort_keys=True)
    with open(os.path.join(out, 'results.md'), 'w') as stream:
        stream.write(render_markdown(results) + '\n')
    return results


def render_markdown(results: dict) -> str:
    """The study's tables as markdown: the figures' cases, then the s_lim sweep."""
    lines = [markdown_table(results['cases']), '',
             '| s_lim | RMS paper bound [mm] | TV paper bound [rad/s] | '
             'RMS rigorous [mm] | TV rigorous [rad/s] |',
             '|---:|---:|---:|---:|---:|']
    for paper, rigorous in zip(results['s_lim_sweep']['paper'],
                               results['s_lim_sweep']['rigorous']):
        lines.append(f'| {paper["s_lim"]:.0e} | {paper["rms_error_m"] * 1000:.3f} | '
                     f'{paper["control_total_variation"]:.1f} | '
                     f'{rigorous["rms_error_m"] * 1000:.3f} | '
                     f'{rigorous["control_total_variation"]:.1f} |')
    return '\n'.join(lines)


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Entry point of uwr_reproduce_paper."""
    parser = argparse.ArgumentParser(
        prog=PROGRAM, description="Reproduce the paper's Figs. 3-7 and the s_lim sweep.")
    parser.add_argument('--out', default='results/paper', help='output folder')
    parser.add_argument('--duration', type=float, default=20.0, help='simulated time [s]')
    parser.add_argument('--no-plots', action='store_true', help='skip the PNG plots')
    args = parser.parse_args(argv)

    def body() -> int:
        results = run_study(args.out, args.duration, not args.no_plots)
        print(render_markdown(results))
        print(f'\nwrote {os.path.join(args.out, "results.md")} and '
              f'{len(results["files"])} plots to {args.out}/')
        return 0

    return run_cli(PROGRAM, body)


if __name__ == '__main__':
    sys.exit(main())
