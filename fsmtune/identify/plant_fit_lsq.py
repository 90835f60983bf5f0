"""Steps 2–3 of :func:`~fsmtune.identify.plant_fit.fit_plant` (docs/model.md#plant-identification)
for the single mode: bounded nonlinear least squares of the complex log residual from each
start, and the fit's statistics (metrics and 95 % intervals from the Jacobian).
"""
from __future__ import annotations

import math

import numpy as np

from .plant_fit_model import _model, _unpack
from .plant_fit_starts import _local_minima


_PARAMS = ("k", "wn_rad_s", "zeta", "delay_s")


class _Refiner:
    """Bounded trust-region least squares of one :class:`~.plant_fit_model._Problem`.

    The box: ``0 <= tau <= delay_max_s``, ``zeta`` in ``[1e-4, 20]``, ``wn`` within a factor 20
    of the band's ends (``w``, rad/s); ``k`` is free. ``least_squares`` is
    :func:`scipy.optimize.least_squares`, passed in so that the caller decides when scipy is
    imported. ``nfev`` counts the residual evaluations of every :meth:`solve`.
    """

    def __init__(self, prob, w, fit_delay, delay_max_s, least_squares):
        self.prob = prob
        self.least_squares = least_squares
        self.fit_delay = fit_delay
        self.lo_tau, self.hi_tau = 0.0, max(delay_max_s, 1e-12)
        self.lnz_lo, self.lnz_hi = math.log(1e-4), math.log(20.0)
        self.lnw_lo, self.lnw_hi = math.log(w[0] / 20.0), math.log(w[-1] * 20.0)
        self.nfev = 0

    def pack(self, tau, modes):
        """Parameter vector of ``tau`` and ``(k, wn, zeta)`` modes, moved just inside the box."""
        x = [min(max(tau, self.lo_tau), self.hi_tau)] if self.fit_delay else []
        for k, wn, z in modes:
            x += [k, min(max(math.log(wn), self.lnw_lo + 1e-9), self.lnw_hi - 1e-9),
                  min(max(math.log(z), self.lnz_lo + 1e-9), self.lnz_hi - 1e-9)]
        return np.asarray(x, dtype=float)

    def bounds(self, nm):
        """``(lower, upper)`` arrays of the box for ``nm`` modes."""
        lo = [self.lo_tau] if self.fit_delay else []
        hi = [self.hi_tau] if self.fit_delay else []
        for _ in range(nm):
            lo += [-np.inf, self.lnw_lo, self.lnz_lo]
            hi += [np.inf, self.lnw_hi, self.lnz_hi]
        return np.asarray(lo), np.asarray(hi)

    def solve(self, x0, nm):
        """:func:`scipy.optimize.least_squares` (trf) from ``x0`` with ``nm`` modes."""
        prob = self.prob
        # With extra modes, tr_solver="lsmr" (matrix-vector products only): the "exact" solver
        # takes an SVD of the (2N × p) Jacobian per iteration, which multi-threaded OpenBLAS
        # makes 10–50× slower on a loaded 2-core machine (3 modes, 1400 points: 7.6 s vs 0.95 s).
        # For the 4-parameter default "exact" is faster (less Python work per iteration).
        res = self.least_squares(prob.residual, x0, jac=prob.jac, bounds=self.bounds(nm),
                                 method="trf", tr_solver="exact" if nm == 1 else "lsmr",
                                 x_scale="jac", xtol=1e-10, ftol=1e-10, gtol=1e-10,
                                 max_nfev=100 * nm)
        self.nfev += res.nfev
        return res


def _refine_starts(ref, starts, more_starts=None):
    """The lowest-cost single-mode solution over the linear ``starts``, then over the starts
    ``more_starts(best_cost)`` returns (other delay basins; a later start replaces the best
    only when clearly lower, so a fit already in the best basin keeps its exact numbers)."""
    best = None
    for tau0, modes0 in starts:
        res = ref.solve(ref.pack(tau0, modes0), 1)
        if best is None or res.cost < best.cost:
            best = res
    if more_starts is not None:
        for tau0, modes0 in more_starts(2.0 * best.cost):
            res = ref.solve(ref.pack(tau0, modes0), 1)
            if res.cost < best.cost * (1.0 - 1e-6):
                best = res
    return best


def _fit_metrics(prob, best, w, modes, weighting_used, taus, starts, nfev):
    """The ``metrics`` of :class:`~.plant_fit_result.PlantFit` up to ``converged`` (residual
    statistics, sizes, delay search, solver outcome)."""
    x = best.x
    r = prob.complex_residual(x)
    rms_log = float(np.sqrt(np.mean(np.abs(r) ** 2)))
    return {
        "rms_log_error": rms_log,
        "n_points": int(w.size),
        "freq_range_hz": [float(w[0] / 2 / math.pi), float(w[-1] / 2 / math.pi)],
        "rms_mag_db": float(np.sqrt(np.mean((20 / math.log(10) * r.real) ** 2))),
        "rms_phase_deg": float(np.degrees(np.sqrt(np.mean(r.imag ** 2)))),
        "max_abs_log_error": float(np.max(np.abs(r))),
        "n_params": int(len(x)),
        "n_modes": int(len(modes)),
        "weighting": weighting_used,
        "delay_search": {"n_trials": int(taus.size), "step_s": float(taus[1] - taus[0]) if taus.size > 1 else 0.0,
                         "max_s": float(taus[-1]), "starts_s": [s[0] for s in starts]},
        "nfev": int(nfev),
        "status": str(best.message),
        "converged": bool(best.status > 0 and np.all(np.isfinite(x))),
    }


def _bound_note(best, fit_delay, ci, note):
    """Add to ``note`` the primary parameters that ended on a bound of the box (their interval
    is then not meaningful); returns ``(note, undetermined)``, the sorted names of ``k``,
    ``wn_rad_s``, ``zeta`` that are on a bound or have no interval in ``ci``."""
    names = (["delay_s"] if fit_delay else []) + ["k", "wn_rad_s", "zeta"]
    at_bound = [n for n, a in zip(names, best.active_mask[:len(names)])
                if a != 0 and n != "delay_s"]
    if at_bound:
        extra_note = ", ".join(at_bound) + " at the bound of its search range"
        note = f"{note}; {extra_note}" if note else extra_note
    undetermined = sorted(set(at_bound) | {n for n in ("k", "wn_rad_s", "zeta")
                                           if ci.get(n) is None})
    return note, undetermined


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
