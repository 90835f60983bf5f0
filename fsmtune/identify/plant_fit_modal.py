"""Modal identification with an automatic number of modes (docs/model.md#plant-identification).

The model is ``G(s) = e^(−s·tau)·(Σ_i k_i·wn_i²/(s² + 2·zeta_i·wn_i·s + wn_i²) + d)``; its
parameter vector ``x = [tau?, (k, ln wn, ln zeta) per mode, d?]``. Starting from the single-mode
fit, modes are added one at a time:

* **Seed.** The residual's largest peaks, scored as ``|r_i|²/sigma_i²`` (complex log residual
  over the point's noise level, smoothed over 7 points), are the candidates; at each a
  Sanathanan–Koerner fit of one mode to what the model misses, ``H·e^(s·tau) − G_rat``, on the
  points within ±2 % of the peak (weights ``1/|H|``, so relative) gives ``k, wn, zeta``.
* **Refine.** Levenberg–Marquardt on the weighted complex log residual, first of the new mode
  (and ``tau``, ``d``) alone, then of everything. It works on the normal equations (a p×p
  solve per step): a tall SVD or QR per step is what multi-threaded BLAS makes 10–50× slower
  on a loaded machine.
* **Order.** With ``n_modes="auto"`` a mode is kept while the Bayesian information criterion
  of the weighted residual, ``BIC = 2N·ln(RSS/2N) + p·ln(2N)`` (2N real residuals, p
  parameters), decreases *and* the residual is above the measurement's noise level:
  ``chi² = Σ|r_i|²/sigma_i² > 1.3·(2N − p)`` (:func:`noise_sd`). The feed-through ``d`` (modes
  above the band) comes with the second mode and stays only while significant
  (``|d| > 2·se(d)`` and a lower BIC without it).
* **Checks.** A mode on a bound of the search box, a mode whose parameters the data do not
  determine (95 % interval of ``k`` containing 0, of ``wn`` or ``zeta`` wider than a factor
  e or e² either way) and two modes that cancel (their summed response below a quarter of
  either's while each exceeds the whole model's peak) are dropped and the rest refitted.

:func:`covariance` gives the full covariance ``s²·(JᵀJ)⁻¹`` of the physical parameters.
"""
from __future__ import annotations

import math

import numpy as np

#: the noise test: the residual is "at the noise level" when ``Σ|r_i|²/sigma_i²`` is below
#: this multiple of its expectation ``2N − p``.
NOISE_RATIO = 1.3
#: candidates (residual peaks) tried per added mode at most.
_N_CANDIDATES = 2
#: Levenberg–Marquardt iterations: new mode alone, all parameters per step, final polish.
_ITER_STEP, _ITER_POLISH, _ITER_FINAL = 20, 15, 100


# ---------------------------------------------------------------------- the model

class ModalProblem:
    """Weighted complex log residual of the modal model and its analytic Jacobian.

    ``w`` (rad/s) and ``H`` are the points of the fit band, ``wt`` their weights; ``fit_delay``
    and ``feedthrough`` say whether ``tau`` and ``d`` are in the parameter vector.
    """

    def __init__(self, w, H, wt, fit_delay, feedthrough):
        self.w = w
        self.s = 1j * w
        self.s2 = self.s * self.s
        self.logH = np.log(H)
        self.wt = wt
        self.fit_delay = bool(fit_delay)
        self.feedthrough = bool(feedthrough)

    def n_modes(self, x) -> int:
        return (len(x) - self.fit_delay - self.feedthrough) // 3

    def unpack(self, x):
        """``(tau, k, wn, zeta, d)`` with arrays ``k, wn, zeta`` over the modes."""
        o = 1 if self.fit_delay else 0
        m = self.n_modes(x)
        tau = float(x[0]) if self.fit_delay else 0.0
        k = np.asarray(x[o:o + 3 * m:3], dtype=float)
        wn = np.exp(np.asarray(x[o + 1:o + 3 * m:3], dtype=float))
        z = np.exp(np.asarray(x[o + 2:o + 3 * m:3], dtype=float))
        d = float(x[-1]) if self.feedthrough else 0.0
        return tau, k, wn, z, d

    def pack(self, tau, modes, d=0.0):
        """Parameter vector of ``tau``, ``(k, wn, zeta)`` modes and ``d``."""
        x = [tau] if self.fit_delay else []
        for k, wn, z in modes:
            x += [k, math.log(wn), math.log(z)]
        if self.feedthrough:
            x.append(d)
        return np.asarray(x, dtype=float)

    def _parts(self, x):
        tau, k, wn, z, d = self.unpack(x)
        D = self.s2[:, None] + (2.0 * z * wn) * self.s[:, None] + wn * wn
        N = (k * wn * wn) / D
        G = N.sum(axis=1) + d
        return tau, k, wn, z, D, N, G

    def rational(self, x) -> np.ndarray:
        """The undelayed model ``Σ modes + d`` at the band's points."""
        return self._parts(x)[-1]

    def complex_residual(self, x) -> np.ndarray:
        """Unweighted ``log(H / G(jw))``, imaginary part (phase) wrapped to [−pi, pi)."""
        tau, *_, G = self._parts(x)
        r = self.logH - np.log(G) + self.s * tau
        return r.real + 1j * (np.mod(r.imag + math.pi, 2.0 * math.pi) - math.pi)

    def residual(self, x) -> np.ndarray:
        """Weighted residual as a real vector: real parts, then imaginary parts."""
        r = self.complex_residual(x) * self.wt
        return np.concatenate([r.real, r.imag])

    def jac(self, x) -> np.ndarray:
        """Jacobian of :meth:`residual` (``2N × len(x)``)."""
        tau, k, wn, z, D, N, G = self._parts(x)
        s = self.s[:, None]
        iG = (1.0 / G)[:, None]
        m = k.size
        o = 1 if self.fit_delay else 0
        J = np.empty((self.w.size, len(x)), dtype=complex)
        if self.fit_delay:
            J[:, 0] = self.s
        J[:, o:o + 3 * m:3] = -(wn * wn / D) * iG
        J[:, o + 1:o + 3 * m:3] = -(N * (2.0 - (2.0 * z * wn * s + 2.0 * wn * wn) / D)) * iG
        J[:, o + 2:o + 3 * m:3] = (N * (2.0 * z * wn * s) / D) * iG
        if self.feedthrough:
            J[:, -1] = -iG[:, 0]
        J *= self.wt[:, None]
        return np.concatenate([J.real, J.imag], axis=0)

    def bounds(self, x, delay_max_s):
        """``(lo, hi)`` of the box for ``x``: ``0 <= tau <= delay_max_s``, ``zeta`` in
        ``[1e-4, 20]``, ``wn`` within a factor 20 of the band's ends; ``k``, ``d`` free."""
        m = self.n_modes(x)
        lo = [0.0] if self.fit_delay else []
        hi = [max(delay_max_s, 1e-12)] if self.fit_delay else []
        for _ in range(m):
            lo += [-np.inf, math.log(self.w[0] / 20.0), math.log(1e-4)]
            hi += [np.inf, math.log(self.w[-1] * 20.0), math.log(20.0)]
        if self.feedthrough:
            lo.append(-np.inf)
            hi.append(np.inf)
        return np.asarray(lo), np.asarray(hi)


class _Fit:
    """One modal fit: the problem, its parameters and weighted cost ``RSS = Σ r²``."""

    def __init__(self, prob, x, rss, converged, nit):
        self.prob, self.x, self.rss, self.converged, self.nit = prob, x, rss, converged, nit

    @property
    def modes(self):
        tau, k, wn, z, d = self.prob.unpack(self.x)
        return [(float(a), float(b), float(c)) for a, b, c in zip(k, wn, z)]

    @property
    def tau(self):
        return self.prob.unpack(self.x)[0]

    @property
    def d(self):
        return self.prob.unpack(self.x)[4]

    @property
    def n_params(self):
        return len(self.x)

    def bic(self, n_res):
        return n_res * math.log(max(self.rss, 1e-300) / n_res) + self.n_params * math.log(n_res)


def levenberg_marquardt(prob, x0, lo, hi, free=None, max_iter=100, ftol=1e-10):
    """Bounded Levenberg–Marquardt (Marquardt's diagonal scaling, steps projected on the box).

    Parameters
    ----------
    prob : ModalProblem
        The residual and Jacobian.
    x0 : numpy.ndarray
        Start.
    lo, hi : numpy.ndarray
        The box.
    free : numpy.ndarray of bool, optional
        The parameters that move (default all).
    max_iter : int
        Accepted steps at most.
    ftol : float
        Stop when a step lowers the cost by less than this fraction.

    Returns
    -------
    (numpy.ndarray, float, bool, int)
        The parameters, their weighted cost ``Σ r²``, whether the relative-decrease test
        stopped the iteration (``False``: iteration limit), the number of steps.
    """
    x = np.clip(np.asarray(x0, dtype=float), lo, hi)
    free = np.ones(x.size, dtype=bool) if free is None else free
    r = prob.residual(x)
    cost = float(r @ r)
    if not math.isfinite(cost):
        return x, math.inf, False, 0
    lam = 1e-3
    converged = False
    it = 0
    while it < max_iter:
        J = prob.jac(x)[:, free]
        A = J.T @ J
        g = J.T @ r
        dg = np.maximum(np.diag(A).copy(), 1e-12 * max(float(np.max(np.diag(A))), 1e-300))
        stepped = False
        while lam < 1e12:
            try:
                step = np.linalg.solve(A + lam * np.diag(dg), -g)
            except np.linalg.LinAlgError:
                lam *= 10.0
                continue
            xn = x.copy()
            xn[free] += step
            xn = np.clip(xn, lo, hi)
            rn = prob.residual(xn)
            cn = float(rn @ rn)
            if math.isfinite(cn) and cn < cost:
                stepped = True
                break
            lam *= 4.0
        if not stepped:
            converged = True  # no descent step left: a (local) minimum within the box
            break
        it += 1
        rel = (cost - cn) / cost
        x, r, cost = xn, rn, cn
        lam = max(lam / 3.0, 1e-12)
        if rel < ftol:
            converged = True
            break
    return x, cost, converged, it


def _solve(prob, x0, delay_max_s, max_iter, free=None):
    lo, hi = prob.bounds(x0, delay_max_s)
    x, rss, conv, it = levenberg_marquardt(prob, x0, lo, hi, free=free, max_iter=max_iter)
    return _Fit(prob, x, rss, conv, it)


# ---------------------------------------------------------------------- noise level

def noise_sd(w, H, coherence=None):
    """Per-point noise level (sd of each part of the complex log of ``H``) from the data.

    The second difference ``L[i−1] − 2·L[i] + L[i+1]`` of ``L = log H`` (phase unwrapped) is,
    where the response is smooth on the grid, noise of variance ``6·sigma²`` per part; its
    running median over ±15 points (robust to the resonances, where the curve itself bends)
    gives ``sigma`` at each point. With a coherence ``γ²`` the shape is
    ``sqrt((1 − γ²)/γ²)`` (the H1 estimate's scatter) and only its scale comes from the second
    differences.

    Parameters
    ----------
    w : numpy.ndarray
        Frequencies (rad/s, increasing).
    H : numpy.ndarray
        Complex response at ``w``.
    coherence : numpy.ndarray, optional
        ``γ²`` at ``w``.

    Returns
    -------
    numpy.ndarray
        ``sigma`` at each point (> 0).
    """
    n = w.size
    L = np.log(H)
    L = L.real + 1j * np.unwrap(L.imag)
    if n < 5:
        return np.full(n, 1e-12)
    d2 = np.abs(L[:-2] - 2.0 * L[1:-1] + L[2:]) ** 2
    d2 = np.concatenate([[d2[0]], d2, [d2[-1]]])
    # |d2|²/(6·sigma²) is chi² with 2 degrees of freedom: median 2·ln 2
    c = 6.0 * 2.0 * math.log(2.0)
    if coherence is not None:
        g = np.clip(np.asarray(coherence, dtype=float), 1e-3, 0.999)
        shape = np.sqrt((1.0 - g) / g)
        scale2 = float(np.median(d2 / shape ** 2)) / c
        return np.maximum(shape * math.sqrt(scale2), 1e-12)
    h = 15
    if n <= 2 * h + 1:
        return np.full(n, max(math.sqrt(float(np.median(d2)) / c), 1e-12))
    win = np.lib.stride_tricks.sliding_window_view(np.pad(d2, h, mode="edge"), 2 * h + 1)
    return np.maximum(np.sqrt(np.median(win, axis=1) / c), 1e-12)


# ---------------------------------------------------------------------- seeds

def _local_mode(w, need, q, i, half):
    """Sanathanan–Koerner fit of ``b/(s² + a1·s + a0)`` to ``need`` on the points within
    ``half`` (rad/s) of ``w[i]`` (weights ``q``); ``(k, wn, zeta)`` or ``None``."""
    sel = np.flatnonzero(np.abs(w - w[i]) <= half)
    if sel.size < 4:
        sel = np.arange(max(0, i - 3), min(w.size, i + 4))
    ww, nn, qq = w[sel], need[sel], q[sel]
    ws = float(w[i])
    s = 1j * ww / ws
    den = np.ones(ww.size)
    sol = None
    for _ in range(5):
        wgt = qq / den
        A = np.stack([-nn, -nn * s, np.ones_like(nn)], axis=1) * wgt[:, None]
        y = nn * s * s * wgt
        M = np.concatenate([A.real, A.imag])
        v = np.concatenate([y.real, y.imag])
        AtA = M.T @ M
        if not np.all(np.isfinite(AtA)):
            return None
        try:
            sol = np.linalg.solve(AtA + 1e-12 * np.trace(AtA) * np.eye(3), M.T @ v)
        except np.linalg.LinAlgError:
            return None
        den = np.abs(s * s + sol[1] * s + sol[0]) + 1e-12
    a0, a1, b = sol
    if not (a0 > 0 and a1 > 0 and np.isfinite(b) and b != 0):
        return None
    wn = math.sqrt(a0)
    return float(b / a0), wn * ws, float(a1 / (2.0 * wn))


def _seeds(fit, w, H, sigma, n_cand, avoid):
    """Candidate new modes ``(k, wn, zeta)`` at the largest peaks of the residual."""
    prob = fit.prob
    r = prob.complex_residual(fit.x)
    score = np.convolve(np.abs(r) ** 2 / sigma ** 2, np.ones(7) / 7.0, mode="same")
    inner = np.flatnonzero((score[1:-1] >= score[:-2]) & (score[1:-1] >= score[2:])) + 1
    order = inner[np.argsort(-score[inner])]
    need = H * np.exp(prob.s * fit.tau) - prob.rational(fit.x)
    q = 1.0 / np.abs(H)
    out, used = [], []
    for i in order:
        wi = float(w[i])
        if any(abs(wi - u) < 0.03 * wi for u in used) or any(abs(wi - a) < 0.01 * wi for a in avoid):
            continue
        used.append(wi)
        m = _local_mode(w, need, q, i, 0.02 * wi)
        if m is None or not (w[0] < m[1] < w[-1] * 1.2) or not (1e-4 < m[2] < 20):
            z0 = 0.02
            k0 = float(np.real(need[i] * 2j * z0))
            m = (k0, wi, z0) if k0 != 0 and math.isfinite(k0) else None
        if m is not None:
            out.append((wi, m))
        if len(out) >= n_cand:
            break
    return out


# ---------------------------------------------------------------------- checks

def covariance(fit, n_res):
    """Covariance of the fitted parameter vector (``s²·(JᵀJ)⁻¹``, ``s² = RSS/(n_res − p)``)
    or ``None`` when ``JᵀJ`` is singular or there are no degrees of freedom.

    Parameters
    ----------
    fit : _Fit
        The fit.
    n_res : int
        Number of real residuals (twice the points).

    Returns
    -------
    numpy.ndarray or None
    """
    dof = n_res - fit.n_params
    if dof <= 0:
        return None
    J = fit.prob.jac(fit.x)
    if not np.all(np.isfinite(J)):
        return None
    A = J.T @ J
    sc = np.sqrt(np.diag(A))
    if np.any(sc == 0):
        return None
    As = A / np.outer(sc, sc)
    ev, V = np.linalg.eigh(As)
    if ev[0] <= ev[-1] * 1e-14:
        return None
    inv = (V / ev) @ V.T
    return inv / np.outer(sc, sc) * (fit.rss / dof)


def _flags(fit, cov, w, only=None):
    """``{mode index: reason}`` of the modes to drop (of mode ``only`` alone if given)."""
    prob = fit.prob
    lo, hi = prob.bounds(fit.x, 1.0)
    o = 1 if prob.fit_delay else 0
    tau, k, wn, z, d = prob.unpack(fit.x)
    out = {}
    for i in range(k.size):
        if only is not None and i != only:
            continue
        j = o + 3 * i
        for jj, name in ((j + 1, "wn_rad_s"), (j + 2, "zeta")):
            if fit.x[jj] <= lo[jj] + 1e-6 or fit.x[jj] >= hi[jj] - 1e-6:
                out[i] = f"{name} at the bound of its search range"
        # below the band only k·wn² is seen; far above it the feedthrough's part
        if i not in out and wn[i] < 0.9 * w[0]:
            out[i] = "below the band"
        elif i not in out and wn[i] > 1.5 * w[-1]:
            out[i] = "above the band (the feedthrough's part)"
    if cov is not None:
        sd = np.sqrt(np.abs(np.diag(cov)))
        for i in range(k.size):
            j = o + 3 * i
            if i in out:
                continue
            if 1.96 * sd[j] >= abs(k[i]):
                out[i] = "k not determined (95 % interval contains 0)"
            elif 1.96 * sd[j + 1] > 1.0 or 1.96 * sd[j + 2] > 2.0:
                out[i] = "wn/zeta not determined by the data"
    elif k.size > 1:
        pass  # singular: the cancelling test below usually names the culprits
    # cancelling pairs: each mode's response large, their sum small
    s = 1j * w[:, None]
    N = k * wn * wn / (s * s + 2 * z * wn * s + wn * wn)
    peak = np.max(np.abs(N), axis=0)
    gmax = float(np.max(np.abs(N.sum(axis=1) + d)))
    for i in range(k.size):
        for j in range(i + 1, k.size):
            if only is not None and only not in (i, j):
                continue
            small = min(peak[i], peak[j])
            if small > gmax and np.max(np.abs(N[:, i] + N[:, j])) < 0.25 * small:
                out.setdefault(i, "cancels another mode")
                out.setdefault(j, "cancels another mode")
    return out


def _without(fit, drop, delay_max_s, feedthrough=None):
    """Refit of ``fit`` without the modes ``drop`` (and with/without ``d``)."""
    prob = fit.prob
    ft = prob.feedthrough if feedthrough is None else feedthrough
    keep = [m for i, m in enumerate(fit.modes) if i not in drop]
    if not keep:
        return None
    p2 = prob if ft == prob.feedthrough else ModalProblem(prob.w, np.exp(prob.logH), prob.wt,
                                                          prob.fit_delay, ft)
    return _solve(p2, p2.pack(fit.tau, keep, fit.d), delay_max_s, _ITER_STEP * 3)


def _prune(fit, w, n_res, delay_max_s, dropped):
    """Drop flagged modes and refit until none is flagged (records them in ``dropped``)."""
    for _ in range(6):
        flags = _flags(fit, covariance(fit, n_res), w)
        if len(flags) >= len(fit.modes):  # keep one mode, the largest: the plant
            flags.pop(int(np.argmax([abs(m[0]) for m in fit.modes])), None)
        if not flags:
            return fit
        # a cancelling pair goes together; otherwise one mode at a time (the others may be
        # determined once it is gone)
        pair = [i for i, why in flags.items() if why.startswith("cancels")]
        drop = set(pair[:2]) if pair else {next(iter(flags))}
        for i in sorted(drop):
            k, wn, z = fit.modes[i]
            dropped.append({"k": k, "wn_rad_s": wn, "zeta": z, "reason": flags[i]})
        new = _without(fit, drop, delay_max_s)
        if new is None:
            return fit
        fit = new
    return fit


# ---------------------------------------------------------------------- the growth

def grow(w, H, wt, sigma, fit_delay, tau, modes, n_modes, delay_max_s, max_modes):
    """Grow the single-mode fit ``(tau, modes)`` into the modal fit.

    Parameters
    ----------
    w, H, wt : numpy.ndarray
        The band's frequencies (rad/s), response and weights.
    sigma : numpy.ndarray
        Noise level of each point (:func:`noise_sd`).
    fit_delay : bool
        Whether ``tau`` is fitted.
    tau : float
        Delay of the start (s).
    modes : list of (k, wn, zeta)
        The start's mode(s).
    n_modes : int or "auto"
        Modes wanted: a number (kept unless a check drops them), or ``"auto"``.
    delay_max_s : float
        Upper bound of ``tau``.
    max_modes : int
        Modes at most.

    Returns
    -------
    (_Fit, dict)
        The fit, and the order selection's record (``history``, ``dropped``, ``noise``).
    """
    auto = n_modes == "auto"
    target = max_modes if auto else int(n_modes)
    n_res = 2 * w.size
    prob1 = ModalProblem(w, H, wt, fit_delay, False)
    fit = _solve(prob1, prob1.pack(tau, modes), delay_max_s, 0)

    def chi2(f):
        """Σ|r_i|²/sigma_i² of the unweighted residual: expectation n_res − p at the noise."""
        r = f.prob.complex_residual(f.x)
        return float(np.sum(np.abs(r) ** 2 / sigma ** 2))

    def record(f, why):
        r = f.prob.complex_residual(f.x)
        return {"n_modes": len(f.modes), "feedthrough": f.prob.feedthrough,
                "rms_log_error": float(np.sqrt(np.mean(np.abs(r) ** 2))),
                "bic": f.bic(n_res), "chi2_per_dof": chi2(f) / max(n_res - f.n_params, 1),
                "step": why}

    history = [record(fit, "start")]
    dropped, avoid = [], []
    probd = ModalProblem(w, H, wt, fit_delay, True)
    for _round in range(2):  # grow; drop what the checks flag; grow again avoiding it
        n_before = len(dropped)
        fit = _grow_loop(fit, probd, w, H, sigma, auto, target, max_modes, delay_max_s, n_res,
                         chi2, history, record, avoid)
        if len(fit.modes) > 1 or fit.prob.feedthrough:
            fit = _solve(fit.prob, fit.x, delay_max_s, _ITER_FINAL)
            fit = _prune(fit, w, n_res, delay_max_s, dropped)
        if len(dropped) == n_before:
            break
        avoid += [m["wn_rad_s"] for m in dropped[n_before:]]
        history.append(record(fit, "flagged modes dropped"))
    if fit.prob.feedthrough:
        fit = _settle_feedthrough(fit, n_res, delay_max_s)
    if len(fit.modes) > 1 or fit.prob.feedthrough:
        history.append(record(fit, "final"))
    return fit, {"criterion": "BIC" if auto else f"{target} modes requested", "history": history,
                 "dropped": dropped, "noise_rms_log": float(np.sqrt(np.mean(2 * sigma ** 2))),
                 "chi2_per_dof": chi2(fit) / max(n_res - fit.n_params, 1)}


def _grow_loop(fit, probd, w, H, sigma, auto, target, max_modes, delay_max_s, n_res, chi2,
               history, record, avoid):
    """Add modes to ``fit`` one at a time (see :func:`grow`); returns the last kept fit."""
    for step in range(2 * max_modes + 2):  # each pass adds a mode or stops
        if len(fit.modes) >= target:
            break
        if auto and chi2(fit) <= NOISE_RATIO * (n_res - fit.n_params):
            history[-1]["stop"] = "residual at the noise level"
            break
        best = None
        for wi, seed in _seeds(fit, w, H, sigma, _N_CANDIDATES, avoid):
            x0 = probd.pack(fit.tau, fit.modes + [seed], fit.d)
            f = _solve(probd, x0, delay_max_s, _ITER_STEP, free=_local_free(probd, x0, seed[1]))
            if _flags(f, None, w, only=len(f.modes) - 1):
                avoid.append(wi)
                continue  # the new mode went to a bound or cancels another: not a mode
            if best is None or f.bic(n_res) < best.bic(n_res):
                best = f
            if best.bic(n_res) < fit.bic(n_res):
                break  # the largest peak gave a better model: no need for the others
            avoid.append(wi)
        if best is None:
            history[-1]["stop"] = "no candidate peak left"
            break
        better = best.bic(n_res) < fit.bic(n_res) if auto else best.rss < fit.rss
        if not better:
            history[-1]["stop"] = ("no further mode lowers the BIC" if auto else
                                   "no further mode lowers the cost")
            break
        fit = best
        if len(fit.modes) % 4 == 0:
            fit = _solve(fit.prob, fit.x, delay_max_s, _ITER_POLISH)
        history.append(record(fit, "mode added"))
    return fit


def _local_free(prob, x, wn_new):
    """The parameters a new mode at ``wn_new`` is refined with: its own, those of the modes
    within ±15 % of its frequency, ``tau`` and ``d``."""
    tau, k, wn, z, d = prob.unpack(x)
    o = 1 if prob.fit_delay else 0
    free = np.zeros(len(x), dtype=bool)
    if prob.fit_delay:
        free[0] = True
    if prob.feedthrough:
        free[-1] = True
    for i in range(k.size):
        if abs(math.log(wn[i] / wn_new)) < 0.15 or i == k.size - 1:
            free[o + 3 * i:o + 3 * i + 3] = True
    return free


def _settle_feedthrough(fit, n_res, delay_max_s):
    """Drop ``d`` when not significant (``|d| <= 2·se``, or a lower BIC without it)."""
    if not fit.prob.feedthrough:
        return fit
    cov = covariance(fit, n_res)
    se = math.sqrt(abs(cov[-1, -1])) if cov is not None else math.inf
    alt = _without(fit, set(), delay_max_s, feedthrough=False)
    if alt is None:
        return fit
    alt = _solve(alt.prob, alt.x, delay_max_s, _ITER_FINAL)
    if abs(fit.d) <= 2.0 * se or alt.bic(n_res) <= fit.bic(n_res):
        return alt
    return fit
