"""Identification of the plant from a recorded loop: eq. (1) over M, T_v of eq. (3), bounds.

From motion alone only ratios are identifiable. Eq. (1) divided by M is

    xddot = g u - d xdot|xdot|,   u = Omega|Omega|,   g = g_f (Omega >= 0) | g_b (Omega < 0),

with g_f = C_T,f/M, g_b = C_T,b/M, d = C_D/M; a weighed mass (or a bench-tested C_T,f) turns
them into M, C_D and both C_T. The estimator:

1. Thruster, eq. (3) held over a step (zero-order hold) is Omega_k+1 - r_k = a^n (Omega_k - r_k),
   a = exp(-h/T_v), n the step over the period h, r_k the command answering sample k
   (clamped to the motor limit): an instrumental-variable fit for a (robust to encoder
   noise; see _thruster_terms).
2. Vehicle, least squares on the integrated model: within a segment (default 1 s), velocity
   and position follow v_j = v_0 + theta . Phi_j and x_j = x_0 + v_0 tau_j + theta . Psi_j,
   where Phi, Psi are the single and double integrals of [u+, u-, -xdot|xdot|] and
   theta = [g_f, g_b, d]. u is integrated through eq. (3) from the measured Omega_k, split
   where Omega changes sign (a step where the thrust direction switches is counted on each
   side for the time it spent there). v_0, x_0 of each segment are fitted too (so a noisy
   sample never anchors a segment); position and velocity rows are weighted by the inverse of
   their own residual variance (a first pass fits each alone).
3. 95 % intervals: bootstrap over segments, its standard error corrected for few segments
   (see _interval).
4. Time-varying plants (eq. 29): g_f and g_b fitted again over short windows (0.5 s,
   overlapping by half), each where the window drove that direction; d is held (it hardly
   acts within a window: its range is the whole fit's interval). The range seen, widened by
   a margin, gives RNPC's bounds (see Identification.bounds).
"""

from dataclasses import dataclass, field
import math
from typing import Dict, List, Optional, Sequence, Tuple

import numpy as np

from uwr_msgs_json.parameters import MOTOR_SPEED_LIMIT, check_ranges, setting

__all__ = ['IdentificationError', 'LoopSamples', 'IdentifySettings', 'Estimate',
           'Identification', 'identify', 'REFERENCE_MASS_KG', 'RATIOS']

#: The mass [kg] a params file is written at when none is known (the paper's M_hat): the
#: controllers use only the ratios g = C_T/M and d = C_D/M, so any mass gives the same law.
REFERENCE_MASS_KG = 70.0
#: The identified ratios, in the order of theta.
RATIOS = ('g_forward', 'g_backward', 'drag_per_mass')
_GAUSS_NODES, _GAUSS_WEIGHTS = np.polynomial.legendre.leggauss(6)
# a step shorter than half the control period, or longer than _LATE_STEP_PERIODS of it, is
# a gap: realtime steps jitter by a few per cent, and a late tick (a stalled host) holds the
# command over several periods, which eq. (3) and the integrals take as they come (each step
# is integrated over its own length, the command held); a longer hole is a lost sample
_STEP_TOLERANCE = 0.5
_LATE_STEP_PERIODS = 5.0
_DIRECTION_SHARE = 0.02  # a thrust direction must give this share of the input integral
_DRAG_PASSES = 3  # refits with the drag over the fitted velocity
_WINDOW_PRECISION = 0.25  # a window's estimate counts when its standard error is within this


class IdentificationError(ValueError):
    """The samples cannot identify the plant; the message names what is missing."""


@dataclass(frozen=True)
class LoopSamples:
    """A recorded loop's answered samples (SI units): t [s], x [m], xdot [m/s], the motor
    speed omega [rad/s] at each sample and the command omega_ref [rad/s] answering it."""

    t: np.ndarray
    x: np.ndarray
    xdot: np.ndarray
    omega: np.ndarray
    omega_ref: np.ndarray
    source: str = ''


@dataclass(frozen=True)
class IdentifySettings:
    """How uwr_identify fits: segment and window lengths, bound margin, bootstrap."""

    segment: float = setting(2.0, 'length of a fit segment [s] (its v_0, x_0 are fitted; the '
                             'bootstrap resamples segments)', 0.05, 100.0)
    window: float = setting(0.5, 'window of the time-varying estimates [s], each fitted alone '
                            '(windows overlap by half); 0: none', 0.0, 1e4)
    # 20 %: the drag is not tracked window by window (it hardly acts within one), so its
    # bound is the whole fit's interval; with 10 % that fell 5 % short of eq. (29)'s C_D,max
    # on a 20 s excitation run (38 against 40 N s^2/m^2; the mass and C_T bounds held at 0)
    margin: float = setting(0.2, 'relative margin on the range seen, for the bounds', 0.0, 10.0)
    resamples: int = setting(1000, 'bootstrap resamples', 100, 1_000_000)
    seed: int = setting(0, 'seed of the bootstrap', 0, 2 ** 31 - 1)

    def __post_init__(self) -> None:
        """Reject a value outside its range."""
        check_ranges(self, IdentificationError)


@dataclass(frozen=True)
class Estimate:
    """A value with its 95 % interval [low, high]."""

    value: float
    ci95: Tuple[float, float]


@dataclass
class Identification:
    """What a fit found: the ratios, T_v, their intervals, the windows' ranges, the fit."""

    ratios: Dict[str, Estimate]
    thruster_tau: Estimate
    ranges: Dict[str, Tuple[float, float]]  # ratio -> (min, max) over the sliding windows
    residual_rms_x: float  # m
    residual_rms_xdot: float  # m/s
    residual_rms_omega: float  # rad/s, of the thruster fit
    period: float  # s
    samples: int
    segments: int
    windows: int
    duration: float  # s of samples used
    margin: float
    sources: List[str] = field(default_factory=list)
    pinned: Dict[str, int] = field(default_factory=dict)  # ratio -> windows that pinned it
    draws: Optional[np.ndarray] = None  # bootstrap refits of theta, one row each

    def model_mass(self, mass_kg: Optional[float] = None,
                   thrust_forward: Optional[float] = None) -> float:
        """M_hat [kg]: the weighed mass, or the one a known C_T,f gives, or the reference."""
        if mass_kg is not None:
            return mass_kg
        if thrust_forward is not None:
            return thrust_forward / self.ratios['g_forward'].value
        return REFERENCE_MASS_KG

    def absolute(self, mass_kg: Optional[float] = None,
                 thrust_forward: Optional[float] = None) -> Dict[str, Estimate]:
        """M, C_D, C_T,f, C_T,b from a known mass or a known C_T,f; {} with neither.
        The intervals are the bootstrap's, so a known C_T,f carries g_f's uncertainty into M."""
        if mass_kg is None and thrust_forward is None:
            return {}
        g_f, g_b, d = (self.draws[:, i] for i in range(3))
        mass = np.full(len(g_f), float(mass_kg)) if mass_kg is not None else thrust_forward / g_f
        values = {'mass_kg': mass, 'drag_coefficient': d * mass, 'thrust_forward': g_f * mass,
                  'thrust_backward': g_b * mass}
        theta = np.array([self.ratios[name].value for name in RATIOS])
        centre_mass = self.model_mass(mass_kg, thrust_forward)
        centres = {'mass_kg': centre_mass, 'drag_coefficient': theta[2] * centre_mass,
                   'thrust_forward': theta[0] * centre_mass,
                   'thrust_backward': theta[1] * centre_mass}
        return {name: Estimate(float(centres[name]),
                              _interval(centres[name], values[name], self.segments))
                for name in centres}

    def bounds(self, mass_kg: float) -> Dict[str, float]:
        """RNPC's bounds for a model of mass mass_kg [kg], from the range of each ratio (a
        gain's as the windows saw it, or its 95 % interval where none pinned it; the drag's
        interval), widened by the margin:

        - beta: the largest g_hat/g or g/g_hat over both directions (the condition of eq. 16
          itself, whatever the mass is; written explicitly, as sqrt(M_max/M_min) would
          assume M_hat at the range's geometric centre);
        - mass_min, mass_max: the masses that explain the g seen with C_T at its estimate;
        - the C_T ranges: every C_T that gives the g seen at a mass in that range;
        - drag_max: the largest C_D/M seen at mass_max.
        """
        widen = 1.0 + self.margin
        low, high = {}, {}
        for name in RATIOS:
            interval = self.ratios[name].ci95
            if self.pinned.get(name) and name != 'drag_per_mass':
                # the gains seen window by window (the interval of a gain few segments drove
                # can be far wider than what the windows saw)
                low[name], high[name] = self.ranges[name]
            else:  # the drag: the whole fit's interval (windows hold it)
                low[name] = min(self.ranges[name][0], interval[0])
                high[name] = max(self.ranges[name][1], interval[1])
        for name in RATIOS[:2]:
            if low[name] <= 0.0:
                raise IdentificationError(f'{name} is not bounded away from 0 (its range '
                                          f'reaches {low[name]:.3g}): drive longer, or '
                                          'both ways')
        g = {name: self.ratios[name].value for name in RATIOS[:2]}
        mass_min = mass_kg * min(g[name] / high[name] for name in g) / widen
        mass_max = mass_kg * max(g[name] / low[name] for name in g) * widen
        beta = max(max(g[name] / low[name], high[name] / g[name]) for name in g) * widen
        return {
            'beta': beta,
            'mass_min': mass_min,
            'mass_max': mass_max,
            'drag_max': max(high['drag_per_mass'], 0.0) * mass_max * widen,
            'thrust_forward_min': low['g_forward'] * mass_min,
            'thrust_forward_max': high['g_forward'] * mass_max,
            'thrust_backward_min': low['g_backward'] * mass_min,
            'thrust_backward_max': high['g_backward'] * mass_max,
        }


def _t_quantile(dof: int) -> float:
    """The 97.5 % quantile of Student's t with dof degrees of freedom (Cornish-Fisher; within
    0.3 % of the exact value from dof 3 on, exact below)."""
    exact = {1: 12.706, 2: 4.303}
    if dof in exact:
        return exact[dof]
    z = 1.959964
    return (z + (z ** 3 + z) / (4 * dof) + (5 * z ** 5 + 16 * z ** 3 + 3 * z) / (96 * dof ** 2)
            + (3 * z ** 7 + 19 * z ** 5 + 17 * z ** 3 - 15 * z) / (384 * dof ** 3))


def _interval(centre: float, draws: np.ndarray, segments: int) -> Tuple[float, float]:
    """centre -+ t(S-1) times the bootstrap's standard error over S segments (corrected by
    sqrt(S/(S-1))): percentiles of a bootstrap over ten or twenty segments cover too little
    (measured: 85-90 % for a nominal 95 %)."""
    spread = float(np.std(draws)) * math.sqrt(segments / (segments - 1)) \
        * _t_quantile(segments - 1)
    return centre - spread, centre + spread


def _check(samples: LoopSamples) -> None:
    columns = {name: np.asarray(getattr(samples, name), dtype=float)
               for name in ('t', 'x', 'xdot', 'omega', 'omega_ref')}
    if len({len(column) for column in columns.values()}) != 1:
        raise IdentificationError(f'{samples.source or "samples"}: columns of unequal length')
    for name, column in columns.items():
        if name != 'omega' and not np.all(np.isfinite(column)):
            raise IdentificationError(f'{samples.source or "samples"}: {name} has non-finite '
                                      'samples')
    if len(columns['omega']) and np.all(np.isnan(columns['omega'])):
        raise IdentificationError(f'{samples.source or "samples"}: no thruster state (Omega) '
                                  'at any sample: eq. (3) and the thrust need it')


def _period(traces: Sequence[LoopSamples]) -> float:
    steps = np.concatenate([np.diff(np.asarray(trace.t, dtype=float)) for trace in traces])
    steps = steps[steps > 0]
    if len(steps) == 0:
        raise IdentificationError('too short: fewer than two samples')
    return round(float(np.median(steps)) * 1e9) * 1e-9  # whole nanoseconds, as stamps are


@dataclass
class _Segment:
    """One segment's samples and per-step input integrals."""

    t: np.ndarray
    x: np.ndarray
    v: np.ndarray
    omega: np.ndarray
    command: np.ndarray


def _segments(traces: Sequence[LoopSamples], period: float, length: int) -> List[_Segment]:
    """Runs of whole steps (no gap, every value finite), cut into pieces of `length` steps;
    a remainder of half a piece or more is a segment of its own."""
    pieces = []
    for trace in traces:
        t, x, v = (np.asarray(getattr(trace, name), dtype=float) for name in ('t', 'x', 'xdot'))
        omega = np.asarray(trace.omega, dtype=float)
        command = np.clip(np.asarray(trace.omega_ref, dtype=float), -MOTOR_SPEED_LIMIT,
                          MOTOR_SPEED_LIMIT)
        steps = np.diff(t)
        good_step = (steps >= (1.0 - _STEP_TOLERANCE) * period) \
            & (steps <= _LATE_STEP_PERIODS * period) \
            & np.isfinite(omega[:-1]) & np.isfinite(omega[1:])
        start = 0
        for end in [*np.flatnonzero(~good_step), len(good_step)]:
            # steps start..end-1 are good: samples start..end
            first = start
            while end - first >= max(2, length // 2):
                last = min(first + length, end) if end - first - length >= length // 2 else end
                pieces.append(_Segment(t[first:last + 1], x[first:last + 1], v[first:last + 1],
                                       omega[first:last + 1], command[first:last + 1]))
                first = last
            start = end + 1
    return pieces


def _thruster_terms(segment: _Segment, period: float) -> Tuple[np.ndarray, ...]:
    """Eq. (3) over the segment's steps: (z, e0, e1, n) with e0 = Omega_k - r_k,
    e1 = Omega_k+1 - r_k (so e1 = a^n e0, n = step / period) and the instrument
    z = Omega_k-1 - r_k: it carries the encoder noise of another sample than e0 and e1, where
    regressing e1 on e0 itself would shrink a by e0's own noise."""
    e0 = segment.omega[1:-1] - segment.command[1:-1]
    e1 = segment.omega[2:] - segment.command[1:-1]
    z = segment.omega[:-2] - segment.command[1:-1]
    return z, e0, e1, np.diff(segment.t)[1:] / period


def _decay_moment(terms, a: float) -> Tuple[float, float]:
    """The instrumental-variable moment sum z (e1 - a^n e0) and its derivative in a."""
    z, e0, e1, n = terms
    power = a ** n
    with np.errstate(divide='ignore', invalid='ignore'):
        slope = np.where(a > 0, n * power / a, 0.0)
    return float(z @ (e1 - power * e0)), float(-(z * e0) @ slope)


def _decay(terms) -> float:
    """a = exp(-period/T_v) of eq. (3), the root of the moment in [0, 1) (bisection: the
    moment falls with a); 0 for an ideal servo."""
    low, high = 0.0, 1.0 - 1e-12
    if _decay_moment(terms, low)[0] <= 0.0:
        return 0.0
    if _decay_moment(terms, high)[0] >= 0.0:
        return high
    for _ in range(60):
        middle = 0.5 * (low + high)
        if _decay_moment(terms, middle)[0] > 0.0:
            low = middle
        else:
            high = middle
    return 0.5 * (low + high)


def _tau(a, period: float):
    a = np.asarray(a, dtype=float)
    with np.errstate(divide='ignore'):
        return np.where(a > 0, -period / np.log(np.where(a > 0, a, 0.5)), 0.0)


def _input_integrals(segment: _Segment, a: float, period: float) -> Tuple[np.ndarray, ...]:
    """Per step: (int u+, int u-) and their first moments int (h - tau) u dtau, with Omega
    following eq. (3) from the measured Omega_k; split where Omega changes sign."""
    h = np.diff(segment.t)
    r = segment.command[:-1]
    e0 = segment.omega[:-1] - r
    crossing = np.full(len(h), np.inf)
    if a > 0:
        with np.errstate(divide='ignore', invalid='ignore'):
            level = -r / e0
            inside = (level > 0) & (level < 1) & (e0 != 0)
            crossing[inside] = period * np.log(level[inside]) / np.log(a)
    split = np.minimum(crossing, h)
    totals = np.zeros((4, len(h)))  # U+, U-, M+, M-
    for low, high in ((np.zeros(len(h)), split), (split, h)):
        width = high - low
        tau = low[:, None] + (width[:, None] / 2) * (_GAUSS_NODES[None, :] + 1.0)
        omega = r[:, None] + e0[:, None] * (a ** (tau / period) if a > 0 else (tau <= 0))
        u = omega * np.abs(omega)
        weights = (width[:, None] / 2) * _GAUSS_WEIGHTS[None, :]
        area = (weights * u).sum(axis=1)
        moment = (weights * u * (h[:, None] - tau)).sum(axis=1)
        forward = u.sum(axis=1) >= 0
        totals[0] += np.where(forward, area, 0.0)
        totals[1] += np.where(forward, 0.0, area)
        totals[2] += np.where(forward, moment, 0.0)
        totals[3] += np.where(forward, 0.0, moment)
    return tuple(totals)


def _rows(segment: _Segment, inputs, velocity: np.ndarray):
    """The segment's velocity and position regressors: (Phi, Psi, tau) per sample, the drag
    integrated over the given velocity (measured, or the fit's own: see identify)."""
    u_forward, u_backward, m_forward, m_backward = inputs
    h = np.diff(segment.t)
    q = velocity * np.abs(velocity)
    drag = h * (q[:-1] + q[1:]) / 2.0
    drag_moment = h * h * (2.0 * q[:-1] + q[1:]) / 6.0
    phi = np.stack([u_forward, u_backward, -drag], axis=1)  # per step
    psi = np.stack([m_forward, m_backward, -drag_moment], axis=1)
    tau = segment.t - segment.t[0]
    zero = np.zeros((1, 3))
    cumulative_phi = np.vstack([zero, np.cumsum(phi, axis=0)])
    # Psi_j = sum_{k<j} psi_k + (t_j - t_k+1) phi_k
    end_times = tau[1:, None]
    cumulative_psi = np.vstack([zero, np.cumsum(psi - end_times * phi, axis=0)]) \
        + tau[:, None] * cumulative_phi
    return cumulative_phi, cumulative_psi, tau


def _local_design(tau: np.ndarray, weight_v: float, weight_x: float) -> np.ndarray:
    """The columns of a segment's own v_0 and x_0: velocity rows (v_0 only), then position
    rows (v_0 tau + x_0), each channel weighted and left out at weight 0."""
    ones, zeros = np.ones(len(tau)), np.zeros(len(tau))
    blocks = [block * weight for block, weight in ((np.stack([ones, zeros], axis=1), weight_v),
                                                  (np.stack([tau, ones], axis=1), weight_x))
              if weight]
    return np.vstack(blocks)


def _normal_equations(segment_rows, segment: _Segment, weight_v: float, weight_x: float):
    """The segment's normal equations for theta, with its v_0 and x_0 eliminated: (A, b, c)
    such that the weighted residual sum of squares is c - 2 b.theta + theta.A.theta at the
    best v_0, x_0 for each theta."""
    phi, psi, tau = segment_rows
    rows = []
    targets = []
    if weight_v:
        rows.append(phi * weight_v)
        targets.append(segment.v * weight_v)
    if weight_x:
        rows.append(psi * weight_x)
        targets.append(segment.x * weight_x)
    design = np.hstack([np.vstack(rows), _local_design(tau, weight_v, weight_x)])
    target = np.concatenate(targets)
    local = design[:, 3:]
    local = local[:, np.any(local != 0.0, axis=0)]  # velocity rows alone: no x_0 column
    # project out the segment's own v_0 (and x_0)
    q, _ = np.linalg.qr(local)
    design_theta = design[:, :3] - q @ (q.T @ design[:, :3])
    target_theta = target - q @ (q.T @ target)
    return design_theta.T @ design_theta, design_theta.T @ target_theta, \
        float(target_theta @ target_theta)


def _fitted_velocity(segment_rows, segment: _Segment, theta: np.ndarray, weight_v: float,
                     weight_x: float) -> np.ndarray:
    """The velocity the fit gives the segment: v_0 + theta . Phi_j, with the segment's best
    v_0, x_0 for theta (noise averaged over the whole segment)."""
    phi, psi, tau = segment_rows
    rest = np.concatenate([(segment.v - phi @ theta) * weight_v,
                           (segment.x - psi @ theta) * weight_x])
    v0 = np.linalg.lstsq(_local_design(tau, weight_v, weight_x), rest, rcond=None)[0][0]
    return v0 + phi @ theta


def _solve(a_matrix: np.ndarray, b_vector: np.ndarray, fixed: Dict[int, float] = None):
    """theta from normal equations, the indices in fixed held at their values."""
    fixed = fixed or {}
    free = [i for i in range(3) if i not in fixed]
    theta = np.zeros(3)
    for i, value in fixed.items():
        theta[i] = value
    if free:
        rhs = b_vector[free] - a_matrix[np.ix_(free, list(fixed))] @ theta[list(fixed)] \
            if fixed else b_vector[free]
        theta[free] = np.linalg.solve(a_matrix[np.ix_(free, free)], rhs)
    return theta


def _fit(rows, segments, weight_v: float, weight_x: float):
    """theta and the per-segment normal equations at the given channel weights."""
    blocks = [_normal_equations(r, s, weight_v, weight_x) for r, s in zip(rows, segments)]
    a_blocks = np.array([block[0] for block in blocks])
    b_blocks = np.array([block[1] for block in blocks])
    c_blocks = np.array([block[2] for block in blocks])
    try:
        theta = _solve(a_blocks.sum(axis=0), b_blocks.sum(axis=0))
    except np.linalg.LinAlgError:
        raise IdentificationError('the samples cannot tell g_f, g_b and d apart (a singular '
                                  'fit): drive both ways over a range of speeds (--path '
                                  'excitation)') from None
    return theta, a_blocks, b_blocks, c_blocks


def _residual_rms(theta, a_blocks, b_blocks, c_blocks, count: int, free: int) -> float:
    total = c_blocks.sum() - 2.0 * theta @ b_blocks.sum(axis=0) \
        + theta @ a_blocks.sum(axis=0) @ theta
    return math.sqrt(max(total, 0.0) / max(count - free, 1))


def _check_excitation(rows) -> None:
    """Refuse samples that cannot tell the three ratios apart, naming what is missing."""
    u_forward = sum(float(r[0][-1, 0]) for r in rows)
    u_backward = -sum(float(r[0][-1, 1]) for r in rows)
    total = u_forward + u_backward
    if total <= 0.0:
        raise IdentificationError('the thruster never turned (Omega = 0 throughout): nothing '
                                  'to identify')
    for name, share in (('forward (Omega > 0)', u_forward / total),
                        ('backward (Omega < 0)', u_backward / total)):
        if share < _DIRECTION_SHARE:
            raise IdentificationError(
                f'the thrust was never {name} for long: {100 * share:.2g} % of the input, '
                f'{100 * _DIRECTION_SHARE:g} % needed; drive both ways (uwr_closed_loop --path '
                'excitation)')
    speed = max(float(np.max(np.abs(r[0][:, 2]))) for r in rows)
    if speed == 0.0:
        raise IdentificationError('the vehicle never moved: no drag to identify')


def identify(traces: Sequence[LoopSamples],
             settings: IdentifySettings = IdentifySettings()) -> Identification:
    """Fit g_f, g_b, d and T_v to recorded loops; IdentificationError naming what is missing."""
    if not traces:
        raise IdentificationError('no samples')
    for trace in traces:
        _check(trace)
    period = _period(traces)
    length = max(2, round(settings.segment / period))
    segments = _segments(traces, period, length)
    steps = sum(len(s.t) - 1 for s in segments)
    needed = 3 * length
    if len(segments) < 3 or steps < needed:
        raise IdentificationError(
            f'too short: {steps * period:.3g} s of whole steps with thruster state, '
            f'identification needs {needed * period:.3g} s (3 segments of {settings.segment:g} '
            's)')
    thruster = [_thruster_terms(s, period) for s in segments]
    a = _decay(tuple(np.concatenate(column) for column in zip(*thruster)))
    omega_residual = np.concatenate([e1 - a ** n * e0 for _, e0, e1, n in thruster])
    omega_rms = float(np.sqrt(np.mean(omega_residual ** 2)))
    # per segment: the moment and its slope at a, for the bootstrap's one Newton step each
    moments = np.array([_decay_moment(terms, a) for terms in thruster])
    inputs = [_input_integrals(s, a, period) for s in segments]
    rows = [_rows(s, i, s.v) for s, i in zip(segments, inputs)]
    count = sum(len(s.t) for s in segments)
    _check_excitation(rows)
    # first pass: each channel alone, for its residual scale
    theta_v, *blocks_v = _fit(rows, segments, 1.0, 0.0)
    rms_v = _residual_rms(theta_v, *blocks_v, count, 3 + len(segments))
    theta_x, *blocks_x = _fit(rows, segments, 0.0, 1.0)
    rms_x = _residual_rms(theta_x, *blocks_x, count, 3 + 2 * len(segments))
    floor = 1e-12
    weight_v, weight_x = 1.0 / max(rms_v, floor), 1.0 / max(rms_x, floor)
    theta, a_blocks, b_blocks, _ = _fit(rows, segments, weight_v, weight_x)
    # the drag of a noisy velocity is biased (its noise is the target's): integrate it over
    # the fit's own velocity instead, until that settles
    for _ in range(_DRAG_PASSES):
        rows = [_rows(s, i, _fitted_velocity(r, s, theta, weight_v, weight_x))
                for s, i, r in zip(segments, inputs, rows)]
        theta, a_blocks, b_blocks, _ = _fit(rows, segments, weight_v, weight_x)
    residual_x = _residual_rms(theta, *_fit(rows, segments, 0.0, 1.0)[1:], count,
                               3 + 2 * len(segments))
    residual_v = _residual_rms(theta, *_fit(rows, segments, 1.0, 0.0)[1:], count,
                               3 + len(segments))
    # bootstrap over segments
    generator = np.random.default_rng(settings.seed)
    picks = generator.multinomial(len(segments), np.full(len(segments), 1.0 / len(segments)),
                                  size=settings.resamples).astype(float)
    a_draws = np.einsum('bs,sij->bij', picks, a_blocks)
    b_draws = picks @ b_blocks
    solvable = np.abs(np.linalg.det(a_draws)) > 1e-9 * abs(np.linalg.det(a_blocks.sum(axis=0)))
    draws = np.linalg.solve(a_draws[solvable], b_draws[solvable][..., None])[..., 0]
    with np.errstate(divide='ignore', invalid='ignore'):
        a_draws = a - (picks @ moments[:, 0]) / (picks @ moments[:, 1])
    tau_draws = _tau(np.clip(np.nan_to_num(a_draws, nan=a), 0.0, 1.0 - 1e-12), period)
    ratios = {name: Estimate(float(theta[i]), _interval(theta[i], draws[:, i], len(segments)))
              for i, name in enumerate(RATIOS)}
    tau = float(_tau(a, period))
    ranges, windows, pinned = _window_ranges(traces, a, period, theta, weight_v, weight_x,
                                             settings)
    return Identification(
        ratios=ratios, thruster_tau=Estimate(tau, _interval(tau, tau_draws, len(segments))),
        ranges=ranges, residual_rms_x=residual_x, residual_rms_xdot=residual_v,
        residual_rms_omega=omega_rms, period=period, samples=count, segments=len(segments),
        windows=windows, duration=steps * period, margin=settings.margin,
        sources=[trace.source for trace in traces], draws=draws, pinned=pinned)


def _window_estimate(block, rows: int, theta: np.ndarray, unexcited: Sequence[int]):
    """A window's estimate of the ratios it pins down (a standard error, from the window's
    own residuals, at most _WINDOW_PRECISION of the whole fit's value), the others (and the
    thrust directions it hardly used) held at that value: (estimate, pinned indices), or
    (None, ()) if it pins down none."""
    a_window, b_window, c_window = block
    fixed: Dict[int, float] = {i: float(theta[i]) for i in unexcited}
    while len(fixed) < 3:
        free = [i for i in range(3) if i not in fixed]
        try:
            estimate = _solve(a_window, b_window, fixed)
            covariance = np.linalg.inv(a_window[np.ix_(free, free)])
        except np.linalg.LinAlgError:
            return None, ()
        scatter = max(c_window - 2.0 * estimate @ b_window
                      + estimate @ a_window @ estimate, 0.0) / max(rows - len(free), 1)
        errors = np.sqrt(np.maximum(np.diagonal(covariance), 0.0) * scatter)
        relative = errors / np.maximum(np.abs(theta[free]), 1e-300)
        worst = int(np.argmax(relative))
        if relative[worst] <= _WINDOW_PRECISION:
            return estimate, tuple(free)
        fixed[free[worst]] = float(theta[free[worst]])
    return None, ()


def _window_ranges(traces: Sequence[LoopSamples], a: float, period: float, theta: np.ndarray,
                   weight_v: float, weight_x: float, settings: IdentifySettings):
    """(min, max) of each ratio over windows fitted alone (window long, overlapping by half,
    never across a gap); a ratio a window does not pin down (see _window_estimate) is held
    at the whole fit's value there and left out of its range."""
    ranges = {name: [float(theta[i]), float(theta[i])] for i, name in enumerate(RATIOS)}
    pinned = {name: 0 for name in RATIOS}
    length = round(settings.window / period)
    if settings.window <= 0 or length < 4:
        return {name: tuple(pair) for name, pair in ranges.items()}, 0, pinned
    shifted = [LoopSamples(*(np.asarray(getattr(trace, name))[length // 2:]
                             for name in ('t', 'x', 'xdot', 'omega', 'omega_ref')))
               for trace in traces]
    windows = [w for w in _segments(traces, period, length) + _segments(shifted, period, length)
               if len(w.t) - 1 >= length // 2]
    if not windows:
        return {name: tuple(pair) for name, pair in ranges.items()}, 0, pinned
    blocks, used_input = [], []
    for window in windows:
        inputs = _input_integrals(window, a, period)
        rows = _rows(window, inputs, window.v)
        rows = _rows(window, inputs, _fitted_velocity(rows, window, theta, weight_v, weight_x))
        blocks.append((_normal_equations(rows, window, weight_v, weight_x),
                       2 * len(window.t) - 2))
        used_input.append((inputs[0].sum(), -inputs[1].sum()))
    # a direction counts in a window that drove it at least half as much as the average
    # window that drove it at all; the drag hardly acts within a window: held at the whole
    # fit's value (its range is the whole fit's interval)
    used_input = np.array(used_input)
    typical = [np.mean(column[column > 0]) if np.any(column > 0) else np.inf
               for column in used_input.T]
    used = 0
    for (block, rows), driven in zip(blocks, used_input):
        unexcited = [i for i in range(2) if driven[i] < 0.5 * typical[i]] + [2]
        estimate, held_free = _window_estimate(block, rows, theta, unexcited)
        if estimate is None:
            continue
        used += 1
        for i in held_free:
            name = RATIOS[i]
            pinned[name] += 1
            ranges[name][0] = min(ranges[name][0], float(estimate[i]))
            ranges[name][1] = max(ranges[name][1], float(estimate[i]))
    return {name: tuple(pair) for name, pair in ranges.items()}, used, pinned
