"""Modal identification with an automatic number of modes (docs/model.md#plant-identification).

The model is ``G(s) = e^(−s·tau)·(Σ_i k_i·wn_i²/(s² + 2·zeta_i·wn_i·s + wn_i²) + d)``; its
parameter vector ``x = [tau?, (k, ln wn, ln zeta) per mode, d?]``. From the single-mode fit:

* **Orders.** For ``n = 2, 3, …`` two kinds of start are refined briefly (25
  Levenberg–Marquardt steps): the vector fit of order ``n`` (:mod:`.plant_fit_vf`; all poles
  at once, with the delay of its own search and with the previous order's), and the previous
  order's fit with a mode seeded at the residual's largest peak (``|r_i|²/sigma_i²``
  smoothed over 7 points; a Sanathanan–Koerner fit of one mode to what the model misses on
  the points within ±2 % of the peak), and at its second-largest too when the previous
  order lowered the RSS by less than 3 %. The starts race (in threads): after 3 steps, one
  whose cost is above 10× the lowest is given up. The lower cost is the order's fit; one
  with a mode on a bound or cancelling another is no candidate, but when it beats every
  clean fit so far, its refit with that mode dropped (the pair merged) is.
* **Refine.** Levenberg–Marquardt on the weighted complex log residual. It works on the
  normal equations (a p×p solve per step), formed in blocks of rows: one product of a tall
  matrix, or a tall SVD or QR, is what multi-threaded BLAS makes 10–100× slower on a loaded
  machine. The residual and Jacobian are arrays over (mode, frequency); the Jacobian reuses
  the residual's terms and is stored transposed and complex, so that its float view is the
  real-stacked matrix and one product gives ``JᵀJ`` and ``Jᵀr``.
* **Order.** With ``n_modes="auto"`` the order with the lowest Bayesian information
  criterion of the weighted residual, ``BIC = 2N·ln(RSS/2N) + p·ln(2N)`` (2N real residuals,
  p parameters), wins; the scan stops at an order whose residual is at the measurement's
  noise level, ``chi² = Σ|r_i|²/sigma_i² <= 1.3·(2N − p)`` (:func:`noise_sd`), after 3
  orders without a lower BIC, or at 18 modes. The feed-through ``d`` (modes above the band)
  comes with the second mode and is dropped at the end when the BIC without it is as low.
  The chosen fit is polished (up to 300 steps, again after the checks); the first polish
  ends early when two modes cancel, which the checks then merge, or once 20 steps lower the
  cost by less than ``0.5·s²`` (``s² = RSS/(2N − p)``). The last polish has converged when a
  step lowers the cost by less than 1e-9 of itself or 20 steps by less than ``0.25·s²``
  (:func:`_creep_stop`).
* **Checks.** A mode on a bound of the search box is dropped, two modes that cancel (their
  summed response below a quarter of either's while each exceeds the whole model's peak) are
  merged into one, and the rest refitted. A mode whose parameters the data do not determine on their own
  (95 % interval of ``k`` containing 0, of ``wn`` or ``zeta`` wider than a factor e or e²
  either way; outside the band; nearly cancelling a smaller one) is dropped when the BIC
  without it is lower — correlated modes (a real pole just above the band, the feed-through)
  have wide marginal intervals and may still be needed. Then backward elimination: the two
  weakest modes are removed in turn when that lowers the BIC.

:func:`covariance` gives the full covariance ``s²·(JᵀJ)⁻¹`` of the physical parameters.
"""
from __future__ import annotations

import math
import threading

import numpy as np

#: the noise test: the residual is "at the noise level" when ``Σ|r_i|²/sigma_i²`` is below
#: this multiple of its expectation ``2N − p``.
NOISE_RATIO = 1.3
#: a modal fit replaces the single mode only when its rms log error is below this fraction of
#: the single mode's: a Welch estimate of one mode, whose smooth bias the noise level from
#: second differences does not see, otherwise gets four modes for 5 % less error
MODAL_GAIN_MIN = 0.8
#: the order ``n_modes="auto"`` scans up to (and the stated limit, and the band's points): on
#: 24 rounding-level perturbations of the CubeSpec channel (7 resonances and an anti-resonance
#: over 0.8-3000 Hz) a limit of 16 left the whole-band rms log error above 0.15 in 5, 18 in 3
AUTO_MAX_MODES = 18
#: orders scanned past the lowest BIC before the scan stops
_BIC_PATIENCE = 3
#: Levenberg–Marquardt iterations: refits after a drop, final polish; per scanned order
_ITER_STEP, _ITER_FINAL = 20, 300
_ITER_SCAN, _FTOL_SCAN = 25, 1e-7
#: the scan's starts race: after this many steps a start whose cost is above this multiple of
#: the lowest is dropped (over the CubeSpec channel, 8 perturbed copies of it, its band to
#: 1.1 kHz and the synthetic plants of the tests, an order's winner was at most 4.8x the
#: leader after 3 steps; the race saves ~7 % of the scan's steps, ~17 % on CubeSpec)
_RACE_STEPS, _RACE_RATIO = 3, 10.0
#: steps between the polish's looks for a cancelling pair (see :func:`_cancelling`)
_STOP_EVERY = 20
#: the refinement before the checks stops, and the last polish has converged, when 20 steps
#: lower the cost by less than this many ``s²`` (see :func:`_creep_stop`)
_CREEP_CHECKS, _CREEP_FINAL = 0.5, 0.25
#: modes backward elimination tries to remove (the weakest first)
_ELIMINATE_TRIES = 2
#: an order "stalls" when its RSS is above this fraction of the order before's (tested from
#: order 3 on); the next order then also starts from a mode at the residual's second peak
_STALL_RATIO = 0.97
#: the scan's fits that the checks may be run on, the lowest BIC first (see :func:`grow`)
_CHECKED_FITS = 3
#: threads that refine an order's starts at once (at most the CPUs)
_SCAN_THREADS = 2
#: order of the vector fits that choose the delay of the vector-fitting starts
_VF_DELAY_ORDER = 8


# ---------------------------------------------------------------------- the model

class _Cancelled(Exception):
    """A computation on a :class:`ModalProblem` whose result is no longer wanted."""


class _Point:
    """The model at one parameter vector: weighted complex residual ``r``, its cost
    ``Σ|r|²``, and the mode terms (over mode, frequency) that the Jacobian reuses."""

    __slots__ = ("x", "k", "wn", "z", "Q", "G", "r", "cost")

    def __init__(self, x, k, wn, z, Q, G, r, cost):
        self.x, self.k, self.wn, self.z, self.Q, self.G, self.r, self.cost = (
            x, k, wn, z, Q, G, r, cost)


class ModalProblem:
    """Weighted complex log residual of the modal model and its analytic Jacobian.

    ``w`` (rad/s) and ``H`` are the points of the fit band, ``wt`` their weights; ``fit_delay``
    and ``feedthrough`` say whether ``tau`` and ``d`` are in the parameter vector.
    """

    def __init__(self, w, H, wt, fit_delay, feedthrough):
        self.w = w
        self.s = 1j * w
        self.s2 = self.s * self.s
        self.w2 = w * w
        self.logH = np.log(H)
        self.logH_re = self.logH.real.copy()
        self.phase_ref = self.logH.imag.copy()
        self.wt = wt
        self.fit_delay = bool(fit_delay)
        self.feedthrough = bool(feedthrough)
        self._local = threading.local()  # the Jacobian's buffer, one per thread (see _scan)
        self._row_cache = {}
        self.cancelled = False  # set from another thread: the next :meth:`point` raises

    def copy(self) -> "ModalProblem":
        """The same problem with its own buffers and cancel flag."""
        new = object.__new__(ModalProblem)
        new.__dict__.update(self.__dict__)
        new._local, new.cancelled = threading.local(), False
        return new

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

    def point(self, x) -> "_Point":
        """The weighted complex residual at ``x`` and the terms its Jacobian reuses.

        Arrays run over (mode, frequency), so a mode's terms are contiguous rows. The modes
        enter as ``Q = wn²/D = wn²·conj(D)/|D|²`` from the real and imaginary parts of ``D``
        (numpy's complex division is a scalar loop, ~1.5x slower here); sums over the
        modes are ``einsum`` loops (a product with ``k`` would be a BLAS call, threaded and
        slow on a busy machine), and ``log G`` comes from ``|G|²`` and ``arctan2`` (the
        complex log is ~5x slower near ``|G| = 1``)."""
        if self.cancelled:
            raise _Cancelled
        tau, k, wn, z, d = self.unpack(x)
        wn2 = wn * wn
        a = np.subtract.outer(wn2, self.w2)
        b = np.multiply.outer(2.0 * z * wn, self.w)
        f = a * a
        f += b * b
        np.divide(wn2[:, None], f, out=f)
        Q = np.empty((k.size, self.w.size), dtype=complex)
        np.multiply(a, f, out=Q.real)
        np.multiply(b, f, out=Q.imag)
        np.negative(Q.imag, out=Q.imag)
        G = np.einsum("i,ij->j", k, Q.view(float)).view(complex)
        G += d
        Gr, Gi = G.real, G.imag
        r = np.empty(self.w.size, dtype=complex)
        rv = r.view(float)
        re, im = rv[0::2], rv[1::2]
        np.multiply(Gr, Gr, out=re)
        re += Gi * Gi
        np.log(re, out=re)
        np.subtract(self.logH_re, 0.5 * re, out=re)
        np.arctan2(Gi, Gr, out=im)
        np.subtract(self.phase_ref + tau * self.w, im, out=im)
        im += math.pi  # phase error wrapped to [−pi, pi)
        np.mod(im, 2.0 * math.pi, out=im)
        im -= math.pi
        r *= self.wt
        return _Point(x, k, wn, z, Q, G, r, float(rv @ rv))

    def _rows(self, m):
        """Index in ``x`` of each row of :meth:`_jac_rows` (``m`` modes)."""
        o = 1 if self.fit_delay else 0
        rows = [0] if self.fit_delay else []
        for j in range(3):  # all k, then all ln wn, then all ln zeta
            rows += [o + 3 * i + j for i in range(m)]
        if self.feedthrough:
            rows.append(o + 3 * m)
        return np.asarray(rows)

    def _jac_rows(self, pt, with_r=False):
        """Transposed complex Jacobian of the weighted residual at the point ``pt``, its rows
        grouped by kind (delay, the modes' ``k``, ``ln wn``, ``ln zeta``, feed-through; then
        ``pt.r`` if ``with_r``) so that each kind is one contiguous block; and the index in
        ``x`` of each row. Its float view's rows are real-stacked Jacobian columns. The array
        is a buffer of the problem (of the calling thread), overwritten by the next call."""
        k, Q = pt.k, pt.Q
        m, n = k.size, self.w.size
        p = len(pt.x)
        buf = getattr(self._local, "buf", None)
        if buf is None or buf.shape[0] < p + 1:
            buf = self._local.buf = np.empty((p + 1, n), dtype=complex)
        Jt = buf[:p + bool(with_r)]
        o = 1 if self.fit_delay else 0
        iG = self.wt / pt.G
        if with_r:
            Jt[-1] = pt.r
        if self.fit_delay:
            np.multiply(self.s, self.wt, out=Jt[0])
        # d/dk = −Q/G. With U = k·Q/G and P = U·Q: d/d ln zeta = U·(2·zeta·wn·s)/D
        # = j·(2·zeta·w/wn)·P and, as (2·zeta·wn·s + 2·wn²)/D = 1 + (wn² − s²)/D,
        # d/d ln wn = d/d ln zeta + 2·(P − U)
        dk, dw, dz = Jt[o:o + 3 * m].reshape(3, m, n)
        np.multiply(Q, -iG, out=dk)
        U = dk * (-k)[:, None]
        np.multiply(U, Q, out=dw)  # P
        # j·c·P on the float views: (−c·Im P, c·Re P), no complex factor array
        c = (2.0 * pt.z / pt.wn)[:, None] * self.w
        Pv, zv = dw.view(float), dz.view(float)
        np.multiply(Pv[:, 1::2], c, out=zv[:, 0::2])
        np.negative(zv[:, 0::2], out=zv[:, 0::2])
        np.multiply(Pv[:, 0::2], c, out=zv[:, 1::2])
        dw -= U
        dw *= 2.0
        dw += dz
        if self.feedthrough:
            np.negative(iG, out=Jt[p - 1])
        if m not in self._row_cache:
            self._row_cache[m] = self._rows(m)
        return Jt, self._row_cache[m]

    def normal(self, pt, free=None):
        """``(JᵀJ, Jᵀr)`` of the real-stacked weighted residual at the point ``pt``, over
        the parameters ``free`` (bool mask; default all), in the order of ``x``."""
        Jt, rows = self._jac_rows(pt, with_r=True)
        if free is not None and not np.all(free):
            keep = free[rows]
            Jt = Jt[np.append(keep, True)]
            pos = np.cumsum(free) - 1
            rows = pos[rows[keep]]
        B = _normal_t(Jt)
        inv = np.argsort(rows)
        return B[:-1, :-1][np.ix_(inv, inv)], B[:-1, -1][inv]

    def jac_t(self, pt) -> np.ndarray:
        """Transposed complex Jacobian of the weighted residual at the point ``pt``
        (``len(x) × N``, rows in the order of ``x``; a new array)."""
        Jt, rows = self._jac_rows(pt)
        return Jt[np.argsort(rows)]

    def residual(self, x) -> np.ndarray:
        """Weighted residual as a real vector: real parts, then imaginary parts."""
        r = self.point(x).r
        return np.concatenate([r.real, r.imag])

    def jac(self, x) -> np.ndarray:
        """Jacobian of :meth:`residual` (``2N × len(x)``)."""
        Jt = self.jac_t(self.point(x))
        return np.concatenate([Jt.real.T, Jt.imag.T], axis=0)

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


def _normal_t(Jt):
    """The normal matrix ``V·Vᵀ`` of the float view ``V`` of a C-contiguous complex ``Jt``
    (``p × N``): ``V`` is ``p × 2N`` with the real and imaginary parts interleaved, so its
    rows are those of the real-stacked matrix and no stacked copy is made. With the residual
    as the last row of ``Jt`` the last column is ``Jᵀr`` (no matrix-vector product).

    One product, which :func:`grow` runs on one BLAS thread: on several, on a loaded 2-core
    machine, a 3840 × 46 product took 117 ms instead of 0.7 ms (the threads wait for each
    other); on one it takes 0.43 ms where a sum over single-threaded blocks of columns took
    0.73 ms."""
    V = Jt.view(float)
    return V @ V.T


class _Fit:
    """One modal fit: the problem, its parameters and weighted cost ``RSS = Σ r²``."""

    def __init__(self, prob, x, rss, converged, nit):
        self.prob, self.x, self.rss, self.converged, self.nit = prob, x, rss, converged, nit
        self.refits = {}  # (dropped modes, feed-through) -> :func:`_without`'s refit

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


def levenberg_marquardt(prob, x0, lo, hi, free=None, max_iter=100, ftol=1e-10, stop=None):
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
    stop : callable, optional
        ``stop(x)``, asked every :data:`_STOP_EVERY` steps: ``True`` ends the iteration there
        (not converged).

    Returns
    -------
    (numpy.ndarray, float, bool, int)
        The parameters, their weighted cost ``Σ r²``, whether the relative-decrease test
        stopped the iteration (``False``: iteration limit), the number of steps.
    """
    lm = _LM(prob, x0, lo, hi, free)
    lm.run(max_iter, ftol, stop)
    return lm.x, lm.cost, lm.converged, lm.it


class _LM:
    """The state of one :func:`levenberg_marquardt` iteration, so that it can be continued
    (:meth:`run` again with a higher step limit takes exactly the steps one longer run
    would have)."""

    def __init__(self, prob, x0, lo, hi, free=None):
        self.prob, self.lo, self.hi = prob, lo, hi
        self.x = np.clip(np.asarray(x0, dtype=float), lo, hi)
        self.every = free is None or bool(np.all(free))
        self.free = np.ones(self.x.size, dtype=bool) if free is None else free
        self.pt = prob.point(self.x)
        self.cost = self.pt.cost
        self.lam = 1e-3
        self.converged = False
        self.it = 0
        self.done = not math.isfinite(self.cost)
        if self.done:
            self.cost = math.inf

    def run(self, max_iter, ftol, stop=None):
        """Steps until ``max_iter`` in all, the relative-decrease test ``ftol``, no descent
        step, or ``stop``; returns ``self``."""
        prob, lo, hi, free = self.prob, self.lo, self.hi, self.free
        x, pt, cost, lam = self.x, self.pt, self.cost, self.lam
        while not self.done and self.it < max_iter:
            A, g = prob.normal(pt, None if self.every else free)
            dA = np.diag(A)
            dg = np.maximum(dA, 1e-12 * max(float(dA.max()), 1e-300))
            stepped = False
            while lam < 1e12:
                M = A.copy()
                M.flat[::M.shape[0] + 1] += lam * dg
                try:
                    step = np.linalg.solve(M, -g)
                except np.linalg.LinAlgError:
                    lam *= 10.0
                    continue
                xn = x.copy()
                xn[free] += step
                xn = np.clip(xn, lo, hi)
                ptn = prob.point(xn)
                cn = ptn.cost
                if math.isfinite(cn) and cn < cost:
                    stepped = True
                    break
                lam *= 4.0
            if not stepped:
                # no descent step left: a (local) minimum within the box
                self.converged = self.done = True
                break
            self.it += 1
            rel = (cost - cn) / cost
            x, pt, cost = xn, ptn, cn
            lam = max(lam / 3.0, 1e-12)
            if rel < ftol:
                self.converged = self.done = True
                break
            if stop is not None and self.it % _STOP_EVERY == 0 and stop(x):
                self.done = True
                break
        self.x, self.pt, self.cost, self.lam = x, pt, cost, lam
        return self


def _solve(prob, x0, delay_max_s, max_iter, free=None, ftol=1e-10, stop=None):
    lo, hi = prob.bounds(x0, delay_max_s)
    x, rss, conv, it = levenberg_marquardt(prob, x0, lo, hi, free=free, max_iter=max_iter,
                                           ftol=ftol, stop=stop)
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
    A = fit.prob.normal(fit.prob.point(fit.x))[0]
    if not np.all(np.isfinite(A)):
        return None
    sc = np.sqrt(np.diag(A))
    if np.any(sc == 0):
        return None
    As = A / np.outer(sc, sc)
    ev = np.linalg.eigvalsh(As)
    if ev[0] <= ev[-1] * 1e-14:
        return None
    inv = np.linalg.inv(As)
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
    # the pair's sum at each mode's own peak is a lower bound of its maximum: only pairs small
    # at both peaks are summed over the band
    at = np.argmax(np.abs(N), axis=0)
    Np = N[at]  # Np[a, j]: mode j at the peak of mode a
    for i in range(k.size):
        for j in range(i + 1, k.size):
            if only is not None and only not in (i, j):
                continue
            small = min(peak[i], peak[j])
            if (abs(Np[i, i] + Np[i, j]) < 0.25 * small and abs(Np[j, i] + Np[j, j]) < 0.25 * small
                    and np.max(np.abs(N[:, i] + N[:, j])) < 0.25 * small):
                # larger than the whole model: surely an artefact; else the BIC decides
                why = "cancels another mode" if small > gmax else "nearly cancels another mode"
                for m in (i, j):
                    if _hard(why) or m not in out:
                        out[m] = why
    return out


def _cancelling(prob, x, w):
    """Whether two modes of ``x`` cancel (the hard flag of :func:`_flags`). Such a pair walks
    off with ever larger opposite gains (together they mimic a residue with an ``s`` term,
    which one mode lacks) at a slowly falling cost; the checks merge it, so polishing it
    further is wasted."""
    return any(why.startswith("cancels") for why in _flags(_Fit(prob, x, math.inf, False, 0),
                                                            None, w).values())


def _without(fit, drop, delay_max_s, feedthrough=None):
    """Refit of ``fit`` without the modes ``drop`` (and with/without ``d``); kept with ``fit``,
    as backward elimination often tries the mode the checks tried."""
    prob = fit.prob
    ft = prob.feedthrough if feedthrough is None else feedthrough
    key = (frozenset(drop), ft)
    if key in fit.refits:
        return fit.refits[key]
    keep = [m for i, m in enumerate(fit.modes) if i not in drop]
    if not keep:
        return None
    p2 = prob if ft == prob.feedthrough else ModalProblem(prob.w, np.exp(prob.logH), prob.wt,
                                                          prob.fit_delay, ft)
    new = _solve(p2, p2.pack(fit.tau, keep, fit.d), delay_max_s, _ITER_STEP * 2, ftol=1e-8)
    fit.refits[key] = new
    return new


def _hard(reason):
    """A flag that drops the mode whatever the fit loses: on a bound of the box, cancelling."""
    return "bound" in reason or reason.startswith("cancels")


def _merged(fit, pair):
    """``fit`` with the first mode of ``pair`` replaced by one mode for both (their summed gain,
    mean frequency and damping): a cancelling pair stands for one feature of the response."""
    i, j = pair
    modes = fit.modes
    (ki, wi, zi), (kj, wj, zj) = modes[i], modes[j]
    modes[i] = (ki + kj, math.sqrt(wi * wj), math.sqrt(zi * zj))
    return _Fit(fit.prob, fit.prob.pack(fit.tau, modes, fit.d), fit.rss, fit.converged, fit.nit)


def _prune(fit, w, n_res, delay_max_s, dropped, max_rounds=12, hard_only=False):
    """Drop flagged modes and refit (records them in ``dropped``).

    A mode on a bound of the box or cancelling another goes whatever the fit loses. A mode
    only *weakly determined* (its own interval, or outside the band) goes when the refit
    without it has a BIC at least as low: its marginal interval is wide when it is correlated
    with others (a real pole just above the band and the feed-through), and then the data may
    still need it. Such a mode, kept, is not tested again. ``hard_only``: the first kind only.
    """
    kept = []  # wn of soft-flagged modes the BIC kept
    for _ in range(max_rounds):
        flags = _flags(fit, None if hard_only else covariance(fit, n_res), w)
        flags = {i: why for i, why in flags.items() if _hard(why) or not hard_only
                 and not any(abs(fit.modes[i][1] / u - 1) < 0.01 for u in kept)}
        if len(flags) >= len(fit.modes):  # keep one mode, the largest: the plant
            flags.pop(int(np.argmax([abs(m[0]) for m in fit.modes])), None)
        if not flags:
            return fit
        # a cancelling pair goes together; otherwise one mode at a time (the others may be
        # determined once it is gone), the hard cases first
        pair = [i for i, why in flags.items() if "cancels" in why]
        hard = [i for i, why in flags.items() if _hard(why)]
        drop = set(pair[:2]) if pair else {hard[0] if hard else next(iter(flags))}
        new = _without(_merged(fit, pair[:2]) if len(pair) >= 2 else fit,
                       {pair[1]} if len(pair) >= 2 else drop, delay_max_s)
        if new is None:
            return fit
        if not hard and new.bic(n_res) > fit.bic(n_res):
            kept += [fit.modes[i][1] for i in drop]
            continue
        for i in sorted(drop):
            k, wn, z = fit.modes[i]
            dropped.append({"k": k, "wn_rad_s": wn, "zeta": z, "reason": flags[i]})
        fit = new
    return fit


def _eliminate(fit, n_res, delay_max_s, dropped, tries=_ELIMINATE_TRIES):
    """Backward elimination: the ``tries`` modes that contribute least (``Σ|term_i/G|²``) are
    removed in turn, each for good when the refit without it has a lower BIC. A mode fitted to
    a few noisy points, or left where an order's start put it, goes this way."""
    for _ in range(tries):
        if len(fit.modes) < 2:
            return fit
        prob = fit.prob
        tau, k, wn, z, D, N, G = prob._parts(fit.x)
        share = np.sum(np.abs(N / G[:, None]) ** 2 * (prob.wt ** 2)[:, None], axis=0)
        i = int(np.argmin(share))
        new = _without(fit, {i}, delay_max_s)
        if new is None or new.bic(n_res) >= fit.bic(n_res):
            return fit
        kk, ww, zz = fit.modes[i]
        dropped.append({"k": kk, "wn_rad_s": ww, "zeta": zz,
                        "reason": "a lower BIC without it (backward elimination)"})
        fit = new
    return fit


# ---------------------------------------------------------------------- the order scan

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
    import os
    from concurrent.futures import ThreadPoolExecutor

    from threadpoolctl import threadpool_limits

    # one BLAS thread: the products are small (tens × a few thousand), and OpenBLAS threads
    # from ~10⁴ elements, where on a loaded 2-core machine its threads wait for each other.
    # The scan's starts run in threads instead: numpy's loops over (mode, frequency) arrays
    # release the GIL, and each start's refinement is independent of the others'.
    cpus = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    workers = min(_SCAN_THREADS, cpus or 1)
    with threadpool_limits(limits=1, user_api="blas"), \
            ThreadPoolExecutor(max_workers=workers) as pool:
        return _grow(w, H, wt, sigma, fit_delay, tau, modes, n_modes, delay_max_s, max_modes,
                     pool, workers > 1)


def _grow(w, H, wt, sigma, fit_delay, tau, modes, n_modes, delay_max_s, max_modes, pool,
          speculate):
    from .plant_fit_vf import start as vf_start

    auto = n_modes == "auto"
    target = min(max_modes, AUTO_MAX_MODES) if auto else int(n_modes)
    n_res = 2 * w.size
    prob1 = ModalProblem(w, H, wt, fit_delay, False)
    fit = _solve(prob1, prob1.pack(tau, modes), delay_max_s, 0)

    def chi2(f):
        """Σ|r_i|²/sigma_i² of the unweighted residual: expectation n_res − p at the noise."""
        r = f.prob.complex_residual(f.x)
        return float(np.sum(np.abs(r) ** 2 / sigma ** 2))

    def at_noise(f):
        return chi2(f) <= NOISE_RATIO * (n_res - f.n_params)

    def record(f, why):
        r = f.prob.complex_residual(f.x)
        return {"n_modes": len(f.modes), "feedthrough": f.prob.feedthrough,
                "rms_log_error": float(np.sqrt(np.mean(np.abs(r) ** 2))),
                "bic": f.bic(n_res), "chi2_per_dof": chi2(f) / max(n_res - f.n_params, 1),
                "step": why}

    history = [record(fit, "start")]
    fit1 = fit
    dropped, ranked = [], [fit]
    if auto and at_noise(fit):
        history[-1]["stop"] = "residual at the noise level"
    else:
        ranked = _scan(fit, w, H, wt, sigma, fit_delay, auto, target, delay_max_s, n_res,
                       at_noise, history, record, vf_start, pool)
        fit = ranked[0]
    if len(fit.modes) > 1 or fit.prob.feedthrough:

        def checked(f, refine):
            out = []
            if refine:
                f = _solve(f.prob, f.x, delay_max_s, _ITER_FINAL,
                           stop=_creep_stop(f.prob, n_res, f.rss, _CREEP_CHECKS, w))
            f = _prune(f, w, n_res, delay_max_s, out)
            if auto:
                f = _eliminate(f, n_res, delay_max_s, out)
            return f, out

        def checked_both(scanned):
            # the checks on the scan's fit itself run beside those on its refinement, on a
            # copy of the problem that can be cancelled: they are needed only when the
            # refinement walked into degenerate modes (a cancelling pair, a bound) and
            # dropping them lost more than it had gained
            alt_prob = scanned.prob.copy()
            alt_fit = _Fit(alt_prob, scanned.x, scanned.rss, scanned.converged, scanned.nit)
            alt_job = pool.submit(checked, alt_fit, False) if speculate else None
            taken = False
            try:
                f, out = checked(scanned, True)
                if f.bic(n_res) > scanned.bic(n_res):
                    taken = True
                    alt, alt_out = alt_job.result() if alt_job else checked(alt_fit, False)
                    if alt.bic(n_res) < f.bic(n_res):
                        f, out = alt, alt_out
            finally:
                alt_prob.cancelled = not taken  # also when the refinement's checks raise
            return f, out

        fit, out = checked_both(fit)
        for other in ranked[1:_CHECKED_FITS] if auto else []:
            # the checks cost the best fit more than the BIC it had over the next one (a
            # cancelling pair merged, its refit cascading into more drops): the next one's
            if fit.bic(n_res) <= other.bic(n_res):
                break
            f, o = checked_both(other)
            if f.bic(n_res) < fit.bic(n_res):
                fit, out = f, o
        dropped += out
        if dropped:
            history.append(record(fit, "flagged modes dropped"))
    if fit.prob.feedthrough:
        fit = _settle_feedthrough(fit, n_res, delay_max_s)
    if len(fit.modes) > 1 or fit.prob.feedthrough:
        prob = fit.prob
        stop = _creep_stop(prob, n_res, fit.rss, _CREEP_FINAL)
        fit = _solve(prob, fit.x, delay_max_s, _ITER_FINAL, ftol=1e-9, stop=stop)  # after refits
        fit.converged = fit.converged or stop.crept
        history.append(record(fit, "final"))
        if auto and history[-1]["rms_log_error"] > MODAL_GAIN_MIN * history[0]["rms_log_error"]:
            # the modes fit what is left of the one mode only marginally: bias of the
            # estimate (leakage, calibration), not resonances — the single mode stays
            history.append({**history[0], "step": f"single mode kept: the modal fit's rms log "
                            f"error is above {MODAL_GAIN_MIN:g} x the single mode's"})
            fit = fit1
    return fit, {"criterion": "BIC" if auto else f"{target} modes requested", "history": history,
                 "dropped": dropped, "noise_rms_log": float(np.sqrt(np.mean(2 * sigma ** 2))),
                 "chi2_per_dof": chi2(fit) / max(n_res - fit.n_params, 1)}


def _scan(fit1, w, H, wt, sigma, fit_delay, auto, target, delay_max_s, n_res, at_noise, history,
          record, vf_start, pool):
    """The orders 2, 3, … ``target`` (see :func:`grow`): at each, the best after a short
    refinement of the vector-fitting starts, of the previous order's fit with a mode added at
    its largest residual peak (and at its second-largest after a stalled order), and of the
    lowest-RSS clean fit so far grown by the missing modes; an order whose best fit is flagged
    also offers that fit repaired (``auto`` only). Returns the chosen fit (the lowest BIC, or
    order ``target``; ``fit1`` when no order beats it), then the other clean fits of the scan,
    the lowest BIC first."""
    probd = ModalProblem(w, H, wt, fit_delay, True)
    lo, hi = probd.bounds(probd.pack(0.0, [(1.0, w[0], 0.1)]), delay_max_s)
    wn_lo, wn_hi = math.exp(lo[-3]), math.exp(hi[-3])
    q = wt / np.abs(H)
    tau_vf = 0.0
    if fit_delay:
        from .plant_fit_vf import delay

        tau_vf = delay(w, H, q, min(target, _VF_DELAY_ORDER),
                       min(delay_max_s, max(2.0 * fit1.tau, 20.0 / w[-1])))

    def is_clean(f):  # the hard flags (a bound, a cancelling pair) need no covariance
        return not any(map(_hard, _flags(f, None, w).values()))

    prev = best = fit1
    before, best_n = None, 1  # the order before ``prev``'s; the order that gave ``best``
    lowest = None  # the clean fit of the lowest RSS so far, of any order
    kept = []  # every clean fit that competed for the lowest BIC

    def vf_cand(t, n):
        st = vf_start(w, H, q, t, n, wn_lo, wn_hi)
        return None if st is None else probd.pack(t, st[0], st[1])

    def race(cand):  # a start's first steps; a vector fit is built in the thread too
        x0 = cand() if callable(cand) else cand
        if x0 is None:
            return None
        return _LM(probd, x0, *probd.bounds(x0, delay_max_s)).run(_RACE_STEPS, _FTOL_SCAN)

    for n in range(2, target + 1):
        # the vector fit with the delay of its own search and, once the refinement has moved
        # it, with the previous order's
        cands = [lambda t=t, n=n: vf_cand(t, n)
                 for t in ([tau_vf] if abs(prev.tau - tau_vf) * w[-1] < 0.05 or n == 2
                           else [tau_vf, prev.tau])]
        stalled = before is not None and prev.rss > _STALL_RATIO * before.rss
        for _wi, seed in _seeds(prev, w, H, sigma, 2 if stalled else 1, []):
            cands.append(probd.pack(prev.tau, prev.modes + [seed], prev.d))
        if lowest is not None and lowest is not prev and len(lowest.modes) < n - 1:
            # the last order's fit is worse than an earlier one (its starts all ended in
            # poorer basins): grow the better one by the missing modes as well, so that one
            # bad order does not seed the next ones
            extra = [m for _, m in _seeds(lowest, w, H, sigma, n - len(lowest.modes), [])]
            if len(extra) == n - len(lowest.modes):
                cands.append(probd.pack(lowest.tau, lowest.modes + extra, lowest.d))
        # the starts race: after a few steps one far behind the leader is given up
        runs = [r for r in pool.map(race, cands) if r is not None]
        lead = min((r.cost for r in runs), default=math.inf)
        runs = list(pool.map(lambda r: r.run(_ITER_SCAN, _FTOL_SCAN),
                             [r for r in runs if r.cost <= _RACE_RATIO * lead]))
        fits = [_Fit(probd, r.x, r.cost, r.converged, r.it) for r in runs
                if math.isfinite(r.cost)]
        if not fits:
            history[-1]["stop"] = "no start for the next order"
            break
        # a fit with a mode on a bound or cancelling is no candidate order; it
        # still seeds the next order when no candidate of this one is clean
        clean = [f for f in fits if is_clean(f)]
        before, prev = prev if n > 2 else None, min(clean or fits, key=lambda f: f.rss)
        usable = [prev] if clean else []
        low = min(fits, key=lambda f: f.rss)
        if auto and low not in clean and (lowest is None or low.rss < lowest.rss):
            # the order's best fit has a degenerate mode but beats every clean fit so far:
            # with that mode merged or dropped it is a clean fit of a lower order, which
            # competes for the order and seeds the next ones
            fixed = _prune(low, w, n_res, delay_max_s, [], hard_only=True)
            if is_clean(fixed):
                usable.append(fixed)
                history.append(record(fixed, "flagged order repaired"))
        if usable and (lowest is None or min(f.rss for f in usable) < lowest.rss):
            lowest = min(usable, key=lambda f: f.rss)
        history.append(record(prev, "order scanned" if clean else "order scanned (flagged)"))
        if not auto:
            best = prev
            continue
        for f in usable:
            kept.append(f)
            if f.bic(n_res) < best.bic(n_res):
                best, best_n = f, n
        if at_noise(prev):
            history[-1]["stop"] = "residual at the noise level"
            break
        if n - best_n >= _BIC_PATIENCE:
            history[-1]["stop"] = f"no lower BIC in {_BIC_PATIENCE} more orders"
            break
    else:
        if auto:
            history[-1]["stop"] = f"order limit {target}"
    return [best] + sorted((f for f in kept if f is not best), key=lambda f: f.bic(n_res))


def _creep_stop(prob, n_res, cost0, creep, w=None):
    """A stop test for :func:`levenberg_marquardt` from ``cost0``: the last
    :data:`_STOP_EVERY` steps lowered the cost by less than ``creep·s²`` (``s² = RSS/(2N −
    p)``; its attribute ``crept`` then turns true), or, given ``w``, two modes cancel (the
    checks merge them). Along the curved valley of two modes at one frequency with opposite
    gains the cost falls by ~10⁻⁸ of itself per step for hundreds of steps: a few ``s²`` in
    all, statistically nothing, where the relative-decrease test would go on."""

    def stop(x):
        if w is not None and _cancelling(prob, x, w):
            return True
        cost = prob.point(x).cost
        stop.crept = stop.last - cost < creep * cost / max(n_res - x.size, 1)
        stop.last = cost
        return stop.crept

    stop.last, stop.crept = cost0, False
    return stop


def _settle_feedthrough(fit, n_res, delay_max_s):
    """Drop ``d`` when the fit without it has a BIC as low. Its marginal interval alone does not
    decide: ``d`` is correlated with the modes near the band's top, and a ``d`` within two
    standard errors of 0 was seen carrying a third of the CubeSpec channel's fit (the
    rms log error 0.15 without the drop, 0.45 with it)."""
    if not fit.prob.feedthrough:
        return fit
    cov = covariance(fit, n_res)
    se = math.sqrt(abs(cov[-1, -1])) if cov is not None else math.inf
    if abs(fit.d) > 4.0 * se:
        return fit  # clearly significant: the BIC test's refit would not change the answer
    alt = _without(fit, set(), delay_max_s, feedthrough=False)
    if alt is None:
        return fit
    alt = _solve(alt.prob, alt.x, delay_max_s, _ITER_FINAL)
    return alt if alt.bic(n_res) <= fit.bic(n_res) else fit
