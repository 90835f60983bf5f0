"""Starting points of :func:`~fsmtune.identify.plant_fit.fit_plant`: the delay search with
linear (Levy / Sanathanan–Koerner) fits of the rational part (step 1 of the method,
docs/model.md#plant-identification).

Trial delays ``tau_j`` cover ``[0, delay_max_s]`` with a step ``0.5/w_max`` (phase error below
half a radian at the highest frequency; at most 4000 trials). A cheap Levy scan scores every
trial at once; near its 8 best minima Sanathanan–Koerner iterations refine the linear fit and
score it by the complex log residual; the best few (within 4× the best cost) are the starts of
the nonlinear refinement.

The Levy scan's fixed initial weights can miss the right delay altogether (a well-damped mode
with a delay, measured from far below its resonance: the equation error then favours a third of
the true delay and ``zeta ≈ 1.5``). :func:`_basin_starts` is the second look: Sanathanan–Koerner
fits at *every* trial delay on at most :data:`_N_BASIN_POINTS` of the points, whose best local
minima become further starts when their linear cost beats the refined optimum.
"""
from __future__ import annotations

import math

import numpy as np

#: trial delays at most (the scan is one (trials × points) matrix product).
_MAX_TRIALS = 4000
#: local minima of the Levy scan around which the Sanathanan–Koerner fits run.
_N_SCAN_MINIMA = 8
#: linear starts handed to the nonlinear refinement at most.
_N_STARTS = 3
#: points of the basin scan (:func:`_basin_starts`): a subsample keeps it a few ms.
_N_BASIN_POINTS = 64
#: Sanathanan–Koerner iterations of the basin scan and of its starts' fits: the first weights
#: assume a mode at the band's geometric mean, and a mode far from it (2 kHz in a 1 Hz – 8 kHz
#: log) needs about six iterations to be found
_BASIN_SK_ITER = 8


def _starts(w, H, wt, fit_delay, delay_max_s):
    """The delay grid and the starts ``[(tau, [(k, wn, zeta)]), ...]`` of the refinement.

    ``w`` (rad/s, increasing) and ``H`` are the points of the fit band, ``wt`` their weights;
    without ``fit_delay`` the only trial delay is 0.
    """
    taus = _delay_grid(w, fit_delay, delay_max_s)
    taus_b = _scan_neighbourhood(w, H, taus, wt)
    return taus, _linear_starts(w, H, taus_b, wt)


def _basin_starts(w, H, wt, taus, below_cost, exclude=()):
    """Further starts ``[(tau, [(k, wn, zeta)]), ...]`` from other delay basins.

    Sanathanan–Koerner fits at every trial delay of ``taus`` on an evenly spaced subsample of
    the points score the delays; around their 4 best local minima the fit on all points gives
    the start. Only starts whose linear cost (sum of squared weighted complex log residuals, the
    scale of ``2·least_squares.cost``) is below ``below_cost`` are returned — a start that
    cannot beat the refined optimum is not worth a nonlinear run — and none within two grid
    steps of a delay in ``exclude`` (those basins were refined already).
    """
    if taus.size <= 1:
        return []
    step = max(1, int(math.ceil(w.size / _N_BASIN_POINTS)))
    sub = slice(0, None, step)
    pw = np.ones(w.size) if wt is None else np.asarray(wt, dtype=float)
    a0s, a1s, _, cost_sub = _levy_sk_batch(w[sub], H[sub], taus, pw[sub], sk_iter=_BASIN_SK_ITER)
    dt = float(taus[1] - taus[0])
    cand = [j for j in _local_minima(cost_sub, 4)
            if all(abs(taus[j] - t) > 2.5 * dt for t in exclude)]
    if not cand:
        return []
    # all points from the subsample's denominators: from the generic weight a delay off the
    # grid's point by a step's fraction can send the iterations to an unstable fit
    a0, a1, b, cost = _levy_sk_batch(w, H, taus[cand], pw, sk_iter=_BASIN_SK_ITER,
                                     den0=(a0s[cand], a1s[cand]))
    out = []
    for i, j in enumerate(cand):
        if cost[i] < below_cost:
            wn0 = math.sqrt(a0[i])
            out.append((float(taus[j]), [(b[i] / a0[i], wn0, a1[i] / (2 * wn0))]))
    return out


def _delay_grid(w, fit_delay, delay_max_s):
    """Trial delays: ``[0, delay_max_s]`` in steps of at most ``0.5/w_max`` (``[0]`` without
    ``fit_delay``)."""
    w_max = float(w[-1])
    if fit_delay:
        dtau = 0.5 / w_max
        n_grid = int(min(_MAX_TRIALS, math.floor(delay_max_s / dtau) + 1))
        return np.linspace(0.0, delay_max_s, max(n_grid, 2))
    return np.zeros(1)


def _scan_neighbourhood(w, H, taus, wt):
    """The trial delays within two grid steps of the Levy scan's best local minima (all of
    ``taus`` when the scan finds none or there is a single trial)."""
    if taus.size <= 1:
        return taus
    scan = _levy_scan(w, H, taus, wt)
    j_cand = _local_minima(scan, _N_SCAN_MINIMA)
    near = sorted({min(max(j + d, 0), taus.size - 1) for j in j_cand for d in (-2, -1, 0, 1, 2)})
    return taus[near] if near else taus


def _linear_starts(w, H, taus_b, wt):
    """Sanathanan–Koerner fits at ``taus_b``; their best local minima as starts, or the crude
    :func:`_fallback_start` when no trial delay gives a stable fit."""
    a0, a1, b, cost = _levy_sk_batch(w, H, taus_b, wt)
    starts = []
    for j in _local_minima(cost, _N_STARTS):
        if cost[j] > 4.0 * np.min(cost):
            continue  # far worse than the best linear start: not worth a nonlinear run
        wn0 = math.sqrt(a0[j])
        starts.append((float(taus_b[j]), [(b[j] / a0[j], wn0, a1[j] / (2 * wn0))]))
    if not starts:
        k0, wn0, z0 = _fallback_start(w, H)
        starts.append((0.0, [(k0, wn0, z0)]))
    return starts


def _levy_sk_batch(w, H, taus, point_wt=None, sk_iter=4, den0=None):
    """Levy + Sanathanan–Koerner fit of ``b/(s² + a1 s + a0)`` to ``H·e^(s·tau)`` for each tau.

    ``den0``: ``(a0, a1)`` arrays over ``taus`` (unscaled units) of a denominator to start the
    iterations from (a fit of the same delays on fewer points); default the generic weight of
    a mode at the band's geometric mean. Returns ``(a0, a1, b, cost)`` arrays over ``taus``
    (unscaled units); ``cost`` is the sum of squared complex log residuals, ``inf`` where the
    fit is not a stable second-order system.
    """
    ws = math.exp(np.mean(np.log(w)))            # frequency scale for conditioning
    sn = 1j * w / ws                             # normalised s
    Hc = H[None, :] * np.exp(1j * w[None, :] * taus[:, None])   # (M, N)
    absH = np.abs(H)[None, :]
    pw = np.ones(w.size) if point_wt is None else np.asarray(point_wt, dtype=float)

    def den(a0n, a1n):  # |s² + a1·s + a0| per trial (rows) and point, normalised units
        return np.abs(sn[None, :] ** 2 + a1n[:, None] * sn[None, :] + a0n[:, None]) + 1e-12

    if den0 is None:
        # initial weight: 1/(|H|·|s²+ws²|) is Levy's equation error turned relative for a mode
        # at ws
        Dprev = np.broadcast_to(np.abs(sn * sn - 1.0 - 1j * sn) + 1e-12, Hc.shape)
    else:
        Dprev = den(np.asarray(den0[0]) / (ws * ws), np.asarray(den0[1]) / ws)
    a0 = a1 = b = None
    for _ in range(sk_iter):
        wt = pw[None, :] / (absH * Dprev)
        # rows: [-Hc, -Hc*sn, 1] · [a0n, a1n, bn] = Hc*sn²   (complex, stacked real/imag)
        A0 = -Hc * wt
        A1 = -Hc * sn[None, :] * wt
        A2 = np.broadcast_to(wt.astype(complex), Hc.shape)
        y = Hc * (sn * sn)[None, :] * wt
        cols = (A0, A1, A2)
        M = np.empty(Hc.shape[:1] + (3, 3))
        v = np.empty(Hc.shape[:1] + (3,))
        for i in range(3):
            v[:, i] = np.sum((cols[i].conj() * y).real, axis=1)
            for j in range(i, 3):
                M[:, i, j] = M[:, j, i] = np.sum((cols[i].conj() * cols[j]).real, axis=1)
        try:
            sol = np.linalg.solve(M, v[..., None])[..., 0]
        except np.linalg.LinAlgError:
            sol = np.stack([np.linalg.lstsq(Mi, vi, rcond=None)[0] for Mi, vi in zip(M, v)])
        a0, a1, b = sol[:, 0], sol[:, 1], sol[:, 2]
        Dprev = den(a0, a1)
    ok = (a0 > 0) & (a1 > 0) & (b != 0) & np.isfinite(a0 + a1 + b)
    with np.errstate(all="ignore"):
        G = b[:, None] / (sn[None, :] ** 2 + a1[:, None] * sn[None, :] + a0[:, None])
        r = np.log(Hc / G)
        r = (r.real + 1j * np.angle(np.exp(1j * r.imag))) * pw[None, :]
        cost = np.sum(np.abs(r) ** 2, axis=1)
    cost = np.where(ok & np.isfinite(cost), cost, np.inf)
    return a0 * ws * ws, a1 * ws, b * ws * ws, cost


def _levy_scan(w, H, taus, point_wt=None):
    """Levy's linear fit at every trial delay at once, scored by its equation error.

    With the (delay-independent) initial weights ``q = (pw/(|H|·|D0|))²`` the normal equations
    depend on the delay only through three sums ``Σ q·H·sⁿ·e^(jwτ)`` (n = 0, 1, 2), i.e. one
    complex matrix product with ``e^(jw·τ)`` — so thousands of trial delays cost a few ms.
    ``|H·e^(jwτ)| = |H|`` and ``s`` purely imaginary make the other entries constant.
    Returns the equation-error cost per trial delay (``inf`` where unstable).
    """
    ws = math.exp(np.mean(np.log(w)))
    wn_ = w / ws
    sn = 1j * wn_
    pw = np.ones(w.size) if point_wt is None else np.asarray(point_wt, dtype=float)
    q = (pw / (np.abs(H) * (np.abs(sn * sn - 1.0 - 1j * sn) + 1e-12))) ** 2
    h2 = np.abs(H) ** 2
    E = np.exp(1j * np.outer(taus, w))                       # (M, N)
    S = E @ np.stack([q * H, q * H * sn, q * H * sn * sn], axis=1)   # (M, 3)
    M = np.zeros((taus.size, 3, 3))
    M[:, 0, 0] = np.sum(q * h2)
    M[:, 1, 1] = np.sum(q * h2 * wn_ ** 2)
    M[:, 2, 2] = np.sum(q)
    M[:, 0, 2] = M[:, 2, 0] = -S[:, 0].real
    M[:, 1, 2] = M[:, 2, 1] = -S[:, 1].real
    v = np.zeros((taus.size, 3))
    v[:, 0] = np.sum(q * h2 * wn_ ** 2)
    v[:, 2] = S[:, 2].real
    yy = np.sum(q * h2 * wn_ ** 4)
    try:
        sol = np.linalg.solve(M, v[..., None])[..., 0]
    except np.linalg.LinAlgError:  # a response that says nothing about one coefficient
        sol = (np.linalg.pinv(M) @ v[..., None])[..., 0]
    cost = yy - np.sum(sol * v, axis=1)
    ok = (sol[:, 0] > 0) & (sol[:, 1] > 0) & np.isfinite(cost)
    return np.where(ok, cost, np.inf)


def _local_minima(cost, n):
    """Indices of up to ``n`` lowest local minima of a 1-D cost (edges count)."""
    c = np.where(np.isfinite(cost), cost, np.inf)
    if c.size == 1:
        return [0] if np.isfinite(c[0]) else []
    left = np.concatenate([[np.inf], c[:-1]])
    right = np.concatenate([c[1:], [np.inf]])
    idx = np.flatnonzero((c <= left) & (c <= right) & np.isfinite(c))
    idx = idx[np.argsort(c[idx])]
    return [int(i) for i in idx[:n]]


def _fallback_start(w, H):
    """Crude start when no trial delay gives a stable linear fit: peak / DC level."""
    mag = np.abs(H)
    k = float(np.median(mag[: max(2, len(mag) // 10)]))
    if np.real(H[0]) < 0:
        k = -k
    wn = float(w[int(np.argmax(mag))]) if mag.max() > 1.5 * abs(k) else float(np.sqrt(w[0] * w[-1]))
    return k, wn, 0.5
