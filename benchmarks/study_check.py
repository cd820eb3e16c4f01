"""The README's study figures recomputed: every line of its tables must be what the code
computes now (the suite checks the cheap cases itself, test_study.py; this is the rest).

--quick (what the suite runs): the Monte Carlo over 1000 drawn plants and its regions, and
uwr_identify's Monte Carlo without noise and at 0.5 mm, 2 mm/s, 0.5 rad/s (about 15 s).
Full: also the NMPC case, NMPC's 20-plant subset and every noise level (about 3 min).
Usage: python benchmarks/study_check.py [--quick]; exit 0 when all agree, 1 naming the lines
that do not.
"""

import argparse
import os
import sys

import venv_guard  # noqa: F401 - before the rest: without uwr, one line, not a traceback

HERE = os.path.dirname(os.path.abspath(__file__))
README = os.path.join(os.path.dirname(HERE), 'README.md')


def readme_block() -> str:
    """The README's study tables (between its study-table markers)."""
    with open(README) as stream:
        text = stream.read()
    return text[text.index('<!-- study-table:start -->'):text.index('<!-- study-table:end -->')]


def expected_lines(quick: bool) -> list:
    """The table lines the code computes now (the loop µs/step column aside)."""
    from uwr_sim import montecarlo
    from uwr_sim.study import CASES, MC_CONTROLLERS, markdown_table, monte_carlo_tables, run_case
    uncertainty = montecarlo.UncertaintyModel(time_varying=1)
    report = montecarlo.monte_carlo(MC_CONTROLLERS, 1000, 0, uncertainty, steps=2000)
    mc = {'runs': 1000, 'seed': 0, 'summary': report['summary'], 'regions': report['regions'],
          'nmpc_subset': None}
    lines = []
    if not quick:
        nmpc = montecarlo.monte_carlo(('rnpc', 'nmpc'), 20, 0, uncertainty, steps=2000)
        mc['nmpc_subset'] = {'runs': 20, 'summary': nmpc['summary']}
        label, controller, scenario, settings = next(c for c in CASES if c[1] == 'nmpc')
        row = markdown_table([{'case': label, **run_case(controller, scenario,
                                                         **settings).metrics}])
        lines.append(row.splitlines()[-1].rsplit(' | ', 1)[0])  # without µs/step
    lines += [line for line in monte_carlo_tables(mc).splitlines() if line.strip()]
    from uwr_sim.identification_study import NOISE_LEVELS, noise_monte_carlo
    from uwr_sim.study import IDENTIFICATION_RUNS, identification_table
    levels = NOISE_LEVELS[:3:2] if quick else NOISE_LEVELS  # each level's rows stand alone
    rows = noise_monte_carlo(levels, runs=IDENTIFICATION_RUNS)
    return lines + [line for line in identification_table(rows).splitlines() if line.strip()]


def main() -> int:
    """Compare; print what differs."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--quick', action='store_true', help='the Monte Carlo only (CI)')
    args = parser.parse_args()
    block = readme_block()
    missing = [line for line in expected_lines(args.quick) if line not in block]
    for line in missing:
        print(f'study_check: README lacks (or has other figures for): {line}')
    if not missing:
        print('study_check: the README study tables are what the code computes'
              + (' (Monte Carlo)' if args.quick else ''))
    return 1 if missing else 0


if __name__ == '__main__':
    sys.exit(main())
