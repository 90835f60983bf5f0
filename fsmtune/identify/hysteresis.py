"""Hysteresis identification from an input/output log (``fsmtune hysteresis``,
docs/cli.md#hysteresis; definitions in docs/model.md#hysteresis-identification).

Three steps, each usable alone:

:func:`analyze_loops`
    splits the log into excitation cycles at the input's turning points, groups consecutive
    cycles of equal amplitude into blocks, and measures the last full cycle of each block:
    ``width_pct`` (largest vertical gap between the ascending and descending branches at equal
    input, in % of that loop's output peak-to-peak), ``area`` (∮ y du, input·output units) and
    the input ``amplitude``. Both are measured on *smoothed branches* (local quadratic regression
    of output on input along each branch), so output noise does not inflate the width.
:func:`fit_bouc_wen`
    Bouc–Wen (docs/model.md#bouc-wen) fitted as ``y = offset + d_p·u − h``: the linear pair
    ``(d_p, offset)`` is solved exactly for each shape ``(alpha, beta, gamma, n)`` (variable
    projection); the shape comes from a global grid start and a bounded trust-region refinement.
:func:`fit_prandtl_ishlinskii`
    ``y = offset + Σ w_i·F_{r_i}[u]`` with equally spaced thresholds and non-negative weights
    (NNLS); its exact inverse is :meth:`PrandtlIshlinskii.inverse`.

:func:`identify_hysteresis` runs all three and returns a frozen :class:`HysteresisFit`
(``to_dict()`` is ``hysteresis.json``); :func:`load_hysteresis` gives the model object the
closed-loop simulator puts in front of the linear plant (protocol in
:mod:`fsmtune.identify.hysteresis_models`), normalised to unit mean slope.

``fit_nrmse_pct`` = 100 · rms(y − ŷ) / (max y − min y), over the whole log.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

from .._io import header, read_json
from ..errors import AcceptanceError, InputError
from .hysteresis_models import BoucWen, PrandtlIshlinskii, bw_z_batch, mean_slope, play

__all__ = ["LoopMetrics", "HysteresisFit", "BoucWenFit", "PrandtlIshlinskiiFit",
           "analyze_loops", "fit_bouc_wen",
           "fit_prandtl_ishlinskii", "identify_hysteresis", "load_hysteresis",
           "read_hysteresis_fit", "turning_points", "branch_width", "SCHEMA", "MODELS",
           "MAX_ACCEPTED_NRMSE_PCT"]

SCHEMA = "fsmtune.hysteresis/1"
MODELS = ("bouc-wen", "pi")
#: acceptance test: the model marked for the simulator must fit the log to this NRMSE (%).
MAX_ACCEPTED_NRMSE_PCT = 10.0
#: relative tolerance on the amplitude (and centre) for two cycles to be in the same block.
BLOCK_RTOL = 0.05
#: a cycle counts (is closed) when its two minima differ by at most this fraction of its range;
#: the cycle that straddles an amplitude change does not.
CLOSURE_RTOL = 0.10
#: a reversal counts when the input comes back by this fraction of its peak-to-peak.
REVERSAL_FRACTION = 0.02
#: kernel half-width of the branch smoother, as a fraction of the loop's input range.
SMOOTH_BANDWIDTH = 0.1


# ---------------------------------------------------------------------------------------------
# loop analysis
# ---------------------------------------------------------------------------------------------

def turning_points(u, fraction: float = REVERSAL_FRACTION) -> np.ndarray:
    """Indices of the reversals (alternating maxima and minima) of the input samples ``u``.

    A running extreme becomes a turning point once the input has come back from it by more than
    ``fraction·ptp(u)`` (``fraction`` default :data:`REVERSAL_FRACTION`); small wiggles (noise
    in a measured input) are ignored. The first sample and the last running extreme are
    included.
    """
    u = np.asarray(u, dtype=float)
    thr = fraction * float(np.ptp(u))
    tps = []
    i_ext = 0
    direction = 0  # +1 rising, -1 falling, 0 unknown
    for k in range(1, u.size):
        if direction >= 0 and u[k] > u[i_ext] or direction <= 0 and u[k] < u[i_ext]:
            if direction == 0 and abs(u[k] - u[0]) > thr:
                direction = 1 if u[k] > u[0] else -1
            i_ext = k
            continue
        if abs(u[k] - u[i_ext]) > thr:
            if direction != 0:
                tps.append(i_ext)
            direction = -1 if u[k] < u[i_ext] else 1
            i_ext = k
    # The ends count as reversals too (a log that starts or stops at an extreme holds a full
    # cycle there); a cycle cut short at an end is rejected later by the closure test.
    if tps and tps[0] != 0:
        tps.insert(0, 0)
    if tps and i_ext != tps[-1]:
        tps.append(i_ext)
    return np.asarray(tps, dtype=int)


def _smooth_branch(u, y, grid, bandwidth):
    """Local quadratic regression of ``y`` on ``u`` (Gaussian kernel) evaluated at ``grid``."""
    d = (u[None, :] - grid[:, None]) / bandwidth
    w = np.exp(-0.5 * d * d)
    x = u[None, :] - grid[:, None]
    s0, s1, s2 = w.sum(1), (w * x).sum(1), (w * x * x).sum(1)
    s3, s4 = (w * x ** 3).sum(1), (w * x ** 4).sum(1)
    t0, t1, t2 = (w * y).sum(1), (w * x * y).sum(1), (w * x * x * y).sum(1)
    M = np.stack([np.stack([s0, s1, s2], -1), np.stack([s1, s2, s3], -1),
                  np.stack([s2, s3, s4], -1)], -2)
    rhs = np.stack([t0, t1, t2], -1)
    return np.linalg.solve(M + 1e-12 * np.eye(3) * s0[:, None, None], rhs[..., None])[:, 0, 0]


def branch_width(u_up, y_up, u_down, y_down, bandwidth: float | None = None,
                 n_grid: int = 201):
    """Width and area of one loop from its ascending and descending branches.

    Parameters
    ----------
    u_up : array
        Input samples of the ascending branch (input rising).
    y_up : array
        Output samples of the ascending branch.
    u_down : array
        Input samples of the descending branch.
    y_down : array
        Output samples of the descending branch.
    bandwidth : float, optional
        Smoother half-width as a fraction of the loop's input range (default
        ``SMOOTH_BANDWIDTH``).
    n_grid : int
        Number of equally spaced inputs at which the branches are compared.

    Returns
    -------
    width_pct : float
        Largest gap between the branches at equal input, % of the smoothed loop's output p-p.
    area : float
        ∫ (y_down − y_up) du, absolute value (input·output units).
    output_pp : float
        Output peak-to-peak of the smoothed loop.
    grid, y_up_s, y_down_s : numpy.ndarray
        The common inputs and the smoothed branches there (for plots).
    """
    bandwidth = SMOOTH_BANDWIDTH if bandwidth is None else bandwidth
    lo = max(np.min(u_up), np.min(u_down))
    hi = min(np.max(u_up), np.max(u_down))
    h = bandwidth * (hi - lo)
    grid = np.linspace(lo, hi, n_grid)
    ya = _smooth_branch(np.asarray(u_up, float), np.asarray(y_up, float), grid, h)
    yd = _smooth_branch(np.asarray(u_down, float), np.asarray(y_down, float), grid, h)
    gap = yd - ya
    area_signed = float(np.trapezoid(gap, grid))
    sign = 1.0 if area_signed >= 0 else -1.0
    pp = float(max(ya.max(), yd.max()) - min(ya.min(), yd.min()))
    width = float(np.max(sign * gap)) / pp * 100.0 if pp > 0 else 0.0
    return max(width, 0.0), abs(area_signed), pp, grid, ya, yd


@dataclass(frozen=True)
class LoopMetrics:
    """Metrics of one excitation amplitude, measured on its last full cycle.

    Attributes
    ----------
    amplitude : float
        Input amplitude (half peak-to-peak) of the measured cycle, input units.
    width_pct : float
        Largest vertical branch gap at equal input, % of the loop's output peak-to-peak.
    area : float
        Loop area ∮ y du (input·output units, e.g. V·µm).
    center : float
        Input mid-point of the cycle.
    output_pp : float
        Output peak-to-peak of the (smoothed) loop, output units.
    n_cycles : int
        Full cycles found at this amplitude.
    t_start_s, t_end_s : float
        Time span of the measured cycle (minimum → maximum → minimum of the input).
    """

    amplitude: float
    width_pct: float
    area: float
    center: float
    output_pp: float
    n_cycles: int
    t_start_s: float
    t_end_s: float

    def to_dict(self) -> dict:
        return {k: getattr(self, k) for k in self.__dataclass_fields__}

    @classmethod
    def from_dict(cls, d) -> "LoopMetrics":
        return cls(**{k: (int(d[k]) if k == "n_cycles" else float(d[k]))
                      for k in cls.__dataclass_fields__})


def _cycles(u):
    """Full cycles as (i_min, i_max, i_min_next) index triples."""
    tp = turning_points(u)
    out = []
    for a, b, c in zip(tp, tp[1:], tp[2:]):
        if u[a] < u[b] > u[c]:
            out.append((int(a), int(b), int(c)))
    return out


def analyze_loops(t, u, y, path=None):
    """Split a log into cycles and amplitude blocks; measure each block's last full cycle.

    Parameters
    ----------
    t : array
        Sample instants (s).
    u : array
        Input samples (input units).
    y : array
        Output samples (output units).
    path : optional
        File name for error messages.

    A cycle is minimum → maximum → minimum of the input (turning points with a 2 % dead band),
    kept when its two minima agree within ``CLOSURE_RTOL`` of its range; consecutive kept cycles
    whose amplitude and centre agree within ``BLOCK_RTOL`` of the amplitude form a block. When
    any block has two or more cycles, single-cycle blocks (amplitude transitions) are dropped.

    Returns
    -------
    loops : list of LoopMetrics
        One per block of equal amplitude, in the order they occur in the log.
    cycles : list of (int, int, int)
        The measured cycle of each block as sample indices (min, max, next min), for plots.

    Raises
    ------
    InputError
        No full cycle (minimum → maximum → minimum) of the input in the log.
    """
    t, u, y = (np.asarray(a, dtype=float) for a in (t, u, y))
    cyc = _cycles(u)
    if not cyc:
        raise InputError(path, "no full cycle of the excitation (input minimum -> maximum -> "
                               "minimum) found; a hysteresis log needs at least one period")
    blocks = []
    closed = [(a, b, c) for a, b, c in cyc
              if abs(u[a] - u[c]) <= CLOSURE_RTOL * (u[b] - min(u[a], u[c]))]
    if not closed:
        raise InputError(path, "no closed cycle of the excitation (the input's minima before "
                               f"and after a maximum differ by more than {CLOSURE_RTOL:.0%} "
                               "of the cycle's range in every cycle)")
    for a, b, c in closed:
        amp = 0.5 * (u[b] - 0.5 * (u[a] + u[c]))
        centre = 0.5 * (u[b] + 0.5 * (u[a] + u[c]))
        if blocks:
            amp0, c0, members = blocks[-1]
            if abs(amp - amp0) <= BLOCK_RTOL * amp0 and abs(centre - c0) <= BLOCK_RTOL * amp0:
                members.append((a, b, c, amp, centre))
                continue
        blocks.append((amp, centre, [(a, b, c, amp, centre)]))
    # A single cycle between steady blocks is the transition of an amplitude change, not an
    # excitation level: when some amplitude was held for two cycles or more, drop such
    # singletons. (A sweep, where every cycle differs, keeps them all.)
    if any(len(m) >= 2 for _, _, m in blocks):
        blocks = [b for b in blocks if len(b[2]) >= 2]
    loops, measured = [], []
    for _, _, members in blocks:
        a, b, c, amp, centre = members[-1]
        width, area, pp, *_ = branch_width(u[a:b + 1], y[a:b + 1], u[b:c + 1], y[b:c + 1])
        loops.append(LoopMetrics(float(amp), width, area, float(centre), pp, len(members),
                                 float(t[a]), float(t[c])))
        measured.append((a, b, c))
    return loops, measured


# ---------------------------------------------------------------------------------------------
# fits
# ---------------------------------------------------------------------------------------------

def _nrmse_pct(y, yhat) -> float:
    return float(np.sqrt(np.mean((y - yhat) ** 2)) / np.ptp(y) * 100.0)


#: Bouc–Wen shape in fit coordinates: alpha, log10(z_max / R), rho = gamma/beta, n.
_BW_LB = np.array([0.01, -1.3, -0.9, 1.0])
_BW_UB = np.array([0.99, 1.0, 1.0, 4.0])
#: RK4 step of the fit, relative to z_max/n (see ``BoucWen.max_step``).
_STEP_FRACTION = 0.5
#: the fit keeps a sample each time the input has travelled this fraction of R (plus every
#: extremum): lossless for a rate-independent model, it only thins where the log is dense.
_RESAMPLE_FRACTION = 0.03


def _bw_shape(theta, R):
    """Fit coordinates -> z-form (alpha, B, G, n). ``z_max = (alpha/(B+G))^(1/n)`` is the
    level where the internal variable saturates; parametrising by it keeps the search scaled
    to the input range ``R`` whatever the units."""
    theta = np.atleast_2d(theta)
    alpha, lz, rho, n = theta.T
    zmax = R * 10.0 ** lz
    B = alpha / (zmax ** n * (1.0 + rho))
    return alpha, B, rho * B, n


def _bw_project(u, y, Z):
    """For each column of Z (z trajectories): the LS pair (d_p, offset) and the residuals.
    Non-finite trajectories get a huge residual."""
    X = u[:, None] - Z                        # y ≈ offset + d_p·(u − z)
    Xc = X - X.mean(0)
    yc = y - y.mean()
    d_p = (Xc * yc[:, None]).sum(0) / np.maximum((Xc * Xc).sum(0), 1e-300)
    off = y.mean() - d_p * X.mean(0)
    res = y[:, None] - off - d_p * X
    bad = ~np.all(np.isfinite(res), axis=0)
    if bad.any():
        res[:, bad] = 1e6 * (np.ptp(y) + 1.0)
    return d_p, off, res


def _resample_path(u, step):
    """Indices keeping the input's path: every local extremum, the ends, and a sample each
    time the travelled input ``Σ|du|`` grows by ``step``. The Bouc–Wen model is
    rate-independent, so dropping the samples in between changes only the RK4 step sizes."""
    du = np.diff(u)
    s = np.r_[0.0, np.cumsum(np.abs(du))]
    marks = np.flatnonzero(np.diff(np.floor(s / step)) > 0) + 1
    sg = np.sign(du)
    ext = np.flatnonzero(sg[1:] * sg[:-1] < 0) + 1
    return np.unique(np.r_[0, marks, ext, u.size - 1])


@dataclass(frozen=True)
class BoucWenFit:
    """Result of :func:`fit_bouc_wen`: ``y ≈ offset + model.simulate(u)``.

    ``nrmse_pct`` (% of the output p-p) and ``rmse`` (output units) over every sample;
    ``nfev``: residual evaluations of the local refinement."""

    model: BoucWen
    offset: float
    nrmse_pct: float
    rmse: float
    nfev: int


def fit_bouc_wen(u, y) -> BoucWenFit:
    """Fit ``y = offset + d_p·u − h`` with the rate-independent Bouc–Wen ``h``
    (docs/model.md#bouc-wen).

    Global start: a grid of 9·5·4·3 shapes (alpha, z_max, gamma/beta, n), each with its optimal
    ``(d_p, offset)``; then ``scipy.optimize.least_squares`` (trust-region reflective) within
    the admissible bounds ``0.01 ≤ alpha ≤ 0.99``, ``beta > 0``, ``−0.9·beta ≤ gamma ≤ beta``,
    ``1 ≤ n ≤ 4``, ``z_max ∈ [0.05, 10]·R`` (R = half the input range). The optimisation runs
    on the samples kept by a path resampling every ``0.03·R`` of input travel (plus every
    extremum); the reported errors use every sample.

    Parameters
    ----------
    u : array
        Input samples (input units); ``h = 0`` at ``u[0]``.
    y : array
        Output samples (output units).

    Returns
    -------
    BoucWenFit
    """
    from scipy.optimize import least_squares

    u = np.asarray(u, dtype=float)
    y = np.asarray(y, dtype=float)
    R = 0.5 * float(np.ptp(u))
    idx = _resample_path(u, _RESAMPLE_FRACTION * R)
    uf, yf = u[idx], y[idx]

    def sims(thetas, uu):
        thetas = np.atleast_2d(thetas)
        a, B, G, n = _bw_shape(thetas, R)
        step = _STEP_FRACTION * R * 10.0 ** np.min(thetas[:, 1]) / np.max(n)
        with np.errstate(all="ignore"):
            return bw_z_batch(uu, a, B, G, n, substeps=1, max_step=step)

    lz_grid = np.linspace(-1.2, 0.6, 5)
    best = (np.inf, None)
    for lz in lz_grid:  # one batch per z_max: each gets the step it needs
        grid = np.array(np.meshgrid(np.linspace(0.1, 0.9, 9), [lz], [-0.5, 0.0, 0.5, 1.0],
                                    [1.0, 1.5, 2.5], indexing="ij")).reshape(4, -1).T
        _, _, res = _bw_project(uf, yf, sims(grid, uf))
        sse = (res ** 2).sum(0)
        i = int(np.argmin(sse))
        if sse[i] < best[0]:
            best = (sse[i], grid[i])
    theta0 = best[1]

    steps = np.full(4, 1e-5) * (_BW_UB - _BW_LB)
    cache = {}

    def fun(th):
        key = th.tobytes()
        if key not in cache:
            cache.clear()
            cache[key] = _bw_project(uf, yf, sims(th, uf))[2][:, 0]
        return cache[key]

    def jac(th):
        hs = np.where(th + steps <= _BW_UB, steps, -steps)
        th_all = np.vstack([th, th + np.diag(hs)])
        res = _bw_project(uf, yf, sims(th_all, uf))[2]
        return (res[:, 1:] - res[:, :1]) / hs

    sol = least_squares(fun, theta0, jac=jac, bounds=(_BW_LB, _BW_UB), x_scale=_BW_UB - _BW_LB,
                        xtol=1e-8, ftol=1e-10, max_nfev=100)
    th = sol.x
    Z = sims(th, uf)
    d_p, _, _ = _bw_project(uf, yf, Z)
    alpha, B, G, n = (float(x[0]) for x in _bw_shape(th, R))
    s = abs(float(d_p[0])) ** (1.0 - n)
    model = BoucWen(float(d_p[0]), alpha, B * s, G * s, n)
    v = model.simulate(u)
    off = float(np.mean(y - v))
    r = y - off - v
    return BoucWenFit(model, off, _nrmse_pct(y, y - r), float(np.sqrt(np.mean(r ** 2))),
                     int(sol.nfev))


@dataclass(frozen=True)
class PrandtlIshlinskiiFit:
    """Result of :func:`fit_prandtl_ishlinskii`: ``y ≈ offset + model.simulate(u)``;
    ``nrmse_pct`` (%) and ``rmse`` (output units) over every sample."""

    model: PrandtlIshlinskii
    offset: float
    nrmse_pct: float
    rmse: float


def fit_prandtl_ishlinskii(u, y, n_operators: int = 12) -> PrandtlIshlinskiiFit:
    """Fit ``y = offset + Σ w_i·F_{r_i}[u]`` by NNLS (docs/model.md#prandtl-ishlinskii).

    Thresholds ``r_i = i·R/n_operators``, ``i = 0 … n_operators−1`` (R = half the input range;
    ``r_0 = 0`` is the linear part); play states relaxed at ``u[0]``. The offset is free: the
    columns and ``y`` are centred before NNLS. ``w_0`` is kept ≥ 1e-3·Σw so that the exact
    inverse exists. A log with a negative mean slope gets non-positive weights.

    Parameters
    ----------
    u : array
        Input samples (input units).
    y : array
        Output samples (output units).
    n_operators : int
        Number of play operators (thresholds), including the linear one ``r_0 = 0``.

    Returns
    -------
    PrandtlIshlinskiiFit
    """
    from scipy.optimize import nnls

    u = np.asarray(u, dtype=float)
    y = np.asarray(y, dtype=float)
    R = 0.5 * float(np.ptp(u))
    r = R * np.arange(n_operators) / n_operators
    P = play(u, r)
    # An actuator whose output falls as its input rises (negative gain) is fitted with weights
    # of one sign too: all non-positive.
    sign = 1.0 if mean_slope(u, y) >= 0 else -1.0
    Pm, ym = P.mean(0), y.mean()
    Pc, yc = P - Pm, sign * (y - ym)
    w, _ = nnls(Pc, yc)
    w0_min = 1e-3 * w.sum() if w.sum() > 0 else 1e-9 * np.ptp(y) / np.ptp(u)
    if w[0] < w0_min:  # w_0 = w0_min + w0', w0' >= 0
        w, _ = nnls(Pc, yc - w0_min * Pc[:, 0])
        w[0] += w0_min
    w = sign * w
    off = float(ym - Pm @ w)
    yhat = off + P @ w
    return PrandtlIshlinskiiFit(PrandtlIshlinskii(tuple(r), tuple(w)), off, _nrmse_pct(y, yhat),
                     float(np.sqrt(np.mean((y - yhat) ** 2))))


# ---------------------------------------------------------------------------------------------
# result
# ---------------------------------------------------------------------------------------------

ModelName = Literal["bouc-wen", "pi"]


@dataclass(frozen=True)
class HysteresisFit:
    """Everything ``fsmtune hysteresis`` finds; ``to_dict()`` is ``hysteresis.json``.

    Attributes
    ----------
    loops : tuple of LoopMetrics
        One per excitation amplitude (``metrics.loops`` of docs/formats.md#hysteresis-file).
    bouc_wen : BoucWen
        Fitted in log units (``v`` in output units).
    bw_offset, bw_nrmse_pct, bw_rmse : float
        Output offset, NRMSE (%) and RMSE (output units) of ``y ≈ bw_offset + v_BW(u)``.
    pi : PrandtlIshlinskii
        Fitted in log units.
    pi_offset, pi_nrmse_pct, pi_rmse : float
        The same for Prandtl–Ishlinskii.
    simulator_model : {"bouc-wen", "pi"}
        Which model :meth:`simulator` (and :func:`load_hysteresis`) returns.
    bw_gain, pi_gain : float
        Mean slope (output per input unit; LS slope of the model output on the log input) that
        the simulator form divides out.
    input_unit, output_unit : str
    source : dict or None
        ``{"file", "sha256"}`` of the log.
    output_lag_samples : int
        Sensor lag removed before the analysis.
    n_samples : int
    """

    loops: tuple
    bouc_wen: BoucWen
    bw_offset: float
    bw_nrmse_pct: float
    bw_rmse: float
    pi: PrandtlIshlinskii
    pi_offset: float
    pi_nrmse_pct: float
    pi_rmse: float
    simulator_model: ModelName = "bouc-wen"
    bw_gain: float = 1.0
    pi_gain: float = 1.0
    input_unit: str = ""
    output_unit: str = ""
    source: dict | None = None
    output_lag_samples: int = 0
    n_samples: int = 0

    def __post_init__(self):
        if self.simulator_model not in MODELS:
            raise ValueError(f"simulator_model must be one of {MODELS}, got "
                             f"{self.simulator_model!r}")

    @property
    def max_width_pct(self) -> float:
        return max(l.width_pct for l in self.loops)

    def predict(self, u, model: ModelName = "bouc-wen") -> np.ndarray:
        """Predicted output (log units) for the input samples ``u``, model state at rest at
        ``u[0]``: ``offset + v(u)``."""
        if model == "bouc-wen":
            return self.bw_offset + self.bouc_wen.simulate(u)
        if model == "pi":
            return self.pi_offset + self.pi.simulate(u)
        raise ValueError(f"model must be one of {MODELS}, got {model!r}")

    def feedforward(self, y_desired) -> np.ndarray:
        """Input that makes the fitted Prandtl–Ishlinskii model produce ``y_desired`` (log
        units): the exact inverse PI model applied to ``y_desired − offset``, relaxed at the
        first sample — so ``predict(feedforward(y), "pi") == y`` (to rounding)."""
        return self.pi.inverse().simulate(np.asarray(y_desired, dtype=float) - self.pi_offset)

    def simulator(self, model: ModelName | None = None):
        """The normalised model object for the closed-loop simulator (unit mean slope; input
        and output in input units). Protocol: ``init_state()``, ``step(ops, state, u_new)``."""
        model = model or self.simulator_model
        if model == "bouc-wen":
            return self.bouc_wen.normalized(self.bw_gain)
        if model == "pi":
            return self.pi.normalized(self.pi_gain)
        raise ValueError(f"model must be one of {MODELS}, got {model!r}")

    def to_dict(self) -> dict:
        inv = self.pi.inverse()
        return {
            **header(SCHEMA),
            "metrics": {"loops": [l.to_dict() for l in self.loops],
                        "max_width_pct": self.max_width_pct},
            "bouc_wen": {**self.bouc_wen.to_dict(), "offset": self.bw_offset,
                         "fit_nrmse_pct": self.bw_nrmse_pct, "fit_rmse": self.bw_rmse,
                         "mean_slope": self.bw_gain},
            "prandtl_ishlinskii": {**self.pi.to_dict(), "offset": self.pi_offset,
                                   "fit_nrmse_pct": self.pi_nrmse_pct, "fit_rmse": self.pi_rmse,
                                   "mean_slope": self.pi_gain,
                                   "inverse": inv.to_dict()},
            "simulator": {
                "model": self.simulator_model,
                "normalization": "model output divided by its mean_slope: v ~ u on average, "
                                 "in input units; the linear plant's k carries the gain",
            },
            "units": {"input": self.input_unit, "output": self.output_unit,
                      "area": f"{self.input_unit}*{self.output_unit}" if self.input_unit
                      or self.output_unit else "",
                      "thresholds": self.input_unit},
            "source": self.source,
            "output_lag_samples": self.output_lag_samples,
            "n_samples": self.n_samples,
        }

    @classmethod
    def from_dict(cls, d) -> "HysteresisFit":
        bw, pi = d["bouc_wen"], d["prandtl_ishlinskii"]
        units = d.get("units", {})
        return cls(
            loops=tuple(LoopMetrics.from_dict(l) for l in d["metrics"]["loops"]),
            bouc_wen=BoucWen.from_dict(bw), bw_offset=float(bw.get("offset", 0.0)),
            bw_nrmse_pct=float(bw["fit_nrmse_pct"]), bw_rmse=float(bw.get("fit_rmse", math.nan)),
            pi=PrandtlIshlinskii.from_dict(pi), pi_offset=float(pi.get("offset", 0.0)),
            pi_nrmse_pct=float(pi["fit_nrmse_pct"]), pi_rmse=float(pi.get("fit_rmse", math.nan)),
            simulator_model=d.get("simulator", {}).get("model", "bouc-wen"),
            bw_gain=float(bw.get("mean_slope", 1.0)), pi_gain=float(pi.get("mean_slope", 1.0)),
            input_unit=units.get("input", ""), output_unit=units.get("output", ""),
            source=d.get("source"), output_lag_samples=int(d.get("output_lag_samples", 0)),
            n_samples=int(d.get("n_samples", 0)))


def identify_hysteresis(ts, model: ModelName = "bouc-wen", n_operators: int = 12,
                        output_lag: int = 0, path=None) -> HysteresisFit:
    """Loop metrics and both models for a :class:`~fsmtune.data.timeseries.TimeSeries`.

    Parameters
    ----------
    ts : TimeSeries
        The log (one or more periods of a periodic excitation, any number of amplitudes).
    model : {"bouc-wen", "pi"}
        The model marked for the simulator (both are always fitted and reported).
    n_operators : int
        Play operators of the Prandtl–Ishlinskii model.
    output_lag : int
        Samples by which the sensor reads late; removed first (``TimeSeries.with_output_lag``).
    path : optional
        File named in error messages (default: the log's source file name).

    Raises
    ------
    InputError
        No full excitation cycle in the log.
    AcceptanceError
        The marked model's ``fit_nrmse_pct`` exceeds ``MAX_ACCEPTED_NRMSE_PCT`` (payload: the
        full result).
    """
    if model not in MODELS:
        raise ValueError(f"model must be one of {MODELS}, got {model!r}")
    if path is None and ts.source:
        path = ts.source["file"]
    if output_lag:
        ts = ts.with_output_lag(output_lag)
    loops, _ = analyze_loops(ts.time_s, ts.input, ts.output, path)
    u, y = ts.input, ts.output
    bw = fit_bouc_wen(u, y)
    pi = fit_prandtl_ishlinskii(u, y, n_operators)
    fit = HysteresisFit(tuple(loops), bw.model, bw.offset, bw.nrmse_pct, bw.rmse, pi.model,
                        pi.offset, pi.nrmse_pct, pi.rmse, model,
                        mean_slope(u, bw.model.simulate(u)), mean_slope(u, pi.model.simulate(u)),
                        ts.input_unit, ts.output_unit, ts.source, int(output_lag), ts.n)
    chosen = fit.bw_nrmse_pct if model == "bouc-wen" else fit.pi_nrmse_pct
    if not chosen <= MAX_ACCEPTED_NRMSE_PCT:
        raise AcceptanceError(f"{model} fit NRMSE {chosen:.2f} % exceeds "
                              f"{MAX_ACCEPTED_NRMSE_PCT:g} %", payload=fit.to_dict())
    return fit


def read_hysteresis_fit(path) -> HysteresisFit:
    """Read the ``hysteresis.json`` at ``path`` back into a :class:`HysteresisFit`
    (docs/formats.md#hysteresis-file); a wrong schema or an invalid document is an
    :class:`~fsmtune.errors.InputError` naming the file."""
    d = read_json(path)
    if d.get("schema") != SCHEMA:
        raise InputError(path, f"schema {d.get('schema')!r}, expected {SCHEMA!r}")
    try:
        return HysteresisFit.from_dict(d)
    except (KeyError, TypeError, ValueError) as exc:
        raise InputError(path, f"not a valid hysteresis file ({type(exc).__name__}: {exc})") \
            from None


def load_hysteresis(path):
    """The simulator's model object from the ``hysteresis.json`` at ``path``: the model the file
    marks (``simulator.model``), normalised to unit mean slope (v ≈ u, input units;
    docs/model.md#hysteresis-normalisation).

    Returns
    -------
    BoucWen or PrandtlIshlinskii
        With ``init_state() -> numpy.ndarray`` and ``step(ops, state, u_new) -> (list, v)``.
    """
    return read_hysteresis_fit(path).simulator()
