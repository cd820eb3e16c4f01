"""Plots of closed-loop runs: position tracking, tracking error and control input."""

from typing import Sequence, Tuple

from uwr_msgs_json.dependencies import pyplot

__all__ = ['plot_runs', 'plot_sweep']


def plot_runs(runs: Sequence[Tuple[str, dict]], path: str, title: str) -> str:
    """Write a 3-panel PNG of (label, trace) runs to path and return path."""
    plt = pyplot()
    figure, (top, middle, bottom) = plt.subplots(3, 1, figsize=(8, 9), sharex=True)
    first = runs[0][1]
    top.plot(first['t'], first['x_d'], 'k--', linewidth=1.2, label='reference $x_d$')
    for label, trace in runs:
        top.plot(trace['t'], trace['x'], linewidth=1.0, label=label)
        error = [x - x_d for x, x_d in zip(trace['x'], trace['x_d'])]
        middle.plot(trace['t'], [1000.0 * value for value in error], linewidth=1.0,
                    label=label)
        bottom.plot(trace['t'], trace['omega_ref'], linewidth=0.8, label=label)
    top.set_ylabel('position x [m]')
    middle.set_ylabel('tracking error e [mm]')
    bottom.set_ylabel(r'command $\Omega_{ref}$ [rad/s]')
    bottom.set_xlabel('time t [s]')
    for axes in (top, middle, bottom):
        axes.grid(True, alpha=0.3)
        axes.legend(loc='upper right', fontsize=8)
    top.set_title(title)
    figure.tight_layout()
    figure.savefig(path, dpi=110)
    plt.close(figure)
    return path


def plot_sweep(s_lims: Sequence[float], series: dict, path: str) -> str:
    """Write RMS error and control total variation against s_lim, one line per variant."""
    plt = pyplot()
    figure, (left, right) = plt.subplots(1, 2, figsize=(10, 4))
    for label, (rms, variation) in series.items():
        left.loglog(s_lims, [1000.0 * value for value in rms], 'o-', label=label)
        right.loglog(s_lims, variation, 'o-', label=label)
    left.set_xlabel('$s_{lim}$')
    left.set_ylabel('RMS tracking error [mm]')
    right.set_xlabel('$s_{lim}$')
    right.set_ylabel(r'control total variation $\Sigma|\Delta\Omega_{ref}|$ [rad/s]')
    for axes in (left, right):
        axes.invert_xaxis()
        axes.grid(True, which='both', alpha=0.3)
        axes.legend(fontsize=8)
    figure.suptitle('RNPC under eq. (29): shrinking the boundary layer $s_{lim}$')
    figure.tight_layout()
    figure.savefig(path, dpi=110)
    plt.close(figure)
    return path
