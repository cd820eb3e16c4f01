"""uwr_identify: bags of the robot's own loop -> its plant ratios, T_v, and RNPC's params file.

Reads the states, the thruster state (Omega) and the commands of each bag (any namespace),
fits eq. (1) over M and eq. (3) (uwr_control.identification), and prints the estimates with
their 95 % intervals; with the weighed mass (--mass-kg) or a bench-tested forward thrust
coefficient (--thrust-forward) the absolute values too. --out writes a ROS parameters file
for uwr_controller_node: the nominal model and RNPC's bounds.
"""

import argparse
import json
import math
import os
import sys
import tempfile
from typing import Dict, List, Optional, Sequence

import numpy as np

from uwr_bag.analysis import load_loop
from uwr_control.identification import (
    RATIOS,
    REFERENCE_MASS_KG,
    Identification,
    IdentificationError,
    IdentifySettings,
    LoopSamples,
    identify,
)
from uwr_msgs_json import contract
from uwr_msgs_json.cli import HelpFormatter, add_settings_options, run_cli, settings_from_args

__all__ = ['build_parser', 'load_samples', 'report', 'params_text', 'main']

PROGRAM = 'uwr_identify'
#: The topics identification needs; a bag with a message of one of them refused (malformed,
#: non-finite or out of range) is refused whole: a corrupted sensor must not become a model.
NEEDED = (contract.STATE, contract.THRUSTER_STATE, contract.COMMAND)
ABSOLUTE = ('mass_kg', 'drag_coefficient', 'thrust_forward', 'thrust_backward')


def load_samples(path: str) -> LoopSamples:
    """A bag's answered samples for identification; IdentificationError naming what is
    missing (no thruster state, corrupted samples)."""
    record = load_loop(path)
    for spec in NEEDED:
        if not record.counts.get(spec.name):
            raise IdentificationError(f'{path}: no {spec.name} ({spec.type_name}) recorded: '
                                      'identification needs states, thruster state and '
                                      'commands')
        refused = record.refused.get(spec.name, 0)
        if refused:
            raise IdentificationError(f'{path}: {refused} {spec.name} messages refused by '
                                      'the contract (malformed, not finite or out of range): '
                                      'not a bag to identify from')
    columns = record.columns
    if np.all(np.isnan(columns['omega'])):
        raise IdentificationError(f'{path}: no {contract.THRUSTER_STATE.name} sample has the '
                                  'stamp of an answered state: Omega is needed')
    return LoopSamples(columns['t'], columns['x'], columns['xdot'], columns['omega'],
                       columns['omega_ref'], source=path)


def report(result: Identification, mass_kg: Optional[float] = None,
           thrust_forward: Optional[float] = None) -> Dict[str, object]:
    """The --json document: every estimate with its <name>_ci95, the fit and the bounds."""
    document: Dict[str, object] = {}
    absolute = result.absolute(mass_kg, thrust_forward)
    for name in ABSOLUTE:
        estimate = absolute.get(name)
        document[name] = estimate.value if estimate else None
        document[name + '_ci95'] = list(estimate.ci95) if estimate else None
    for name, estimate in [*result.ratios.items(), ('thruster_tau', result.thruster_tau)]:
        document[name] = estimate.value
        document[name + '_ci95'] = list(estimate.ci95)
    mass = result.model_mass(mass_kg, thrust_forward)
    document.update({
        'mass_source': ('given' if mass_kg is not None else 'thrust_forward'
                        if thrust_forward is not None else None),
        'residual_rms': {'x': result.residual_rms_x, 'xdot': result.residual_rms_xdot,
                         'omega': result.residual_rms_omega},
        'ranges': {name: list(result.ranges[name]) for name in RATIOS},
        'bounds': result.bounds(mass),
        'model_mass_kg': mass,
        'margin': result.margin,
        'period': result.period,
        'duration': result.duration,
        'samples': result.samples,
        'segments': result.segments,
        'windows': result.windows,
        'bags': result.sources,
    })
    return document


def _number(value: float) -> str:
    """A float as YAML that both rcl and PyYAML read as a double (a '.' in the mantissa)."""
    text = repr(float(value))
    if 'e' in text and '.' not in text.split('e')[0]:
        mantissa, exponent = text.split('e')
        text = f'{mantissa}.0e{exponent}'
    return text


def params_text(result: Identification, document: Dict[str, object]) -> str:
    """A ROS parameters file for uwr_controller_node: the model and RNPC's bounds."""
    mass = document['model_mass_kg']
    source = {'given': 'the weighed mass (--mass-kg)',
              'thrust_forward': 'from the bench-tested C_T,f (--thrust-forward)',
              None: f'not known: written at the reference mass {REFERENCE_MASS_KG:g} kg (the '
                    'controllers use only C_T/M and C_D/M, so any mass gives the same law)'}
    bounds = document['bounds']
    values = [
        ('model_mass_kg', mass, 'kg, M_hat'),
        ('model_drag_coefficient', result.ratios['drag_per_mass'].value * mass,
         'N*s^2/m^2, C_D_hat'),
        ('model_thrust_forward', result.ratios['g_forward'].value * mass,
         'N/(rad/s)^2, C_T_hat forward'),
        ('model_thrust_backward', result.ratios['g_backward'].value * mass,
         'N/(rad/s)^2, C_T_hat backward'),
        ('beta', bounds['beta'], 'largest g_hat/g or g/g_hat seen, with the margin'),
        ('mass_min', bounds['mass_min'], 'kg, M_min'),
        ('mass_max', bounds['mass_max'], 'kg, M_max'),
        ('drag_max', bounds['drag_max'], 'N*s^2/m^2, C_D,max'),
        ('thrust_forward_min', bounds['thrust_forward_min'], 'N/(rad/s)^2'),
        ('thrust_forward_max', bounds['thrust_forward_max'], 'N/(rad/s)^2'),
        ('thrust_backward_min', bounds['thrust_backward_min'], 'N/(rad/s)^2'),
        ('thrust_backward_max', bounds['thrust_backward_max'], 'N/(rad/s)^2'),
    ]
    lines = [f'# uwr_controller_node parameters from {PROGRAM}: '
             f'{", ".join(os.path.basename(os.path.normpath(s)) for s in result.sources)}',
             f'# {result.duration:.4g} s of samples, {result.segments} segments, '
             f'{result.windows} windows, margin {result.margin:g}',
             f'# mass: {source[document["mass_source"]]}',
             f'# thruster T_v = {result.thruster_tau.value:.4g} s (thruster_tau of the sim; '
             'the controller does not take it)',
             '# Load it after config/uwr.yaml: --ros-args --params-file config/uwr.yaml '
             '--params-file THIS, or uwr_closed_loop --params config/uwr.yaml --params THIS',
             '/**/uwr_controller_node:', '  ros__parameters:']
    lines += [f'    {name}: {_number(value)}  # {unit}' for name, value, unit in values]
    return '\n'.join(lines) + '\n'


def _summary(document: Dict[str, object]) -> str:
    def row(name: str, unit: str) -> str:
        low, high = document[name + '_ci95']
        return f'{name:18s} {document[name]:.6g} {unit}  (95 %: {low:.6g} .. {high:.6g})'

    lines = [row('g_forward', 'm/s^2 per rad^2/s^2'), row('g_backward', 'm/s^2 per rad^2/s^2'),
             row('drag_per_mass', '1/m'), row('thruster_tau', 's')]
    if document['mass_kg'] is not None:
        lines += [row('mass_kg', 'kg'), row('drag_coefficient', 'N s^2/m^2'),
                  row('thrust_forward', 'N/(rad/s)^2'), row('thrust_backward', 'N/(rad/s)^2')]
    else:
        lines.append('(give --mass-kg or --thrust-forward for M, C_D and C_T)')
    for name in ('g_forward', 'g_backward', 'drag_per_mass', 'thruster_tau'):
        low, high = document[name + '_ci95']
        if low <= 0.0 <= high:
            lines.append(f'warning: the 95 % interval of {name} spans 0: the bag does not tell '
                         'it (drive faster and both ways: uwr_closed_loop --path excitation)')
    rms = document['residual_rms']
    lines.append(f'residual RMS: x {rms["x"]:.3g} m, xdot {rms["xdot"]:.3g} m/s, Omega '
                 f'{rms["omega"]:.3g} rad/s; {document["duration"]:.4g} s, '
                 f'{document["segments"]} segments, {document["windows"]} windows')
    return '\n'.join(lines)


def build_parser() -> argparse.ArgumentParser:
    """The uwr_identify argument parser."""
    parser = argparse.ArgumentParser(
        prog=PROGRAM, formatter_class=HelpFormatter,
        description='Identify the plant from recorded loops: g_f = C_T,f/M, g_b = C_T,b/M, '
        'd = C_D/M and T_v with 95 % intervals; M, C_D, C_T with --mass-kg or '
        "--thrust-forward; --out writes the controller's params file.")
    parser.add_argument('bags', nargs='+', metavar='BAG', help='bag directories (or .mcap '
                        'files) of the same robot')
    known = parser.add_mutually_exclusive_group()
    known.add_argument('--mass-kg', type=float, help='the weighed total mass M [kg]')
    known.add_argument('--thrust-forward', type=float,
                       help='the forward thrust coefficient C_T,f [N/(rad/s)^2] from a bench '
                       'test')
    parser.add_argument('--json', action='store_true', help='print the estimates as JSON')
    parser.add_argument('--out', help='write a ROS parameters file for uwr_controller_node')
    add_settings_options(parser, IdentifySettings)
    return parser


def _check_known(name: str, value: Optional[float]) -> None:
    if value is not None and not (math.isfinite(value) and value > 0):
        raise IdentificationError(f'--{name.replace("_", "-")} must be a positive number, '
                                  f'got {value!r}')


def _write_atomically(path: str, text: str) -> None:
    folder = os.path.dirname(os.path.abspath(path))
    handle, temporary = tempfile.mkstemp(dir=folder, prefix='.uwr_identify-')
    try:
        with os.fdopen(handle, 'w') as stream:
            stream.write(text)
        os.replace(temporary, path)
    except BaseException:
        os.unlink(temporary)
        raise


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Entry point of uwr_identify."""
    args = build_parser().parse_args(argv)

    def body() -> int:
        _check_known('mass_kg', args.mass_kg)
        _check_known('thrust_forward', args.thrust_forward)
        if args.out:
            folder = os.path.dirname(os.path.abspath(args.out))
            if not os.path.isdir(folder):
                raise OSError(f'--out: folder {folder} does not exist')
            if any(os.path.abspath(args.out).startswith(os.path.abspath(bag))
                   for bag in args.bags):
                raise ValueError(f'--out {args.out}: would write into a bag')
        settings = settings_from_args(args, IdentifySettings)
        traces: List[LoopSamples] = [load_samples(bag) for bag in args.bags]
        result = identify(traces, settings)
        document = report(result, args.mass_kg, args.thrust_forward)
        text = params_text(result, document) if args.out else ''
        if args.out:
            _write_atomically(args.out, text)
        print(json.dumps(document, sort_keys=True) if args.json else _summary(document))
        return 0

    return run_cli(PROGRAM, body)


if __name__ == '__main__':
    sys.exit(main())
