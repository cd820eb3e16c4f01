"""Tracking metrics of a closed-loop run, shared by the offline experiment and bag analysis."""

import math
from typing import Sequence

__all__ = ['METRIC_KEYS', 'tracking_metrics']

METRIC_KEYS = ('rms_error_m', 'max_abs_error_m', 'control_total_variation',
               'saturated_fraction', 'steps')


def tracking_metrics(errors: Sequence[float], omega_refs: Sequence[float],
                     saturated: Sequence[bool]) -> dict:
    """Return RMS and max |e| [m], sum |dOmega_ref| [rad/s], saturated fraction and steps."""
    steps = len(errors)
    if steps == 0 or len(omega_refs) != steps or len(saturated) != steps:
        raise ValueError('errors, omega_refs and saturated must be non-empty and equally long')
    total_variation = sum(abs(b - a) for a, b in zip(omega_refs, omega_refs[1:]))
    return {
        'rms_error_m': math.sqrt(math.fsum(e * e for e in errors) / steps),
        'max_abs_error_m': max(abs(e) for e in errors),
        'control_total_variation': total_variation,
        'saturated_fraction': sum(1 for flag in saturated if flag) / steps,
        'steps': steps,
    }
