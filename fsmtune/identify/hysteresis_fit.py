"""The two hysteresis models fitted to an input/output log (docs/model.md#hysteresis-identification).

:func:`fit_bouc_wen`
    Bouc–Wen (docs/model.md#bouc-wen) fitted as ``y = offset + d_p·u − h``: the linear pair
    ``(d_p, offset)`` is solved exactly for each shape ``(alpha, beta, gamma, n)`` (variable
    projection); the shape comes from a global grid start and a bounded trust-region refinement.
:func:`fit_prandtl_ishlinskii`
    ``y = offset + Σ w_i·F_{r_i}[u]`` with equally spaced thresholds and non-negative weights
    (NNLS); its exact inverse is :meth:`PrandtlIshlinskii.inverse`.

``nrmse_pct`` = 100 · rms(y − ŷ) / (max y − min y), over the whole log.

:func:`glitch_mask` finds the samples of a log column that no physical signal produced (an
instrument's overload marker, a value orders of magnitude outside the column's range;
docs/limits.md#glitch-samples): :func:`~fsmtune.identify.hysteresis.identify_hysteresis` leaves
them out of every fit and reports them.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .. import validate as _v
from ..errors import InputError
from .hysteresis_models import BoucWen, PrandtlIshlinskii, bw_z_batch, mean_slope, play

__all__ = ["BoucWenFit", "PrandtlIshlinskiiFit", "fit_bouc_wen", "fit_prandtl_ishlinskii",
           "glitch_mask", "GLITCH_FACTOR", "GLITCH_QUANTILE", "OVERLOAD_MAGNITUDE"]

#: a sample further from its column's median than this many bulk half-ranges is a glitch
GLITCH_FACTOR = 20.0
#: the bulk half-range of a column is this quantile of ``|x − median|``: glitches on fewer than
#: ``1 − GLITCH_QUANTILE`` of the samples do not move it
GLITCH_QUANTILE = 0.98
#: a magnitude at or above this is an instrument's overload marker (e.g. 9.9e37, 9.91e37), never
#: a measurement
OVERLOAD_MAGNITUDE = 1e30


def glitch_mask(x) -> np.ndarray:
    """Boolean mask of the glitch samples of one log column ``x``.

    A sample is a glitch when it is not finite, when ``|x| >= OVERLOAD_MAGNITUDE`` (an
    overload marker), or when ``|x − median| > GLITCH_FACTOR · S`` with ``S`` the
    ``GLITCH_QUANTILE`` quantile of ``|x − median|`` over the other samples — the column's bulk
    half-range, which a glitch on fewer than 2 % of the samples does not move. For a sine of
    amplitude ``A``, ``S ≈ A`` and only samples beyond about ``20·A`` are glitches, so a clean
    log (however many amplitude blocks, as long as the largest holds 2 % of the samples) has
    none. A column constant on 98 % of its samples has no bulk range: only the first two
    rules apply to it.

    Parameters
    ----------
    x : array
        The column's samples.

    Returns
    -------
    numpy.ndarray of bool
    """
    x = np.asarray(x, dtype=float)
    with np.errstate(invalid="ignore", over="ignore"):
        bad = ~np.isfinite(x) | (np.abs(x) >= OVERLOAD_MAGNITUDE)
        good = x[~bad]
        if good.size:
            med = float(np.median(good))
            half = float(np.quantile(np.abs(good - med), GLITCH_QUANTILE))
            if half > 0:
                bad |= np.abs(x - med) > GLITCH_FACTOR * half
    return bad


def _check_log(u, y, path=None):
    """The input and output as float arrays, finite and not constant, of equal length."""
    u = np.asarray(u, dtype=float)
    y = np.asarray(y, dtype=float)
    if u.shape != y.shape or u.ndim != 1 or u.size < 2:
        raise InputError(path, f"input and output must be 1-D of equal length >= 2 "
                               f"(got {u.shape} and {y.shape})")
    for name, a in (("input", u), ("output", y)):
        if not np.all(np.isfinite(a)):
            k = int(np.flatnonzero(~np.isfinite(a))[0])
            raise InputError(path, f"{name} sample {k + 1} is not finite ({a[k]!r})", column=name)
        if np.ptp(a) == 0:
            raise InputError(path, f"{name} is constant: nothing to fit", column=name)
    return u, y


def _nrmse_pct(y, yhat) -> float:
    """100 · rms(y − yhat) / (max y − min y)."""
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

    Raises
    ------
    InputError
        Arrays of unequal length, a non-finite sample, or a constant input or output.
    """
    u, y = _check_log(u, y)
    R = 0.5 * float(np.ptp(u))
    idx = _resample_path(u, _RESAMPLE_FRACTION * R)
    uf, yf = u[idx], y[idx]
    sol = _bw_refine(uf, yf, R, _bw_grid_start(uf, yf, R))
    model = _bw_model(sol.x, uf, yf, R)
    v = model.simulate(u)
    off = float(np.mean(y - v))
    r = y - off - v
    return BoucWenFit(model, off, _nrmse_pct(y, y - r), float(np.sqrt(np.mean(r ** 2))),
                     int(sol.nfev))


def _bw_sims(thetas, uu, R):
    """``z`` trajectories over the inputs ``uu`` for each row of fit coordinates ``thetas``,
    with an RK4 step fine enough for the smallest ``z_max`` and the largest ``n`` among them."""
    thetas = np.atleast_2d(thetas)
    a, B, G, n = _bw_shape(thetas, R)
    step = _STEP_FRACTION * R * 10.0 ** np.min(thetas[:, 1]) / np.max(n)
    with np.errstate(all="ignore"):
        return bw_z_batch(uu, a, B, G, n, substeps=1, max_step=step)


def _bw_grid_start(uf, yf, R):
    """The grid shape (9 alpha · 5 z_max · 4 gamma/beta · 3 n) with the least squared error,
    each with its optimal ``(d_p, offset)``."""
    lz_grid = np.linspace(-1.2, 0.6, 5)
    best = (np.inf, None)
    for lz in lz_grid:  # one batch per z_max: each gets the step it needs
        grid = np.array(np.meshgrid(np.linspace(0.1, 0.9, 9), [lz], [-0.5, 0.0, 0.5, 1.0],
                                    [1.0, 1.5, 2.5], indexing="ij")).reshape(4, -1).T
        _, _, res = _bw_project(uf, yf, _bw_sims(grid, uf, R))
        sse = (res ** 2).sum(0)
        i = int(np.argmin(sse))
        if sse[i] < best[0]:
            best = (sse[i], grid[i])
    return best[1]


def _bw_refine(uf, yf, R, theta0):
    """Bounded ``least_squares`` of the projected residual from ``theta0``; the Jacobian by
    forward differences, all columns in one batch simulation."""
    from scipy.optimize import least_squares

    steps = np.full(4, 1e-5) * (_BW_UB - _BW_LB)
    cache = {}

    def fun(th):
        key = th.tobytes()
        if key not in cache:
            cache.clear()
            cache[key] = _bw_project(uf, yf, _bw_sims(th, uf, R))[2][:, 0]
        return cache[key]

    def jac(th):
        hs = np.where(th + steps <= _BW_UB, steps, -steps)
        th_all = np.vstack([th, th + np.diag(hs)])
        res = _bw_project(uf, yf, _bw_sims(th_all, uf, R))[2]
        return (res[:, 1:] - res[:, :1]) / hs

    return least_squares(fun, theta0, jac=jac, bounds=(_BW_LB, _BW_UB), x_scale=_BW_UB - _BW_LB,
                         xtol=1e-8, ftol=1e-10, max_nfev=100)


def _bw_model(th, uf, yf, R) -> BoucWen:
    """The :class:`BoucWen` of fit coordinates ``th`` with its projected ``d_p``, ``beta``
    and ``gamma`` rescaled from the normalised z-form."""
    Z = _bw_sims(th, uf, R)
    d_p, _, _ = _bw_project(uf, yf, Z)
    alpha, B, G, n = (float(x[0]) for x in _bw_shape(th, R))
    if n - _BW_LB[3] < 1e-9:
        n = float(_BW_LB[3])  # on its bound (the solver stays an ulp inside): exactly 1
    s = abs(float(d_p[0])) ** (1.0 - n)
    return BoucWen(float(d_p[0]), alpha, B * s, G * s, n)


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
        Number of play operators (thresholds), including the linear one ``r_0 = 0``: an
        integer within ``LIMITS["operators"]``, and samples × operators (the play matrix)
        within ``LIMITS["samples"]`` (docs/limits.md).

    Returns
    -------
    PrandtlIshlinskiiFit

    Raises
    ------
    InputError
        ``n_operators`` or the play matrix beyond its limit, arrays of unequal length, a
        non-finite sample, or a constant input or output.
    """
    from scipy.optimize import nnls

    n_operators = _v.integer(n_operators, key="operators", lo=_v.LIMITS["operators"][0],
                             hi=_v.LIMITS["operators"][1])
    u, y = _check_log(u, y)
    _v.check_samples(u.size * n_operators, key="samples x operators",
                     what="play-operator values")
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
