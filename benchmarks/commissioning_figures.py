"""The commissioning figures of README.md and docs/identify.md, written between their markers.

The lockstep figures (identification errors, RNPC with the identified params file, the README
recipe's β and RMS) come from uwr_sim.commissioning, on the offline runs the ROS lockstep loop
equals to the last bit; test_commissioning_figures recomputes them against the docs. The
realtime row is measured here: `uwr_closed_loop --mode realtime` on the heavy plant over one
excitation sweep, recorded, then `uwr_identify --json` on its bag.
Usage: python benchmarks/commissioning_figures.py [--write-docs] [--domain-id N]
"""

import argparse
from dataclasses import asdict
import json
import os
import subprocess
import sys
import tempfile

import venv_guard  # noqa: F401 - before the rest: without uwr, one line, not a traceback

# isort: split

import yaml

from uwr_msgs_json.ros.executables import find_executable
from uwr_sim import commissioning
from uwr_sim.identification_study import plant_ratios

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
README = os.path.join(ROOT, 'README.md')
IDENTIFY = os.path.join(ROOT, 'docs', 'identify.md')
PLANT_FIELDS = ('scenario', 'mass_kg', 'drag_coefficient', 'thrust_forward', 'thrust_backward',
                'thruster_tau', 'noise_std_x', 'noise_std_xdot', 'noise_std_omega', 'noise_seed')


def realtime_errors(domain_id: int) -> dict:
    """Identification errors [%] of a realtime run of the heavy plant over one sweep."""
    plant = commissioning.HEAVY_PLANT
    with tempfile.TemporaryDirectory(prefix='uwr-commissioning-') as folder:
        plant_file = os.path.join(folder, 'plant.yaml')
        with open(plant_file, 'w') as stream:
            yaml.safe_dump({'/**/uwr_sim_node': {'ros__parameters': {
                name: getattr(plant, name) for name in PLANT_FIELDS}}}, stream)
        out = os.path.join(folder, 'run')
        subprocess.run([find_executable('uwr_closed_loop'), '--mode', 'realtime', '--path',
                        'excitation', '--duration', f'{commissioning.EXCITATION_DURATION:g}',
                        '--params', os.path.join(ROOT, 'config', 'uwr.yaml'), '--params',
                        plant_file, '--no-plot', '--domain-id', str(domain_id), '--out', out],
                       check=True, stdout=subprocess.DEVNULL, timeout=300)
        with open(os.path.join(out, 'run.json')) as stream:
            bag = json.load(stream)['bag']
        done = subprocess.run([find_executable('uwr_identify'), bag, '--json'], check=True,
                              capture_output=True, text=True, timeout=120)
    document = json.loads(done.stdout)
    truth = plant_ratios(plant)
    return {name: (document[name] / value - 1.0) * 100.0 for name, value in truth.items()}


def write_docs(figures: commissioning.CommissioningFigures, realtime_row: str) -> None:
    """Replace the marked blocks of README.md and docs/identify.md."""
    with open(IDENTIFY) as stream:
        text = stream.read()
    for name, content in commissioning.identify_blocks(figures, realtime_row).items():
        text = commissioning.replace_block(text, name, content)
    with open(IDENTIFY, 'w') as stream:
        stream.write(text)
    with open(README) as stream:
        text = stream.read()
    text = commissioning.replace_block(text, 'identify-figures',
                                       commissioning.readme_block(figures))
    with open(README, 'w') as stream:
        stream.write(text)


def main() -> int:
    """Compute the figures, print them; with --write-docs update the docs."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--write-docs', action='store_true',
                        help='replace the blocks in README.md and docs/identify.md')
    parser.add_argument('--domain-id', type=int, default=58, help="the realtime run's domain")
    parser.add_argument('--json', action='store_true', help='print the figures as JSON')
    args = parser.parse_args()
    figures = commissioning.commissioning_figures()
    realtime = realtime_errors(args.domain_id)
    realtime_row = commissioning.error_row(commissioning.REALTIME_RUN, realtime)
    if args.json:
        print(json.dumps({**asdict(figures), 'realtime_errors': realtime}, sort_keys=True))
    else:
        blocks = commissioning.identify_blocks(figures, realtime_row)
        print('\n\n'.join([*blocks.values(), commissioning.readme_block(figures)]))
    if args.write_docs:
        write_docs(figures, realtime_row)
    return 0


if __name__ == '__main__':
    sys.exit(main())
