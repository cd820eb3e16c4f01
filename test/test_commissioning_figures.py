"""The commissioning figures of README.md and docs/identify.md are recomputed: their lockstep
figures from the offline runs (the ROS loop records the very same samples: test_ros_identify),
the realtime row only as measured by benchmarks/commissioning_figures.py."""

import re

from conftest import REPO
import pytest

from uwr_sim import commissioning


@pytest.fixture(scope='module')
def figures():
    return commissioning.commissioning_figures()


def _read(name: str) -> str:
    with open(f'{REPO}/{name}') as stream:
        return stream.read()


def test_identify_md_holds_the_recomputed_error_table_and_tracking(figures):
    """Every lockstep row and the tracking sentence, digit for digit; the realtime row as the
    script writes it (four signed percentages)."""
    text = _read('docs/identify.md')
    rows = commissioning.block(text, 'identify-errors').splitlines()
    realtime = [row for row in rows if row.startswith(f'| {commissioning.REALTIME_RUN} |')]
    assert len(realtime) == 1, rows
    cell = r' (?:[+−]\d+\.\d\d|0\.00) % \|'
    assert re.fullmatch(rf'\| {re.escape(commissioning.REALTIME_RUN)} \|' + cell * 4,
                        realtime[0]), realtime[0]
    expected = commissioning.identify_blocks(figures, realtime[0])
    assert commissioning.block(text, 'identify-errors') == expected['identify-errors']
    assert commissioning.block(text, 'identify-tracking') == expected['identify-tracking']


def test_the_readme_holds_the_recomputed_recipe_figures(figures):
    """β, the RMS before and after and the command's variation of the README's recipe."""
    text = _read('README.md')
    assert commissioning.block(text, 'identify-figures') == commissioning.readme_block(figures)


def test_the_identified_file_helps_on_both_plants(figures):
    """What the prose says of the figures: RNPC tracks better with the identified file."""
    assert (figures.heavy_identified['rms_error_m']
            < 0.5 * figures.heavy_default['rms_error_m'])
    assert (figures.recipe_identified['rms_error_m']
            < 0.1 * figures.recipe_default['rms_error_m'])
    assert figures.recipe_beta > 1.0
