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

Modes (``n_modes="auto"``, the default, or a number): the model becomes
``e^(−s·tau)·(Σ_i k_i·wn_i²/(s² + 2·zeta_i·wn_i·s + wn_i²) + d)``. A log the single mode fits
to its noise level keeps exactly the single-mode result. Otherwise the orders 2, 3, … are
fitted, each from a vector-fitting start (all poles at once, :mod:`.plant_fit_vf`) and from the
previous order with a mode added at its largest residual peak, and the order is chosen by the
BIC and the noise level; modes on a bound or cancelling each other are dropped, weakly
determined ones when the BIC says so (:mod:`.plant_fit_modal`). With more than one mode the
result's ``plant`` is the whole modal :class:`~fsmtune.plant.PlantModel`.

Modules: the model and residual in :mod:`.plant_fit_model`, step 1 in :mod:`.plant_fit_starts`,
steps 2–3 in :mod:`.plant_fit_lsq`, the modes in :mod:`.plant_fit_modal` and
:mod:`.plant_fit_vf`, the result type
:class:`PlantFit` in :mod:`.plant_fit_result`.
"""
from __future__ import annotations

import time
from typing import Literal

import numpy as np

from ..plant import PlantModel
from .plant_fit_lsq import _bound_note, _fit_metrics, _intervals, _Refiner, _refine_starts
from .plant_fit_model import _Problem, _unpack
from .plant_fit_result import DEFAULT_MAX_RMS_LOG_ERROR, PlantFit
from .plant_fit_starts import _basin_starts, _starts

__all__ = ["PlantFit", "fit_plant", "WEIGHTINGS", "DEFAULT_DELAY_MAX_S",
           "DEFAULT_MAX_RMS_LOG_ERROR"]

WEIGHTINGS = ("auto", "none", "coherence")
#: upper end of the delay search (s): a camera loop at 1 kHz has a few frames at most.
DEFAULT_DELAY_MAX_S = 0.01


# ---------------------------------------------------------------------- weights

def _weights(frf, weighting):
    """Per-point weights of the log residual and the weighting used (``auto`` resolved)."""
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
              n_modes: int | Literal["auto"] = "auto", delay_max_s: float = DEFAULT_DELAY_MAX_S,
              max_rms_log_error: float = DEFAULT_MAX_RMS_LOG_ERROR) -> PlantFit:
    """Fit the delayed modal plant ``e^(−s·tau)·(Σ_i k_i·wn_i²/(s² + 2·zeta_i·wn_i·s + wn_i²)
    + d)`` to an FRF; one mode ``k·wn²/(s² + 2·zeta·wn·s + wn²)·e^(−s·tau)`` when that fits.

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
    n_modes : int or "auto"
        Number of second-order modes. ``"auto"`` (default) chooses it: orders 1, 2, … are
        fitted (vector-fitting start, nonlinear refinement) until the residual reaches the noise
        level or the BIC of the weighted log residual has not improved for 3 orders, and the
        lowest BIC wins (docs/model.md#plant-identification), up to 18 modes, the stated limit
        (``fsmtune.validate.LIMITS["modes"]``) and the band's points; a log one mode fits to
        its noise level gives exactly the single-mode result. A number asks for that many
        (1 is the single-mode plant of docs/model.md#the-plant); modes the data do not support
        are still dropped (``metrics["order"]["dropped"]``).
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
    from scipy.optimize import least_squares  # before t0: fit_time_s leaves out the import

    t0 = time.perf_counter()
    sub = _fit_band(frf, fmin_hz, fmax_hz, fit_delay, n_modes)
    w, H = sub.w_rad_s, sub.H
    wt, weighting_used = _weights(sub, weighting)
    prob = _Problem(w, H, wt, fit_delay)

    # 1. delay search with linear starts, a second look at other delay basins; 2. nonlinear
    # refinement of the single mode
    taus, starts = _starts(w, H, wt, fit_delay, delay_max_s)
    ref = _Refiner(prob, w, fit_delay, delay_max_s, least_squares)
    more = None
    if fit_delay:
        def more(below_cost):
            return _basin_starts(w, H, wt, taus, below_cost, exclude=[st[0] for st in starts])
    best = _refine_starts(ref, starts, more)
    tau, modes = _unpack(best.x, fit_delay)
    units = {"input_unit": frf.input_unit or "V", "output_unit": frf.output_unit or "urad"}
    options = {"fmin_hz": fmin_hz, "fmax_hz": fmax_hz, "fit_delay": bool(fit_delay),
               "weighting": weighting, "n_modes": n_modes if n_modes == "auto" else int(n_modes),
               "delay_max_s": delay_max_s}
    common = {"source": frf.source, "options": options, "max_rms_log_error": max_rms_log_error}

    if n_modes != 1:
        from .plant_fit_modal import grow, noise_sd
        from .plant_fit_result_modal import modal_result

        fitm, order = grow(w, H, wt, noise_sd(w, H, sub.coherence), fit_delay, tau, modes,
                           n_modes, delay_max_s, _max_modes(w.size, fit_delay))
        if len(fitm.modes) > 1 or fitm.prob.feedthrough:
            return modal_result(fitm, order, w, weighting_used, taus, starts, ref.nfev, units,
                                ref.hi_tau, t0, common)
        if not np.array_equal(fitm.x, best.x):
            # modes dropped down to one: the single-mode optimum from there, if it is lower
            res = ref.solve(ref.pack(*_unpack(fitm.x, fit_delay)), 1)
            if res.cost < best.cost * (1.0 - 1e-6):
                best = res
                tau, modes = _unpack(best.x, fit_delay)
        metrics_order = order
    else:
        metrics_order = None

    # 3. statistics and 95 % intervals from the Jacobian
    metrics = _fit_metrics(prob, best, w, modes, weighting_used, taus, starts, ref.nfev)
    ci, note = _intervals(prob, best, fit_delay, tau, modes, w.size, len(best.x), ref.hi_tau)
    note, metrics["undetermined"] = _bound_note(best, fit_delay, ci, note)
    if metrics_order is not None:
        metrics["order"] = metrics_order

    k1, wn1, z1 = modes[0]
    plant = PlantModel(float(k1), float(wn1), float(z1), float(tau), **units)
    metrics["fit_time_s"] = time.perf_counter() - t0
    return PlantFit(plant=plant, ci95=ci, metrics=metrics, ci95_note=note, extra_modes=(),
                    covariance=_single_covariance(prob, best, fit_delay, w.size), **common)


def _max_modes(n_points, fit_delay):
    """Modes at most: the stated limit, and 4 points more than parameters (with ``d``)."""
    from ..validate import LIMITS

    return int(max(1, min(LIMITS["modes"][1], (n_points - 4 - 1 - (1 if fit_delay else 0)) // 3)))


def _single_covariance(prob, best, fit_delay, m):
    """Covariance of the single-mode fit in physical units (names as ``PlantFit.covariance``),
    or ``None`` when ``JᵀJ`` is singular."""
    from .plant_fit_result_modal import physical_covariance

    n_par = len(best.x)
    dof = 2 * m - n_par
    if dof <= 0:
        return None
    J = prob.jac(best.x)
    if not np.all(np.isfinite(J)):
        return None
    A = J.T @ J
    sc = np.sqrt(np.diag(A))
    if np.any(sc == 0):
        return None
    ev, V = np.linalg.eigh(A / np.outer(sc, sc))
    if ev[0] <= ev[-1] * 1e-14:
        return None
    cov = (V / ev) @ V.T / np.outer(sc, sc) * (2.0 * best.cost / dof)
    tau, modes = _unpack(best.x, fit_delay)
    return physical_covariance(cov, fit_delay, False, modes, list(range(len(modes))))


def _fit_band(frf, fmin_hz, fmax_hz, fit_delay, n_modes):
    """The points of ``frf`` in the fit band, after checking ``n_modes``, the band's order and
    that it holds at least 4 points more than there are parameters (of one mode for
    ``"auto"``)."""
    from ..validate import LIMITS

    hi_modes = LIMITS["modes"][1]
    if not (n_modes == "auto" or (isinstance(n_modes, (int, np.integer)) and not isinstance(n_modes, bool)
                                  and 1 <= n_modes <= hi_modes)):
        raise ValueError(f"n_modes must be 'auto' or an integer 1..{hi_modes}, got {n_modes!r}")
    if fmin_hz is not None and fmax_hz is not None and fmin_hz >= fmax_hz:
        raise ValueError(f"fmin ({fmin_hz:g} Hz) must be below fmax ({fmax_hz:g} Hz)")
    sub = frf.band(fmin_hz, fmax_hz)
    n_par = 3 * (1 if n_modes == "auto" else int(n_modes)) + (1 if fit_delay else 0)
    if sub.n < n_par + 4:
        lo = f"{fmin_hz:g}" if fmin_hz is not None else f"{frf.f_hz[0]:.4g}"
        hi = f"{fmax_hz:g}" if fmax_hz is not None else f"{frf.f_hz[-1]:.4g}"
        raise ValueError(f"only {sub.n} points in the band {lo}-{hi} Hz, need at least "
                         f"{n_par + 4} for {n_par} parameters")
    return sub
