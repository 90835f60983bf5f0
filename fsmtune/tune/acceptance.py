"""The acceptance test of a tuned set: exact simulations on the nominal plant and the variants.

A set is accepted when, simulated exactly (non-smooth, the run's noise seed): no scenario
diverges; ``Ms`` of the linear part is within the bound; the observer is stable on its own; the
learning (ILC) converges monotonically on every trial; the steady state does not ride the
actuator limit; and on each robustness variant (``k ×0.7``, ``×1.3``, ``wn ×0.8``, ``×1.2``, one
extra frame of delay; docs/model.md#robustness-variants) no scenario diverges and its RMSE is
at most 3× nominal. See docs/tuning.md#acceptance.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..controllers.base import ParamSet

__all__ = ["Acceptance", "acceptance", "robustness_variants", "limiting_mode", "rejection_text",
           "VARIANT_NAMES", "RMSE_RATIO_MAX"]

#: robustness variants (docs/model.md#robustness-variants): (name, k factor, wn factor, extra frames)
_VARIANTS = (("k x0.7", 0.7, 1.0, 0), ("k x1.3", 1.3, 1.0, 0), ("wn x0.8", 1.0, 0.8, 0),
             ("wn x1.2", 1.0, 1.2, 0), ("delay +1 frame", 1.0, 1.0, 1))
VARIANT_NAMES = tuple(v[0] for v in _VARIANTS)
#: a variant may at most triple the nominal RMSE of a scenario
RMSE_RATIO_MAX = 3.0
#: variants simulated inside the cost (the ones that break nonlinear loops first: more gain,
#: more delay); all five are checked exactly at the end
_COST_VARIANTS = ("k x1.3", "delay +1 frame")
#: fraction of metric-window samples allowed at the actuator limit
_SAT_FRACTION_MAX = 0.01


def _f(x):
    return float(x) if x is not None and math.isfinite(float(x)) else None


def robustness_variants(plant, scenarios):
    """The five robustness variants of a loop (docs/model.md#robustness-variants).

    Parameters
    ----------
    plant : PlantModel
        The nominal plant; a variant scales its static gain ``k`` (×0.7, ×1.3) or its natural
        frequency ``wn`` (×0.8, ×1.2; ``ζ`` kept).
    scenarios : sequence of Scenario
        The nominal scenarios; the ``delay +1 frame`` variant adds one frame to each one's
        ``delay_frames`` (the controller stays designed for the nominal delay).

    Returns
    -------
    list of (str, PlantModel, tuple of Scenario)
        ``(name, plant_variant, scenarios_variant)`` in the order of :data:`VARIANT_NAMES`.
    """
    out = []
    for name, kf, wf, extra in _VARIANTS:
        pv = plant.scaled(k=kf, wn=wf)
        scs = tuple(sc.with_overrides(delay_frames=sc.delay_frames + extra) for sc in scenarios) if extra \
            else tuple(scenarios)
        out.append((name, pv, scs))
    return out



@dataclass(frozen=True)
class Acceptance:
    """Exact-simulation verdict on one parameter set.

    Attributes
    ----------
    accepted : bool
    reasons : tuple of str
        Why not (empty when accepted).
    nominal : SimResult
        Exact simulation on the nominal plant (``predicted``).
    sensitivity_peak : float
        ``Ms`` of the linear part (:func:`fsmtune.sim.analysis.sensitivity_peak`).
    eso_spectral_radius : float or None
    variants : tuple of (name, SimResult)
        Empty with ``robust=False``.
    """

    accepted: bool
    reasons: tuple
    nominal: object
    sensitivity_peak: float
    eso_spectral_radius: float | None
    variants: tuple = ()

    def robustness_dict(self, max_sensitivity) -> dict:
        """The ``robustness`` block of ``params.json``."""
        d = {"sensitivity_peak": _f(self.sensitivity_peak), "max_sensitivity": float(max_sensitivity),
             "eso_spectral_radius": _f(self.eso_spectral_radius)}
        norms = [s.ilc_convergence_norm for s in self.nominal.scenarios if s.ilc_convergence_norm is not None]
        if norms:
            d["ilc_convergence_norm"] = {s.name: _f(s.ilc_convergence_norm) for s in self.nominal.scenarios}
        d["rmse_ratio_max"] = RMSE_RATIO_MAX
        d["variants"] = [{"name": name, "rmse": {s.name: _f(s.rmse) for s in sim.scenarios},
                          "diverged": bool(sim.diverged),
                          "rmse_ratio": {s.name: _f(s.rmse / n.rmse) if n.rmse > 0 else None
                                         for s, n in zip(sim.scenarios, self.nominal.scenarios)}}
                         for name, sim in self.variants]
        return d


def _variant_reasons(name, sim, nominal) -> list:
    """What rejects a set on the variant ``name`` (its simulation ``sim``): a scenario that
    diverges, or whose RMSE exceeds :data:`RMSE_RATIO_MAX` × its nominal one."""
    out = []
    for s, n in zip(sim.scenarios, nominal.scenarios):
        if s.diverged:
            out.append(f"{name}: diverges on {s.name}")
        elif s.rmse > RMSE_RATIO_MAX * n.rmse:
            out.append(f"{name}: RMSE {s.rmse:.3g} > {RMSE_RATIO_MAX:g} x nominal "
                       f"{n.rmse:.3g} on {s.name}")
    return out


def acceptance(plant, ps: ParamSet, scenarios, hysteresis=None, *, seed=0, max_sensitivity=2.0,
               robust=True, nominal=None, executor=None, early_exit=False) -> Acceptance:
    """Simulate ``ps`` exactly on the nominal plant and (``robust``) every robustness variant,
    and say whether it may be written as a success (see the module docstring and
    docs/tuning.md#acceptance).

    Parameters
    ----------
    plant : PlantModel
        The nominal plant.
    ps : ParamSet
        The candidate set (its ``u_max`` enables the saturation check).
    scenarios : sequence of Scenario
        The run's scenarios; the first one's ``delay_frames`` and ``ts_s`` (s) are the loop's
        for the ``Ms`` check.
    hysteresis : object, optional
        Hysteresis model in front of the plant, in every simulation.
    seed : int
        Noise seed of every simulation.
    max_sensitivity : float
        Bound on ``Ms`` of the linear part of the nominal loop (dimensionless).
    robust : bool
        Simulate the robustness variants (only when the nominal run does not diverge): no
        divergence and RMSE at most :data:`RMSE_RATIO_MAX` × nominal on every scenario.
    nominal : SimResult, optional
        ``simulate(plant, ps, scenarios, hysteresis, seed=seed, analysis=False)`` when the
        caller has it already (it is not simulated again).
    executor : concurrent.futures.Executor, optional
        Runs the variants' simulations as tasks (all at once); ``None``: one after the other here.
    early_exit : bool
        Skip the variants' simulations when a check of the nominal loop already rejects the set,
        and the other variants when one of ``k x1.3`` and ``delay +1 frame`` (simulated first)
        does (the reasons then name only the checks made). On an executor those first ones
        start before the nominal loop's ``Ms`` and observer checks, and their results are
        then left unused.

    Returns
    -------
    Acceptance
    """
    from ..controllers.eso import eso_form, eso_spectral_radius
    from ..sim.analysis import sensitivity_peak
    from ..sim.simulate import simulate

    from .tasks import Runner, simulate_task

    reasons = []
    if nominal is None:
        nominal = simulate(plant, ps, scenarios, hysteresis, seed=seed, analysis=False)
    for s in nominal.scenarios:
        if s.diverged:
            reasons.append(f"diverges on {s.name}")
        if s.ilc_convergence_norm is not None and not s.ilc_convergence_norm < 1.0:
            reasons.append(f"ILC norm {s.ilc_convergence_norm:.3g} >= 1 on {s.name}")
    runner = Runner(executor)
    vs, groups, first = [], [], None
    if robust and not nominal.diverged and not (early_exit and reasons):
        vs = robustness_variants(plant, scenarios)
        # with early_exit, the variants that break loops first (those the tuner's cost
        # simulates) go first, and a failure there skips the others
        groups = ([[v for v in vs if v[0] in _COST_VARIANTS],
                   [v for v in vs if v[0] not in _COST_VARIANTS]] if early_exit else [vs])
        # the first group runs on the executor while the nominal loop is checked here
        first = [runner.submit(simulate_task, pv, ps, scs, hysteresis, seed)
                 for _, pv, scs in groups[0]]
    ms = sensitivity_peak(plant, ps, scenarios[0].delay_frames, scenarios[0].ts_s)
    if not ms <= max_sensitivity:
        reasons.append(f"sensitivity peak Ms = {ms:.3g} > {max_sensitivity:g}")
    rho = None
    law = ps.law
    if hasattr(law, "feedback"):
        from ..controllers.base import NUMPY

        eff = law._ps(ps)
        rho = eso_spectral_radius(law.derive(NUMPY, eff, ps.gains), eso_form(eff))
        if not rho < 1.0:
            reasons.append(f"ESO spectral radius {rho:.4g} >= 1 (observer unstable on its own)")
    if math.isfinite(ps.u_max):
        for s, sc in zip(nominal.scenarios, scenarios):
            if s.u is not None and not s.diverged:
                frac = float(np.mean(np.abs(s.u[sc.metric_mask]) >= 0.999 * ps.u_max))
                if frac > _SAT_FRACTION_MAX:
                    reasons.append(f"saturated in {100 * frac:.1f} % of the metric window on {s.name}")
    variants = []
    if vs and not (early_exit and reasons):
        found = {}
        for i, group in enumerate(groups):
            if any(why for _, why in found.values()):
                break
            futs = first if i == 0 else [runner.submit(simulate_task, pv, ps, scs, hysteresis, seed)
                                         for _, pv, scs in group]
            for (name, _, _), fut in zip(group, futs):
                sim = fut.result()
                found[name] = (sim, _variant_reasons(name, sim, nominal))
        for name, _, _ in vs:  # in the variants' own order, whichever ran first
            if name in found:
                variants.append((name, found[name][0]))
                reasons += found[name][1]
    return Acceptance(not reasons, tuple(reasons), nominal, ms, rho, tuple(variants))


def limiting_mode(plant, ps: ParamSet, scenarios) -> str | None:
    """For a modal plant, which mode limits the loop: the one whose frequency, folded into
    ``[0, π/Ts]`` by the sampling, lies nearest the sensitivity peak (or, for an unstable
    linear loop, the frequency of its largest closed-loop pole). ``None`` for a single mode.

    Parameters
    ----------
    plant : PlantModel
        The plant.
    ps : ParamSet
        The rejected candidate.
    scenarios : sequence of Scenario
        The run's scenarios (the first gives the period and camera delay).
    """
    if not getattr(plant, "is_modal", False):
        return None
    from ..sim.analysis import analyse_loop, closed_loop_ss

    ts, D = scenarios[0].ts_s, scenarios[0].delay_frames
    la = analyse_loop(plant, ps, delay_frames=D, ts_s=ts)
    if la.stable and np.isfinite(la.w_ms_rad_s):
        w, what = float(la.w_ms_rad_s), f"the sensitivity peak (Ms {la.ms:.3g})"
    else:
        A = closed_loop_ss(plant, ps, D, ts)[0]
        lam = np.linalg.eigvals(A)
        z = lam[int(np.argmax(np.abs(lam)))]
        w, what = abs(float(np.angle(z))) / ts, "the unstable closed-loop pole"
    ws = 2 * math.pi / ts

    def folded(wn):
        return abs(((wn + ws / 2) % ws) - ws / 2)

    i = int(np.argmin([abs(folded(m[1]) - w) for m in plant.all_modes]))
    k, wn, z = plant.all_modes[i]
    return (f"{what} is at {w / (2 * math.pi):.4g} Hz, where the mode at {wn / (2 * math.pi):.4g} Hz "
            f"(k {k:.3g}, zeta {z:.3g}) appears after sampling at {1 / ts:g} Hz")


def rejection_text(plant, ps: ParamSet, scenarios, reasons) -> str:
    """Why a tuned set was not accepted, one line: its ``reasons`` and, on a modal plant, the
    mode that limits it (:func:`limiting_mode`).

    Parameters
    ----------
    plant : PlantModel
        The plant.
    ps : ParamSet
        The rejected set.
    scenarios : sequence of Scenario
        The run's scenarios.
    reasons : sequence of str
        The acceptance test's reasons.
    """
    where = limiting_mode(plant, ps, scenarios)
    return "; ".join(reasons) + (f" ({where})" if where else "")

