"""Fit the FSM plant ``k·wn²/(s² + 2·zeta·wn·s + wn²)·e^(−s·tau)`` to an FRF (eq. 1–2,
docs/model.md#plant-identification).

Method (robust to a bad start, no user-supplied initial guess):

1. **Delay search.** Trial delays ``tau_j`` cover ``[0, delay_max_s]`` with a step fine enough
   that the phase error at the highest frequency stays below half a radian (``0.5/w_max``; at
   most 4000 trials). For each, the delay is removed, ``Hc = H·e^(s·tau_j)``, and the rational
   part is fitted *linearly*: Levy's equation error ``Hc·(s² + a1·s + a0) − b``
   (frequency-normalised for conditioning). All trials are scanned at once — with
   delay-independent weights the normal equations need only three sums ``Σ q·H·sⁿ·e^(jw·tau)``,
   one matrix product — and near the 8 best minima of that scan Sanathanan–Koerner iterations
   (dividing by the previous denominator and by ``|H|``, so the linear problem approximates the
   relative, i.e. log, error) refine the start and score it by the complex log residual.
2. **Nonlinear refinement.** From the best few local minima of that score, bounded nonlinear
   least squares (:func:`scipy.optimize.least_squares`, trust-region reflective) minimises the
   complex log residual ``log(H / G(jw))`` (real part: log-magnitude, imaginary part: phase
   error, wrapped) over ``tau ≥ 0, k, ln wn, ln zeta``, with optional coherence weights.
3. **Uncertainty.** 95 % intervals from the Jacobian at the optimum (``cov = s²·(JᵀJ)⁻¹``,
   Student-t quantile); when they cannot be computed the result says why.

Optional extra modes (``n_modes`` = 2 or 3): the model becomes
``e^(−s·tau)·Σ_i k_i·wn_i²/(s² + 2·zeta_i·wn_i·s + wn_i²)``; each extra mode is seeded at the
largest remaining peak of the log-magnitude residual. The first mode stays the plant
(``k, wn, zeta``) that the rest of fsmtune uses; the extra modes are reported beside it.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from .. import __version__
from ..plant import PlantModel

__all__ = ["PlantFit", "fit_plant", "WEIGHTINGS", "DEFAULT_DELAY_MAX_S",
           "DEFAULT_MAX_RMS_LOG_ERROR"]

WEIGHTINGS = ("auto", "none", "coherence")
#: upper end of the delay search (s): a camera loop at 1 kHz has a few frames at most.
DEFAULT_DELAY_MAX_S = 0.01
#: acceptance test of a fit (``PlantFit.accepted``): rms complex log error (≈ 0.3 → ±2.6 dB / 17°).
DEFAULT_MAX_RMS_LOG_ERROR = 0.3
_PARAMS = ("k", "wn_rad_s", "zeta", "delay_s")


@dataclass(frozen=True)
class PlantFit:
    """Result of :func:`fit_plant`.

    Attributes
    ----------
    plant : PlantModel
        The fitted plant (``k``, ``wn_rad_s`` in rad/s, ``zeta``, ``delay_s`` in s).
    ci95 : dict
        ``{name: (lo, hi)}`` for ``k``, ``wn_rad_s``, ``zeta``, ``delay_s``; an entry is
        ``None`` when it could not be computed (see ``ci95_note``).
    ci95_note : str or None
        Why (some) intervals are missing or special, e.g. a parameter fixed or at its bound.
    metrics : dict
        ``rms_log_error`` (rms of the complex log residual, both parts), ``rms_mag_db``,
        ``rms_phase_deg``, ``max_abs_log_error``, ``n_points``, ``freq_range_hz``, ``n_params``,
        ``weighting``, ``delay_search`` (grid and chosen start), ``nfev``, ``status``,
        ``fit_time_s``.
    extra_modes : tuple of dict
        ``{"k", "wn_rad_s", "zeta"}`` of each additional mode (empty for the default single mode).
    source : dict or None
        ``{"file", "sha256"}`` of the FRF log.
    options : dict
        The options the fit ran with (``fmin_hz``, ``fmax_hz``, ``fit_delay``, ``weighting``,
        ``n_modes``).
    max_rms_log_error : float
        Acceptance threshold on ``metrics["rms_log_error"]``.
    """

    plant: PlantModel
    ci95: dict
    metrics: dict
    ci95_note: str | None = None
    extra_modes: tuple = ()
    source: dict | None = None
    options: dict = field(default_factory=dict)
    max_rms_log_error: float = DEFAULT_MAX_RMS_LOG_ERROR

    # ------------------------------------------------------------------ model
    def freqresp(self, w_rad_s) -> np.ndarray:
        """Complex response of the whole fitted model (all modes) at ``w_rad_s`` (rad/s)."""
        modes = [(self.plant.k, self.plant.wn_rad_s, self.plant.zeta)]
        modes += [(m["k"], m["wn_rad_s"], m["zeta"]) for m in self.extra_modes]
        return _model(np.asarray(w_rad_s, dtype=float), self.plant.delay_s, modes)

    @property
    def acceptance_issues(self) -> list:
        """Why the fit fails its own acceptance test (empty when accepted): not converged,
        ``rms_log_error > max_rms_log_error``, or ``k``/``wn``/``zeta`` not determined by the
        data (interval not computable or parameter on a bound of its search range)."""
        issues = []
        if not self.metrics.get("converged", False):
            issues.append(f"not converged ({self.metrics.get('status')})")
        e = self.metrics.get("rms_log_error")
        if e is None or not math.isfinite(e) or e > self.max_rms_log_error:
            issues.append(f"rms log error {e:.3g} > {self.max_rms_log_error:g}" if e is not None
                          else "no rms log error")
        undetermined = list(self.metrics.get("undetermined", []))
        undetermined += [n for n in ("k", "wn_rad_s", "zeta")
                         if n in self.ci95 and self.ci95[n] is None and n not in undetermined]
        if undetermined:
            issues.append(", ".join(undetermined) + " not determined by the data in this band")
        return issues

    @property
    def accepted(self) -> bool:
        """The fit's own acceptance test: :attr:`acceptance_issues` is empty."""
        return not self.acceptance_issues

    # ------------------------------------------------------------------ I/O
    def to_dict(self) -> dict:
        """The ``plant.json`` document (schema ``fsmtune.plant/1``, docs/formats.md#plant-file)."""
        p = self.plant
        fit = {"rms_log_error": self.metrics.get("rms_log_error"),
               "n_points": self.metrics.get("n_points"),
               "freq_range_hz": self.metrics.get("freq_range_hz")}
        fit.update({k: v for k, v in self.metrics.items() if k not in fit})
        fit["accepted"] = self.accepted
        fit["acceptance_issues"] = self.acceptance_issues
        fit["max_rms_log_error"] = self.max_rms_log_error
        return {
            "schema": "fsmtune.plant/1", "version": __version__,
            "k": p.k, "wn_rad_s": p.wn_rad_s, "zeta": p.zeta, "delay_s": p.delay_s,
            "a0": p.a0, "a1": p.a1, "b": p.b,
            "ci95": {n: (None if v is None else [float(v[0]), float(v[1])])
                     for n, v in self.ci95.items()},
            "ci95_note": self.ci95_note,
            "fit": fit,
            "extra_modes": [dict(m) for m in self.extra_modes],
            "units": {"input": p.input_unit, "output": p.output_unit},
            "source": self.source,
            "options": dict(self.options),
        }

    @classmethod
    def from_dict(cls, d: dict) -> "PlantFit":
        """Inverse of :meth:`to_dict` (reads a ``plant.json`` document)."""
        if d.get("schema") != "fsmtune.plant/1":
            raise ValueError(f"not a plant document (schema {d.get('schema')!r})")
        plant = PlantModel.from_dict(d)
        fit = dict(d.get("fit") or {})
        fit.pop("accepted", None)
        fit.pop("acceptance_issues", None)
        thr = float(fit.pop("max_rms_log_error", DEFAULT_MAX_RMS_LOG_ERROR))
        if isinstance(fit.get("freq_range_hz"), list):
            fit["freq_range_hz"] = list(fit["freq_range_hz"])
        ci = {n: (None if v is None else (float(v[0]), float(v[1])))
              for n, v in (d.get("ci95") or {}).items()}
        return cls(plant=plant, ci95=ci, metrics=fit, ci95_note=d.get("ci95_note"),
                   extra_modes=tuple(dict(m) for m in d.get("extra_modes") or ()),
                   source=d.get("source"), options=dict(d.get("options") or {}),
                   max_rms_log_error=thr)

    def fit_report(self) -> str:
        """A readable multi-line report: values, 95 % intervals, fit statistics."""
        p = self.plant
        m = self.metrics
        lines = ["[[Plant fit]]  k·wn²/(s² + 2·zeta·wn·s + wn²)·exp(−s·tau)"]
        src = (self.source or {}).get("file")
        if src:
            lines.append(f"    source           = {src}")
        fr = m.get("freq_range_hz") or [float("nan")] * 2
        lines.append(f"    points           = {m.get('n_points')} ({fr[0]:.4g} .. {fr[1]:.4g} Hz), "
                     f"weighting {m.get('weighting')}")
        lines.append(f"    rms log error    = {m.get('rms_log_error'):.4g}  "
                     f"({m.get('rms_mag_db'):.3g} dB, {m.get('rms_phase_deg'):.3g} deg rms)"
                     f"  -> {'accepted' if self.accepted else 'NOT accepted'} "
                     f"(limit {self.max_rms_log_error:g})")
        for issue in self.acceptance_issues:
            lines.append(f"    not accepted: {issue}")
        lines.append("[[Variables]]")
        fmt = {"k": ("k", p.k, "{:.6g}", ""),
               "wn_rad_s": ("wn", p.wn_rad_s, "{:.6g}", f" rad/s  ({p.wn_rad_s / 2 / math.pi:.5g} Hz)"),
               "zeta": ("zeta", p.zeta, "{:.5g}", ""),
               "delay_s": ("tau", p.delay_s * 1e6, "{:.5g}", " us")}
        for name, (label, val, f, unit) in fmt.items():
            ci = self.ci95.get(name)
            scale = 1e6 if name == "delay_s" else 1.0
            cis = ("[" + f.format(ci[0] * scale) + ", " + f.format(ci[1] * scale) + "]"
                   if ci is not None else "(not computed)")
            lines.append(f"    {label:<5}= {f.format(val):>12}  95% {cis}{unit}")
        lines.append(f"    a0 = {p.a0:.6g}  a1 = {p.a1:.6g}  b = {p.b:.6g}")
        for i, md in enumerate(self.extra_modes, start=2):
            lines.append(f"    mode {i}: k = {md['k']:.4g}, wn = {md['wn_rad_s']:.5g} rad/s "
                         f"({md['wn_rad_s'] / 2 / math.pi:.5g} Hz), zeta = {md['zeta']:.4g}")
        if self.ci95_note:
            lines.append(f"    note: {self.ci95_note}")
        return "\n".join(lines)


# ---------------------------------------------------------------------- model and residual

def _model(w, tau, modes) -> np.ndarray:
    s = 1j * w
    g = np.zeros_like(s)
    for k, wn, z in modes:
        g = g + k * wn * wn / (s * s + 2.0 * z * wn * s + wn * wn)
    return g * np.exp(-s * tau)


def _unpack(x, fit_delay):
    """x = [tau?, (k, ln wn, ln zeta) per mode] -> (tau, [(k, wn, zeta), ...])."""
    if fit_delay:
        tau, rest = x[0], x[1:]
    else:
        tau, rest = 0.0, x
    modes = [(rest[3 * i], math.exp(rest[3 * i + 1]), math.exp(rest[3 * i + 2]))
             for i in range(len(rest) // 3)]
    return tau, modes


class _Problem:
    """Weighted complex log residual and its analytic Jacobian."""

    def __init__(self, w, H, weights, fit_delay):
        self.w = w
        self.s = 1j * w
        self.logH = np.log(H)
        self.wt = weights
        self.fit_delay = fit_delay

    def parts(self, x):
        tau, modes = _unpack(x, self.fit_delay)
        s = self.s
        terms = []
        G = np.zeros_like(s)
        for k, wn, z in modes:
            D = s * s + 2.0 * z * wn * s + wn * wn
            N = k * wn * wn / D
            terms.append((k, wn, z, D, N))
            G = G + N
        return tau, terms, G

    def complex_residual(self, x):
        tau, _, G = self.parts(x)
        r = self.logH - np.log(G) + self.s * tau
        # wrap the phase part to (-pi, pi]: log(H/G) on the principal branch
        r = r.real + 1j * np.angle(np.exp(1j * r.imag))
        return r

    def residual(self, x):
        r = self.complex_residual(x) * self.wt
        return np.concatenate([r.real, r.imag])

    def jac(self, x):
        tau, terms, G = self.parts(x)
        s = self.s
        cols = []
        if self.fit_delay:
            cols.append(s)  # d r / d tau = +s
        for k, wn, z, D, N in terms:
            dk = -(N / k) / G if k != 0 else -(wn * wn / D) / G
            dlnwn = -(N * (2.0 - (2.0 * z * wn * s + 2.0 * wn * wn) / D)) / G
            dlnz = -(N * (-(2.0 * z * wn * s) / D)) / G
            cols += [dk, dlnwn, dlnz]
        J = np.stack(cols, axis=1) * self.wt[:, None]
        return np.concatenate([J.real, J.imag], axis=0)


# ---------------------------------------------------------------------- linear start

def _levy_sk_batch(w, H, taus, point_wt=None, sk_iter=4):
    """Levy + Sanathanan–Koerner fit of ``b/(s² + a1 s + a0)`` to ``H·e^(s·tau)`` for each tau.

    Returns ``(a0, a1, b, cost)`` arrays over ``taus`` (unscaled units); ``cost`` is the sum of
    squared complex log residuals, ``inf`` where the fit is not a stable second-order system.
    """
    ws = math.exp(np.mean(np.log(w)))            # frequency scale for conditioning
    sn = 1j * w / ws                             # normalised s
    Hc = H[None, :] * np.exp(1j * w[None, :] * taus[:, None])   # (M, N)
    absH = np.abs(H)[None, :]
    pw = np.ones(w.size) if point_wt is None else np.asarray(point_wt, dtype=float)
    # initial weight: 1/(|H|·|s²+ws²|) is Levy's equation error turned relative for a mode at ws
    Dprev = np.broadcast_to(np.abs(sn * sn - 1.0 - 1j * sn) + 1e-12, Hc.shape)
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
        Dprev = np.abs(sn[None, :] ** 2 + a1[:, None] * sn[None, :] + a0[:, None]) + 1e-12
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


# ---------------------------------------------------------------------- weights

def _weights(frf, weighting):
    if weighting not in WEIGHTINGS:
        raise ValueError(f"weighting must be one of {', '.join(WEIGHTINGS)}, got {weighting!r}")
    coh = frf.coherence
    if weighting == "coherence" and coh is None:
        raise ValueError("weighting='coherence' but the FRF has no coherence")
    if weighting == "none" or coh is None:
        return np.ones(frf.n), "none"
    # std of log H from an H1 estimate ~ sqrt((1 − γ²)/(2·n·γ²)) (Bendat & Piersol): weight by
    # its inverse; clip so a perfect-coherence point does not take all the weight.
    g = np.clip(coh, 1e-3, 0.999)
    wt = np.sqrt(g / (1.0 - g))
    return wt / np.sqrt(np.mean(wt ** 2)), "coherence"


# ---------------------------------------------------------------------- the fit

def fit_plant(frf, fmin_hz: float | None = None, fmax_hz: float | None = None,
              fit_delay: bool = True, weighting: Literal["auto", "none", "coherence"] = "auto",
              n_modes: int = 1, delay_max_s: float = DEFAULT_DELAY_MAX_S,
              max_rms_log_error: float = DEFAULT_MAX_RMS_LOG_ERROR) -> PlantFit:
    """Fit ``k, wn, zeta, tau`` of ``k·wn²/(s² + 2·zeta·wn·s + wn²)·e^(−s·tau)`` to an FRF.

    Parameters
    ----------
    frf : fsmtune.data.frf.FRF
        Measured response (frequencies in rad/s).
    fmin_hz : float, optional
        Lower end of the fit band in Hz (inclusive); default the lowest frequency of the log.
    fmax_hz : float, optional
        Upper end of the fit band in Hz (inclusive); default the highest frequency.
    fit_delay : bool
        Fit the pure delay ``tau >= 0`` (default). ``False`` fixes ``tau = 0``.
    weighting : {'auto', 'none', 'coherence'}
        Per-point weights of the log residual: ``coherence`` weights by
        ``sqrt(γ²/(1 − γ²))`` (inverse of the estimate's standard deviation); ``auto`` uses
        coherence when the FRF has it, else none.
    n_modes : {1, 2, 3}
        Number of second-order modes; 1 (default) is the plant of docs/model.md#the-plant, 2 or
        3 add extra modes for mirrors whose FRF shows more than one resonance.
    delay_max_s : float
        Upper end of the delay search and bound of ``tau`` (s).
    max_rms_log_error : float
        Acceptance threshold on the rms complex log residual (``PlantFit.accepted``).

    Returns
    -------
    PlantFit

    Raises
    ------
    ValueError
        Bad options, or fewer points in the band than parameters + 4.
    """
    from scipy.optimize import least_squares

    t0 = time.perf_counter()
    if n_modes not in (1, 2, 3):
        raise ValueError(f"n_modes must be 1, 2 or 3, got {n_modes!r}")
    if fmin_hz is not None and fmax_hz is not None and fmin_hz >= fmax_hz:
        raise ValueError(f"fmin ({fmin_hz:g} Hz) must be below fmax ({fmax_hz:g} Hz)")
    sub = frf.band(fmin_hz, fmax_hz)
    n_par = 3 * n_modes + (1 if fit_delay else 0)
    if sub.n < n_par + 4:
        lo = f"{fmin_hz:g}" if fmin_hz is not None else f"{frf.f_hz[0]:.4g}"
        hi = f"{fmax_hz:g}" if fmax_hz is not None else f"{frf.f_hz[-1]:.4g}"
        raise ValueError(f"only {sub.n} points in the band {lo}-{hi} Hz, need at least "
                         f"{n_par + 4} for {n_par} parameters")
    w, H = sub.w_rad_s, sub.H
    wt, weighting_used = _weights(sub, weighting)
    prob = _Problem(w, H, wt, fit_delay)

    # 1. delay search with linear starts
    w_max = float(w[-1])
    if fit_delay:
        dtau = 0.5 / w_max
        n_grid = int(min(4000, math.floor(delay_max_s / dtau) + 1))
        taus = np.linspace(0.0, delay_max_s, max(n_grid, 2))
    else:
        taus = np.zeros(1)
    # 1a. cheap Levy scan of every trial delay; 1b. full SK with log score near its best minima
    if taus.size > 1:
        scan = _levy_scan(w, H, taus, wt)
        j_cand = _local_minima(scan, 8)
        near = sorted({min(max(j + d, 0), taus.size - 1) for j in j_cand for d in (-2, -1, 0, 1, 2)})
        taus_b = taus[near] if near else taus
    else:
        taus_b = taus
    a0, a1, b, cost = _levy_sk_batch(w, H, taus_b, wt)
    starts = []
    for j in _local_minima(cost, 3):
        if cost[j] > 4.0 * np.min(cost):
            continue  # far worse than the best linear start: not worth a nonlinear run
        wn0 = math.sqrt(a0[j])
        starts.append((float(taus_b[j]), [(b[j] / a0[j], wn0, a1[j] / (2 * wn0))]))
    if not starts:
        k0, wn0, z0 = _fallback_start(w, H)
        starts.append((0.0, [(k0, wn0, z0)]))

    lo_tau, hi_tau = 0.0, max(delay_max_s, 1e-12)
    lnz_lo, lnz_hi = math.log(1e-4), math.log(20.0)
    lnw_lo, lnw_hi = math.log(w[0] / 20.0), math.log(w[-1] * 20.0)

    def pack(tau, modes):
        x = [min(max(tau, lo_tau), hi_tau)] if fit_delay else []
        for k, wn, z in modes:
            x += [k, min(max(math.log(wn), lnw_lo + 1e-9), lnw_hi - 1e-9),
                  min(max(math.log(z), lnz_lo + 1e-9), lnz_hi - 1e-9)]
        return np.asarray(x, dtype=float)

    def bounds(nm):
        lo = [lo_tau] if fit_delay else []
        hi = [hi_tau] if fit_delay else []
        for _ in range(nm):
            lo += [-np.inf, lnw_lo, lnz_lo]
            hi += [np.inf, lnw_hi, lnz_hi]
        return np.asarray(lo), np.asarray(hi)

    def solve(x0, nm):
        # With extra modes, tr_solver="lsmr" (matrix-vector products only): the "exact" solver
        # takes an SVD of the (2N × p) Jacobian per iteration, which multi-threaded OpenBLAS
        # makes 10–50× slower on a loaded 2-core machine (3 modes, 1400 points: 7.6 s vs 0.95 s).
        # For the 4-parameter default "exact" is faster (less Python work per iteration).
        res = least_squares(prob.residual, x0, jac=prob.jac, bounds=bounds(nm), method="trf",
                            tr_solver="exact" if nm == 1 else "lsmr", x_scale="jac",
                            xtol=1e-10, ftol=1e-10, gtol=1e-10, max_nfev=100 * nm)
        return res

    best = None
    nfev = 0
    for tau0, modes0 in starts:
        res = solve(pack(tau0, modes0), 1)
        nfev += res.nfev
        if best is None or res.cost < best.cost:
            best = res

    # 2b. extra modes, each seeded at the largest remaining log-magnitude residual peak
    for nm in range(2, n_modes + 1):
        tau, modes = _unpack(best.x, fit_delay)
        r = prob.complex_residual(best.x)
        cand = _local_minima(-r.real, 4)
        G_rat = _model(w, 0.0, modes)
        trial_best = None
        for i in cand:
            wp = float(w[i])
            z0 = 0.05
            need = H[i] * np.exp(1j * wp * tau) - G_rat[i]
            k0 = float(np.real(need * 2j * z0))
            if k0 == 0 or not np.isfinite(k0):
                continue
            res = solve(pack(tau, modes + [(k0, wp, z0)]), nm)
            nfev += res.nfev
            if trial_best is None or res.cost < trial_best.cost:
                trial_best = res
        if trial_best is None or trial_best.cost >= best.cost:
            break  # no extra mode improves the fit: keep what we have
        best = trial_best
        # keep modes ordered as fitted; mode 1 stays the primary (plant) mode

    x = best.x
    tau, modes = _unpack(x, fit_delay)
    n_par = len(x)
    r = prob.complex_residual(x)
    m = w.size
    rms_log = float(np.sqrt(np.mean(np.abs(r) ** 2)))
    metrics = {
        "rms_log_error": rms_log,
        "n_points": int(m),
        "freq_range_hz": [float(w[0] / 2 / math.pi), float(w[-1] / 2 / math.pi)],
        "rms_mag_db": float(np.sqrt(np.mean((20 / math.log(10) * r.real) ** 2))),
        "rms_phase_deg": float(np.degrees(np.sqrt(np.mean(r.imag ** 2)))),
        "max_abs_log_error": float(np.max(np.abs(r))),
        "n_params": int(n_par),
        "n_modes": int(len(modes)),
        "weighting": weighting_used,
        "delay_search": {"n_trials": int(taus.size), "step_s": float(taus[1] - taus[0]) if taus.size > 1 else 0.0,
                         "max_s": float(taus[-1]), "starts_s": [s[0] for s in starts]},
        "nfev": int(nfev),
        "status": str(best.message),
        "converged": bool(best.status > 0 and np.all(np.isfinite(x))),
    }

    # 3. 95 % intervals from the Jacobian
    ci, note = _intervals(prob, best, fit_delay, tau, modes, m, n_par, hi_tau)
    # say so when a primary parameter ended on a bound (its interval is then not meaningful)
    names = (["delay_s"] if fit_delay else []) + ["k", "wn_rad_s", "zeta"]
    at_bound = [n for n, a in zip(names, best.active_mask[:len(names)])
                if a != 0 and n != "delay_s"]
    if at_bound:
        extra_note = ", ".join(at_bound) + " at the bound of its search range"
        note = f"{note}; {extra_note}" if note else extra_note
    metrics["undetermined"] = sorted(set(at_bound) | {n for n in ("k", "wn_rad_s", "zeta")
                                                       if ci.get(n) is None})

    k1, wn1, z1 = modes[0]
    units = {"input_unit": frf.input_unit or "V", "output_unit": frf.output_unit or "urad"}
    plant = PlantModel(float(k1), float(wn1), float(z1), float(tau), **units)
    extra = tuple({"k": float(k), "wn_rad_s": float(wn_), "zeta": float(z)}
                  for k, wn_, z in modes[1:])
    metrics["fit_time_s"] = time.perf_counter() - t0
    options = {"fmin_hz": fmin_hz, "fmax_hz": fmax_hz, "fit_delay": bool(fit_delay),
               "weighting": weighting, "n_modes": int(n_modes), "delay_max_s": delay_max_s}
    return PlantFit(plant=plant, ci95=ci, metrics=metrics, ci95_note=note, extra_modes=extra,
                    source=frf.source, options=options, max_rms_log_error=max_rms_log_error)


def _intervals(prob, res, fit_delay, tau, modes, m, n_par, hi_tau):
    """95 % intervals of k, wn, zeta, delay from the weighted Jacobian at the optimum."""
    none = {n: None for n in _PARAMS}
    dof = 2 * m - n_par  # two real residuals (log-magnitude and phase) per point
    if dof <= 0:
        return none, f"no degrees of freedom left ({2 * m} residuals, {n_par} parameters)"
    J = prob.jac(res.x)
    if not np.all(np.isfinite(J)):
        return none, "Jacobian not finite at the optimum"
    # column scaling keeps JᵀJ's condition number meaningful
    scale = np.linalg.norm(J, axis=0)
    if np.any(scale == 0):
        which = int(np.flatnonzero(scale == 0)[0])
        return none, f"parameter {which} has no influence on the residual (zero Jacobian column)"
    Js = J / scale
    u, sv, vt = np.linalg.svd(Js, full_matrices=False)
    if sv[-1] <= sv[0] * 1e-10:
        return none, (f"Jacobian is rank deficient (condition {sv[0] / max(sv[-1], 1e-300):.2g}): "
                      "parameters not separately identifiable from this band")
    s2 = 2.0 * res.cost / dof
    cov = (vt.T / sv ** 2) @ vt / np.outer(scale, scale) * s2
    sd = np.sqrt(np.abs(np.diag(cov)))
    from scipy.special import stdtrit

    q = float(stdtrit(dof, 0.975))  # Student-t quantile (scipy.stats would cost 0.5 s of import)
    notes = []
    off = 1 if fit_delay else 0
    k, wn, z = modes[0]
    ci = {"k": (k - q * sd[off], k + q * sd[off])}
    # wn and zeta are fitted as logarithms: their intervals are exp(ln x ± q·sd), always > 0.
    # A log-sd above ~5 (a factor e^5 ≈ 150 either way) means "not determined by this band".
    for name, val, j in (("wn_rad_s", wn, off + 1), ("zeta", z, off + 2)):
        if q * sd[j] > 5.0:
            ci[name] = None
            notes.append(f"{name} not determined by the data (relative sd {sd[j]:.3g} in log)")
        else:
            ci[name] = (val * math.exp(-q * sd[j]), val * math.exp(q * sd[j]))
    if fit_delay:
        lo, hi = tau - q * sd[0], tau + q * sd[0]
        if tau <= 1e-12:
            notes.append("delay at its lower bound 0: interval clipped at 0")
        elif tau >= hi_tau * (1 - 1e-9):
            notes.append("delay at the upper end of the search: raise delay_max_s")
        ci["delay_s"] = (max(lo, 0.0), hi)
    else:
        ci["delay_s"] = (0.0, 0.0)
        notes.append("delay fixed at 0 (--no-delay)")
    if len(modes) > 1:
        notes.append("intervals of mode 1; extra modes are reported without intervals")
    return ci, ("; ".join(notes) or None)
