"""The :class:`~.plant_fit_result.PlantFit` of a modal fit (docs/model.md#plant-identification):
the modes in order of frequency, the whole modal :class:`~fsmtune.plant.PlantModel`, the
covariance of every parameter in physical units, and the plant's 95 % intervals from it.
"""
from __future__ import annotations

import math
import time

import numpy as np

from ..plant import PlantModel
from .plant_fit_modal import _flags
from .plant_fit_result import PlantFit


def physical_covariance(cov, fit_delay, feedthrough, modes, order):
    """``{"names", "matrix"}``: the covariance ``cov`` of the fitted vector
    ``[tau?, (k, ln wn, ln zeta) per mode, d?]`` moved to ``delay_s``, ``k[i]``,
    ``wn_rad_s[i]``, ``zeta[i]``, ``feedthrough`` (first order: ``d wn = wn·d ln wn``), the
    modes numbered 1.. in the order ``order`` (indices into ``modes``, ``(k, wn, zeta)``)."""
    if cov is None:
        return None
    o = 1 if fit_delay else 0
    names, rows = [], []
    n = cov.shape[0]

    def row(col, scale=1.0):
        r = np.zeros(n)
        r[col] = scale
        return r

    if fit_delay:
        names.append("delay_s")
        rows.append(row(0))
    for pos, i in enumerate(order, start=1):
        k, wn, z = modes[i]
        names += [f"k[{pos}]", f"wn_rad_s[{pos}]", f"zeta[{pos}]"]
        rows += [row(o + 3 * i), row(o + 3 * i + 1, wn), row(o + 3 * i + 2, z)]
    if feedthrough:
        names.append("feedthrough")
        rows.append(row(n - 1))
    T = np.array(rows)
    return {"names": names, "matrix": T @ cov @ T.T}


def modal_result(fit, order_record, w, weighting_used, taus, starts, nfev, units, hi_tau, t0,
                 common):
    """The :class:`PlantFit` of the modal fit ``fit`` (a ``plant_fit_modal._Fit``)."""
    from scipy.special import stdtrit

    from .plant_fit_modal import covariance

    prob = fit.prob
    tau, k, wn, z, d = prob.unpack(fit.x)
    modes = fit.modes
    order = [int(i) for i in np.argsort(wn)]
    sorted_modes = [modes[i] for i in order]
    # the dominant mode: the largest gain, but not one of a (nearly) cancelling pair, whose
    # members' gains are large only against each other (two modes 1 Hz apart imitating one
    # residue with an s term; their damping is not determined on its own)
    paired = {i for i, why in _flags(fit, None, w).items() if "cancels" in why}
    cand = [j for j, i in enumerate(order) if i not in paired] or list(range(len(order)))
    dom = max(cand, key=lambda j: abs(sorted_modes[j][0]))
    plant = PlantModel.modal(sorted_modes, float(tau), float(d), dominant=dom, **units)

    n_res = 2 * w.size
    cov_x = covariance(fit, n_res)
    cov = physical_covariance(cov_x, prob.fit_delay, prob.feedthrough, modes, order)
    dof = n_res - fit.n_params
    q = float(stdtrit(max(dof, 1), 0.975))
    notes = []
    ci = {"k": None, "wn_rad_s": None, "zeta": None, "delay_s": None}
    o = 1 if prob.fit_delay else 0
    if cov_x is None:
        notes.append("Jacobian rank deficient at the optimum: no intervals")
    else:
        g = np.zeros(cov_x.shape[0])
        g[o:o + 3 * len(modes):3] = 1.0
        if prob.feedthrough:
            g[-1] = 1.0
        sd_k = math.sqrt(abs(float(g @ cov_x @ g)))
        ci["k"] = (plant.k - q * sd_k, plant.k + q * sd_k)
        i = order[dom]
        for name, val, j in (("wn_rad_s", plant.wn_rad_s, o + 3 * i + 1),
                             ("zeta", plant.zeta, o + 3 * i + 2)):
            sd = math.sqrt(abs(cov_x[j, j]))
            if q * sd > 5.0:
                notes.append(f"{name} not determined by the data (relative sd {sd:.3g} in log)")
            else:
                ci[name] = (val * math.exp(-q * sd), val * math.exp(q * sd))
        if prob.fit_delay:
            sd = math.sqrt(abs(cov_x[0, 0]))
            ci["delay_s"] = (max(tau - q * sd, 0.0), tau + q * sd)
    # an exact fit (no residual) makes every interval zero: a dominant mode that takes no part
    # in the response is still not determined by it
    kd, wd, zd = sorted_modes[dom]
    sw = 1j * w
    part = np.abs(kd * wd * wd / (sw * sw + 2 * zd * wd * sw + wd * wd)) / np.abs(prob.rational(fit.x))
    if float(np.max(part)) < 1e-3:
        ci["wn_rad_s"] = ci["zeta"] = None
        notes.append("the dominant mode takes no part in the response: wn, zeta not determined")
    if not prob.fit_delay:
        ci["delay_s"] = (0.0, 0.0)
        notes.append("delay fixed at 0 (--no-delay)")
    elif tau <= 1e-12:
        notes.append("delay at its lower bound 0: interval clipped at 0")
    elif tau >= hi_tau * (1 - 1e-9):
        notes.append("delay at the upper end of the search: raise delay_max_s")
    notes.append(f"k is the low-frequency gain of {len(modes)} modes"
                 + (" and the feedthrough" if prob.feedthrough else "")
                 + "; wn, zeta are the dominant mode's")

    r = prob.complex_residual(fit.x)
    metrics = {
        "rms_log_error": float(np.sqrt(np.mean(np.abs(r) ** 2))),
        "n_points": int(w.size),
        "freq_range_hz": [float(w[0] / 2 / math.pi), float(w[-1] / 2 / math.pi)],
        "rms_mag_db": float(np.sqrt(np.mean((20 / math.log(10) * r.real) ** 2))),
        "rms_phase_deg": float(np.degrees(np.sqrt(np.mean(r.imag ** 2)))),
        "max_abs_log_error": float(np.max(np.abs(r))),
        "n_params": int(fit.n_params),
        "n_modes": len(modes),
        "weighting": weighting_used,
        "delay_search": {"n_trials": int(taus.size),
                         "step_s": float(taus[1] - taus[0]) if taus.size > 1 else 0.0,
                         "max_s": float(taus[-1]), "starts_s": [s[0] for s in starts]},
        "nfev": int(nfev),
        "status": "converged" if fit.converged else "iteration limit of the modal refinement",
        "converged": bool(fit.converged and np.all(np.isfinite(fit.x))),
        "undetermined": sorted(n for n in ("k", "wn_rad_s", "zeta") if ci[n] is None),
        "order": order_record,
    }
    extra = tuple({"k": m[0], "wn_rad_s": m[1], "zeta": m[2]}
                  for j, m in enumerate(sorted_modes) if j != dom)
    metrics["fit_time_s"] = time.perf_counter() - t0
    return PlantFit(plant=plant, ci95=ci, metrics=metrics, ci95_note="; ".join(notes),
                    extra_modes=extra, covariance=cov, **common)
