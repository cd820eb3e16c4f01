"""The README's recipes run as written, twice in a row, in a folder laid out like the
repository (its files linked, its own results/): the main command, then the identification
recipe, the docs' bag lines on `results/closed_loop/latest` between them. The second time round
`latest` and every output are the second run's, and the figures are the ones the README shows."""

import json
import os
import re
import subprocess

from conftest import REPO
import pytest
from ros_helpers import next_domain_id, run_reporting_stacks

from uwr_sim import commissioning

pytestmark = [pytest.mark.ros, pytest.mark.slow]

PROGRAM = 'uwr_closed_loop'


def _text(name: str) -> str:
    with open(os.path.join(REPO, name)) as stream:
        return stream.read()


def bash_blocks(text: str) -> list:
    """The command lines of every ```bash block of a Markdown text, block by block."""
    return [[line for line in block.split('```', 1)[0].splitlines() if line.strip()]
            for block in text.split('```bash\n')[1:]]


def block_running(blocks: list, program: str) -> list:
    """The one block whose lines run program."""
    found = [block for block in blocks if any(program in line for line in block)]
    assert len(found) == 1, (program, found)
    return found[0]


@pytest.fixture
def checkout(tmp_path):
    """A folder that is the repository to the launch scripts (every top-level entry linked,
    .venv too) but keeps its own results/."""
    if not os.access(os.path.join(REPO, '.venv', 'bin', PROGRAM), os.X_OK):
        pytest.skip('the recipes name .venv/bin/: tests run from an install space')
    for name in os.listdir(REPO):
        if name not in ('results', '.git'):
            os.symlink(os.path.join(REPO, name), tmp_path / name)
    return tmp_path


def run_line(line: str, domain_id: int, code: int = 0) -> subprocess.CompletedProcess:
    """One recipe line through bash, on a domain of its own; it must exit with code."""
    done = run_reporting_stacks(['bash', '-c', line], 240, {
        **os.environ, 'ROS_DOMAIN_ID': str(domain_id),
        'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST'})
    assert done.returncode == code, (line, done.stderr[-4000:])
    assert 'Traceback' not in done.stderr, (line, done.stderr[-4000:])
    return done


def readme_output() -> list:
    """The lines the README shows its main command ending with."""
    text = _text('README.md')
    shown = text.split('```text\n', 1)[1].split('```', 1)[0].splitlines()
    assert shown[0].startswith(f'{PROGRAM}: bag: ') and len(shown) == 4, shown
    return shown


def bag_of(done: subprocess.CompletedProcess) -> str:
    """The bag a run named on its bag line."""
    lines = [line for line in done.stderr.splitlines()
             if line.startswith(f'{PROGRAM}: bag: ')]
    assert len(lines) == 1, done.stderr
    return lines[0].split(': bag: ', 1)[1]


def test_the_readme_recipes_run_as_written_twice_in_a_row(checkout, monkeypatch):
    monkeypatch.chdir(checkout)
    readme = bash_blocks(_text('README.md'))
    main = readme[0][0]
    assert main.startswith('./launch_scripts/closed_loop ')
    recipe = block_running(readme, 'uwr_identify')
    bag_lines = [line for line in block_running(bash_blocks(_text('docs/bags.md')), 'uwr_regress')
                 if 'uwr_player' not in line and '/tmp/' not in line]
    shown = readme_output()
    figures = commissioning.block(_text('README.md'), 'identify-figures')
    rms = re.search(r'RMS [\d.]+ → ([\d.]+) mm, at a control total\nvariation of ([\d ]+) rad/s',
                    figures)
    assert rms, figures
    domain_id = next_domain_id()
    latest = checkout / 'results' / 'closed_loop' / 'latest'
    bags, identified = [], []
    for _ in range(2):
        done = run_line(main, domain_id)
        lines = done.stderr.splitlines()
        assert re.fullmatch(rf'{PROGRAM}: bag: {checkout}/results/closed_loop/bag-\d{{8}}-\d{{6}}',
                            lines[-3]), lines[-3:]
        assert done.stdout.splitlines() == [shown[1]]  # the metrics the README shows
        assert lines[-2:] == [shown[2], f'{PROGRAM}: plot: {checkout}/results/closed_loop/'
                              'closed_loop.png'], lines[-2:]
        bags.append(bag_of(done))
        info, regress = (run_line(line, domain_id) for line in bag_lines)
        assert 'Complete:     yes' in info.stdout
        assert f'Files:        {os.path.basename(bags[-1])}_0.mcap' in info.stdout
        assert '2000 commands replayed bit for bit (rnpc)' in regress.stderr
        excitation, identify, rerun = (run_line(line, domain_id) for line in recipe)
        bags.append(bag_of(excitation))
        identified.append((checkout / 'identified.yaml').read_text())
        metrics = json.loads(rerun.stdout)
        assert f'{metrics["rms_error_m"] * 1000:.2f}' == rms.group(1)
        assert f'{metrics["control_total_variation"]:,.0f}'.replace(',', ' ') == rms.group(2)
        bags.append(bag_of(rerun))
        assert os.path.realpath(latest) == os.path.realpath(bags[-1])
        # that run took two params files: replayed with the defaults, regress says what to give
        regress = run_line(bag_lines[-1], domain_id, code=1)
        assert regress.stderr.strip().endswith(
            'replayed with the node defaults: if the run took --params files, give uwr_regress '
            'the same ones, in the same order'), regress.stderr
        files = recipe[-1].split('uwr_closed_loop ', 1)[1].split('#', 1)[0]
        regress = run_line(f'{bag_lines[-1].split("#", 1)[0]} {files}', domain_id)
        assert '2000 commands replayed bit for bit (rnpc)' in regress.stderr
    assert len(set(bags)) == 6 and all(os.path.isdir(bag) for bag in bags)
    # the second identification read the second excitation run's bag, not one pooled or stale
    assert identified[0] == identified[1]
