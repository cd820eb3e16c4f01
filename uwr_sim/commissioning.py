"""The commissioning figures of README.md and docs/identify.md: identification errors and
RNPC with the identified params file, on the offline runs the ROS lockstep loop records to
the last bit (test_ros_identify checks it), rendered as the docs' marked blocks."""

from dataclasses import dataclass, replace
import re
import textwrap
from typing import Dict, Mapping

import yaml

from uwr_bag.identify import params_text, report
from uwr_control.control_loop import controller_from_values
from uwr_control.identification import IdentifySettings, LoopSamples, identify
from uwr_control.trajectory import CosinePath, Path, SweepSettings, make_path
from uwr_sim.identification_study import plant_ratios, recorded_run
from uwr_sim.plant_config import PlantConfig

__all__ = ['IDENTIFICATION_NOISE', 'HEAVY_CONSTANT', 'HEAVY_PLANT', 'EXCITATION_DURATION',
           'RECIPE_MASS_KG', 'REALTIME_RUN', 'ratio_errors', 'identified_parameters',
           'CommissioningFigures', 'commissioning_figures', 'error_row', 'identify_blocks',
           'readme_block', 'block', 'replace_block']

#: Sensor noise of the identification runs: 0.5 mm, 2 mm/s, 0.5 rad/s (seeded).
IDENTIFICATION_NOISE = {'noise_std_x': 5e-4, 'noise_std_xdot': 2e-3, 'noise_std_omega': 0.5,
                        'noise_seed': 7}
#: The heavy plant of docs/identify.md: 120 kg, C_D 35, C_T 0.0019 / 0.0032, T_v 0.08 s;
#: HEAVY_PLANT measures it with IDENTIFICATION_NOISE.
HEAVY_CONSTANT = PlantConfig(scenario='constant', mass_kg=120.0, drag_coefficient=35.0,
                             thrust_forward=0.0019, thrust_backward=0.0032, thruster_tau=0.08)
HEAVY_PLANT = replace(HEAVY_CONSTANT, **IDENTIFICATION_NOISE)
EXCITATION_DURATION = 20.3  # s: one sweep, cycles of 10, 6.3 and 4 s
TRACKING_DURATION = 20.0  # s: two periods of the cosine path
RECIPE_MASS_KG = 85.0  # the README recipe's --mass-kg
REALTIME_RUN = f'realtime, excitation path, {EXCITATION_DURATION:g} s'
RATIO_NAMES = ('g_forward', 'g_backward', 'drag_per_mass', 'thruster_tau')
CONTROLLER_NODE = '/**/uwr_controller_node'


def ratio_errors(samples: LoopSamples, plant: PlantConfig) -> Dict[str, float]:
    """Relative error [%] of g_f, g_b, d and T_v identified from samples of a constant
    plant (uwr_identify's settings)."""
    result = identify([samples], IdentifySettings())
    estimates = {**result.ratios, 'thruster_tau': result.thruster_tau}
    truth = plant_ratios(plant)
    return {name: (estimates[name].value / truth[name] - 1.0) * 100.0 for name in RATIO_NAMES}


def identified_parameters(samples: LoopSamples, mass_kg: float) -> Dict[str, object]:
    """The controller parameters `uwr_identify --mass-kg M --out FILE` writes, as read back
    from the file's text."""
    result = identify([samples], IdentifySettings())
    text = params_text(result, report(result, mass_kg))
    return yaml.safe_load(text)[CONTROLLER_NODE]['ros__parameters']


def _tracking(plant: PlantConfig, values: Mapping[str, object]) -> dict:
    """The launcher's metrics of RNPC (node parameters values over the defaults) on the
    cosine path."""
    return recorded_run(plant, CosinePath(), TRACKING_DURATION,
                        controller_from_values(values), 0.01)[1]


@dataclass(frozen=True)
class CommissioningFigures:
    """The figures: identification errors [%] per lockstep run, and RMS / max error [m] and
    control total variation [rad/s] of RNPC before and after, on the heavy plant and on the
    README recipe's default plant (eq. 29)."""

    errors: Dict[str, Dict[str, float]]
    heavy_default: dict
    heavy_identified: dict
    recipe_default: dict
    recipe_identified: dict
    recipe_beta: float


def commissioning_figures() -> CommissioningFigures:
    """Every lockstep figure of the docs' commissioning blocks (about 1 s)."""
    excitation: Path = make_path(CosinePath(), SweepSettings('excitation'))
    heavy_cosine = recorded_run(HEAVY_PLANT, CosinePath(), TRACKING_DURATION,
                                controller_from_values({}), 0.01)[0]
    heavy_sweep = recorded_run(HEAVY_PLANT, excitation, EXCITATION_DURATION,
                               controller_from_values({}), 0.01)[0]
    errors = {'lockstep, cosine path, 20 s': ratio_errors(heavy_cosine, HEAVY_PLANT),
              f'lockstep, excitation path, {EXCITATION_DURATION:g} s':
                  ratio_errors(heavy_sweep, HEAVY_PLANT)}
    heavy_values = identified_parameters(heavy_sweep, HEAVY_PLANT.mass_kg)
    recipe_plant = PlantConfig()
    recipe_sweep = recorded_run(recipe_plant, excitation, EXCITATION_DURATION,
                                controller_from_values({}), 0.01)[0]
    recipe_values = identified_parameters(recipe_sweep, RECIPE_MASS_KG)
    return CommissioningFigures(
        errors, _tracking(HEAVY_PLANT, {}), _tracking(HEAVY_PLANT, heavy_values),
        _tracking(recipe_plant, {}), _tracking(recipe_plant, recipe_values),
        float(recipe_values['beta']))


def error_row(run: str, errors: Mapping[str, float]) -> str:
    """One row of identify.md's error table."""
    def cell(value: float) -> str:
        text = f'{value:+.2f}'
        return ('0.00' if float(text) == 0.0 else text.replace('-', '−')) + ' %'
    cells = ' | '.join(cell(errors[name]) for name in RATIO_NAMES)
    return f'| {run} | {cells} |'


def _mm(value_m: float, digits: int = 2) -> str:
    return f'{value_m * 1e3:.{digits}f}'


def _thousands(value: float) -> str:
    return f'{value:,.0f}'.replace(',', ' ')


def identify_blocks(figures: CommissioningFigures, realtime_row: str) -> Dict[str, str]:
    """docs/identify.md's marked blocks: the error table (realtime_row: the row
    benchmarks/identify_figures.py measured) and the tracking sentence."""
    table = ['| run | g_f | g_b | d | T_v |', '|---|---:|---:|---:|---:|',
             *(error_row(run, errors) for run, errors in figures.errors.items()), realtime_row]
    before, after = figures.heavy_default, figures.heavy_identified
    tracking = textwrap.fill(
        f'The params file from the lockstep excitation run (`--mass-kg {HEAVY_PLANT.mass_kg:g}`) '
        f'then takes RNPC on the cosine path ({TRACKING_DURATION:g} s) from '
        f'{_mm(before["rms_error_m"])} mm RMS (default model: M̂ = 70 kg) to '
        f'{_mm(after["rms_error_m"])} mm (max error {_mm(before["max_abs_error_m"], 1)} → '
        f'{_mm(after["max_abs_error_m"], 1)} mm; its command varies more, '
        f'{_thousands(before["control_total_variation"])} → '
        f'{_thousands(after["control_total_variation"])} rad/s: the heavier plant\'s true '
        'gain is lower, so the same state noise asks for more thrust). The errors are of the '
        'recorded (measured) position, as `uwr_closed_loop` reports them.', 92,
        break_on_hyphens=False)
    return {'identify-errors': '\n'.join(table), 'identify-tracking': tracking}


def readme_block(figures: CommissioningFigures) -> str:
    """The README's commissioning figures (its identify-figures block)."""
    sweep = figures.errors[f'lockstep, excitation path, {EXCITATION_DURATION:g} s']
    worst = max(abs(value) for name, value in sweep.items() if name != 'thruster_tau')
    heavy_before, heavy_after = figures.heavy_default, figures.heavy_identified
    before, after = figures.recipe_default, figures.recipe_identified
    return textwrap.fill(
        f'On a {HEAVY_PLANT.mass_kg:g} kg plant with sensor noise the ratios come back within '
        f'{worst:.1f} % (T_v {abs(sweep["thruster_tau"]):.1f} %) from one excitation sweep, '
        f'and the identified file takes RNPC\'s RMS from {_mm(heavy_before["rms_error_m"])} mm '
        f'(default model) to {_mm(heavy_after["rms_error_m"])} mm. The three commands above, '
        "as they stand (the default plant is eq. 29's), give RNPC bounds that cover its C_T "
        f'variation too (β {figures.recipe_beta:.2f}): RMS {_mm(before["rms_error_m"])} → '
        f'{_mm(after["rms_error_m"])} mm, at a control total variation of '
        f'{_thousands(after["control_total_variation"])} rad/s against '
        f'{_thousands(before["control_total_variation"])} (a wider β chatters more at '
        's_lim = 1e-4; see the s_lim sweep below).', 92, break_on_hyphens=False)


def block(text: str, name: str) -> str:
    """The text between `<!-- name:start -->` and `<!-- name:end -->` (ValueError if
    missing)."""
    found = re.search(rf'<!-- {name}:start -->\n(.*?)\n<!-- {name}:end -->', text, re.S)
    if found is None:
        raise ValueError(f'no {name} block')
    return found.group(1)


def replace_block(text: str, name: str, content: str) -> str:
    """text with its name block's content replaced."""
    old = block(text, name)
    start = text.index(f'<!-- {name}:start -->\n') + len(f'<!-- {name}:start -->\n')
    return text[:start] + content + text[start + len(old):]
