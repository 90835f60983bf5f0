"""``tune``: robust auto-tuning of a controller kind over simulated closed loops (issue 5).

Procedure (one call of :func:`tune`):

1. The kind's discrete choices are enumerated as :class:`~fsmtune.tune.space.Space` objects
   (observer model/discretisation for the ADRC kinds). A space whose linear constraints cannot
   be met anywhere (a Sobol screen of the linear checks) is skipped, with the reason recorded.
2. Each space is solved by :func:`fsmtune.tune.optimize.solve`: differential evolution on the
   smoothed cost, then L-BFGS-B polish of the DE point, the paper's gains and a bandwidth-rule
   start, through the smoothing stages (``eps`` tightened).
3. The best candidates are simulated *exactly* (non-smooth :func:`~fsmtune.sim.simulate.simulate`)
   and accepted or rejected (:func:`acceptance`): no divergence, ``Ms ≤ max_sensitivity`` of the
   linear part, ESO spectral radius < 1, ILC norm < 1 on every trial, steady state not riding
   the actuator limit, and on each robustness variant (CONTROL.md: ``k ×0.7``, ``×1.3``,
   ``wn ×0.8``, ``×1.2``, one extra frame of delay) no divergence and RMSE at most 3× nominal on
   every scenario. The best accepted candidate (by exact nominal mean square) is the result.
4. ``improved-adrc-ilc``: steps 1–3 tune the feedback part (``improved-adrc`` gains), its polish
   with a stability margin on every robustness variant (linear spectral radius ≤ 0.98, budget key
   ``variant_radius_ilc``: a variant pole at 0.999 — typically at Nyquist with one extra frame —
   rings for seconds, an aperiodic error the learning cannot remove, so that variant's RMSE stays
   far above 3× the learned nominal); then the
   learning — architecture (``serial``/``parallel``), lead, Q-filter and forgetting enumerated,
   screened by the lifted ILC norm, ``P``, ``Γ`` (and ``φ``) optimised on the unrolled trials —
   and steps 3 again on the whole set.

All figures in the result come from the exact simulation with the run's noise seed.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace

import numpy as np

from ..controllers.base import ParamSet
from ..controllers.registry import check_names
from ..errors import AcceptanceError
from .analytic import LinearProblem, is_linear_loop
from .optimize import BAD, RATE_WEIGHT, Problem, StartResult, solve
from .space import (FEEDBACK_KIND, KIND_NAMES, Space, bandwidth_start, feedback_spaces, ilc_spaces,
                    paper_start)

__all__ = ["TuneResult", "Acceptance", "tune", "acceptance", "robustness_variants", "baseline_params",
           "ilc_trial_for",
           "BUDGETS", "VARIANT_NAMES", "RMSE_RATIO_MAX"]

#: robustness variants of CONTROL.md: (name, k factor, wn factor, extra frames)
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

#: solver effort: DE population factor and generations, polish iterations per stage, smoothing
#: stages, candidates simulated exactly per space, starts kept into the later stages, spaces
#: polished (best by global objective), ILC learning spaces optimised and their DE effort, the
#: bound on the linear loop's spectral radius on every robustness variant for the ILC kind's
#: feedback part
BUDGETS = {
    "default": dict(popsize=5, maxiter_global=10, maxiter_polish=(30, 20), eps=(1.0, 0.1), per_space=2,
                    keep=1, polish_spaces=2, polish_spaces_ilc=2, ilc_spaces=2, ilc_popsize=5, ilc_maxiter=6,
                    jit=True, variant_radius_ilc=0.98, variant_radius=0.999, screen_start=True,
                    **{"global": True}),
    "fast": dict(popsize=4, maxiter_global=4, maxiter_polish=(15,), eps=(1.0,), per_space=1, keep=1,
                 polish_spaces=1, ilc_spaces=1, ilc_popsize=4, ilc_maxiter=3, jit=False,
                 variant_radius_ilc=0.98),
}


def _f(x):
    return float(x) if x is not None and math.isfinite(float(x)) else None


def robustness_variants(plant, scenarios):
    """``[(name, plant_variant, scenarios_variant)]`` for the CONTROL.md robustness variants."""
    out = []
    for name, kf, wf, extra in _VARIANTS:
        pv = plant.scaled(k=kf, wn=wf)
        scs = tuple(sc.with_overrides(delay_frames=sc.delay_frames + extra) for sc in scenarios) if extra \
            else tuple(scenarios)
        out.append((name, pv, scs))
    return out


def baseline_params(kind, plant, ts_s, delay_frames, u_max) -> ParamSet:
    """The baseline of a kind: the paper's gains where they exist (``paper:improved-adrc``,
    ``paper:improved-adrc-ilc``; ``adrc`` with the paper's TD/ESO and the NLSEF defaults), else
    the law's defaults (``integrator``/``pid``; ``k`` set to the plant's static gain, which the
    integrator normalises by). ``Ts``, delay and actuator limit those of the run."""
    from ..controllers.base import get_law
    from ..controllers.presets import PRESETS

    if kind in ("improved-adrc", "improved-adrc-ilc"):
        ps = PRESETS[f"paper:{kind}"]
        return ParamSet(kind, ts_s, delay_frames, u_max, ps.gains, ps.options)
    if kind == "adrc":
        src = PRESETS["paper:improved-adrc"]
        law = get_law("adrc")
        gains = {k: v for k, v in src.gains.items() if k in law.gain_names}
        return ParamSet(kind, ts_s, delay_frames, u_max, gains,
                        {k: v for k, v in src.options.items() if k in law.default_options})
    gains = dict(get_law(kind).defaults)
    if kind == "integrator":
        gains["k"] = plant.k
    return ParamSet(kind, ts_s, delay_frames, u_max, gains, {})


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


def acceptance(plant, ps: ParamSet, scenarios, hysteresis=None, *, seed=0, max_sensitivity=2.0,
               robust=True) -> Acceptance:
    """Simulate ``ps`` exactly on the nominal plant and (``robust``) every robustness variant,
    and say whether it may be written as a success (see the module docstring)."""
    from ..controllers.eso import eso_form, eso_spectral_radius
    from ..sim.analysis import sensitivity_peak
    from ..sim.simulate import simulate

    reasons = []
    nominal = simulate(plant, ps, scenarios, hysteresis, seed=seed, analysis=False)
    for s in nominal.scenarios:
        if s.diverged:
            reasons.append(f"diverges on {s.name}")
        if s.ilc_convergence_norm is not None and not s.ilc_convergence_norm < 1.0:
            reasons.append(f"ILC norm {s.ilc_convergence_norm:.3g} >= 1 on {s.name}")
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
    if robust and not nominal.diverged:
        for name, pv, scs in robustness_variants(plant, scenarios):
            sim = simulate(pv, ps, scs, hysteresis, seed=seed, analysis=False)
            variants.append((name, sim))
            for s, n in zip(sim.scenarios, nominal.scenarios):
                if s.diverged:
                    reasons.append(f"{name}: diverges on {s.name}")
                elif s.rmse > RMSE_RATIO_MAX * n.rmse:
                    reasons.append(f"{name}: RMSE {s.rmse:.3g} > {RMSE_RATIO_MAX:g} x nominal "
                                   f"{n.rmse:.3g} on {s.name}")
    return Acceptance(not reasons, tuple(reasons), nominal, ms, rho, tuple(variants))


@dataclass(frozen=True)
class TuneResult:
    """The outcome of :func:`tune`.

    Attributes
    ----------
    params : ParamSet
        The tuned parameter set (the best accepted one; if none was accepted, the best candidate).
    accepted : bool
    reasons : tuple of str
        Why the result was rejected (empty when accepted).
    predicted : SimResult
        Exact simulation of ``params`` on the nominal plant (noise seed ``seed``).
    baseline : SimResult or None
        The same for :func:`baseline_params`.
    robustness : dict
        ``sensitivity_peak``, ESO radius, ILC norms and, per variant, ``name``, ``rmse`` per
        scenario, ``diverged`` (the ``robustness`` block of ``params.json``).
    solver : dict
        ``status``, ``iterations``, ``wall_s``, ``cost_before``, ``cost_after``, ``starts``
        (one entry per start and space), ``global`` (per space), ``spaces`` (skipped spaces and
        why), ``acceptance``, ``seed``, ... (the ``solver`` block).
    seed : int
    """

    params: ParamSet
    accepted: bool
    reasons: tuple
    predicted: object
    baseline: object
    robustness: dict
    solver: dict
    seed: int = 0

    def predicted_dict(self) -> dict:
        return {**self.predicted.to_dict(), "seed": self.seed}

    def to_dict(self) -> dict:
        """The ``params.json`` document (schema ``fsmtune.params/1``)."""
        from ..controllers.presets import params_document

        base = None if self.baseline is None else {**self.baseline.to_dict(), "seed": self.seed}
        return params_document(self.params, predicted=self.predicted_dict(), baseline=base,
                               robustness=self.robustness, solver=self.solver)

    @classmethod
    def from_dict(cls, d) -> "TuneResult":
        """Rebuild from a ``params.json`` document written by :meth:`to_dict`."""
        from ..sim.simulate import SimResult

        ps = ParamSet.from_dict({**d, "gains": _primary_gains(d)})
        pred = SimResult.from_dict({k: v for k, v in d["predicted"].items() if k != "seed"})
        base = d.get("baseline")
        base = None if base is None else SimResult.from_dict({k: v for k, v in base.items() if k != "seed"})
        acc = d.get("solver", {}).get("acceptance", {})
        return cls(ps, bool(acc.get("accepted", True)), tuple(acc.get("reasons", ())), pred, base,
                   dict(d.get("robustness", {})), dict(d.get("solver", {})),
                   int(d["predicted"].get("seed", 0)))

    def summary(self) -> str:
        lines = [f"{self.params.controller}: {'accepted' if self.accepted else 'REJECTED'}"
                 f" (Ms {self.robustness.get('sensitivity_peak') or float('inf'):.3g},"
                 f" {self.solver.get('wall_s', 0):.1f} s)"]
        base = {s.name: s for s in self.baseline.scenarios} if self.baseline else {}
        for s in self.predicted.scenarios:
            b = base.get(s.name)
            line = f"{s.name:>12}: rmse {s.rmse:.4g}  max {s.max_abs:.4g}"
            if b is not None:
                line += f"   (baseline {b.rmse:.4g})"
            if s.ilc_convergence_norm is not None:
                line += f"  ilc norm {s.ilc_convergence_norm:.3g}"
            lines.append(line)
        for r in self.reasons:
            lines.append(f"  rejected: {r}")
        return "\n".join(lines)


def _failure_payload(controller, msg, starts, skipped) -> dict:
    """The JSON payload of a run that produced no candidate at all."""
    return {"controller": controller,
            "solver": {"status": "failed", "starts": starts, "skipped_spaces": skipped,
                       "acceptance": {"accepted": False, "reasons": [msg]}}}


def _load_ps(spec):
    from ..controllers.presets import load_params

    return load_params(spec)


def _primary_gains(d):
    from ..controllers.base import get_law
    from ..controllers.presets import _primary_names

    law = get_law(d["controller"])
    ps0 = ParamSet(d["controller"], options=d.get("options", {}))
    names = _primary_names(law, ps0)
    return {k: v for k, v in d.get("gains", {}).items() if k in names}


def _screen(plant, space, ts, D, max_sensitivity, variants, trial_lens=(), n=64, seed=0,
            radius_max=0.999):
    """Sobol screen of the linear checks: the fraction of feasible points and the best point
    (by the violation), so that hopeless spaces are skipped before anything is compiled."""
    from scipy.stats import qmc

    from .constraints import LinearChecks

    ps = ParamSet(space.kind, ts, D, math.inf, dict(space.fixed), dict(space.options))
    lc = LinearChecks(plant, ps, space.names, D, ts, trial_lens, variants)
    pts = qmc.Sobol(space.dim, scramble=True, seed=seed).random(n)
    best, best_v, n_ok = None, math.inf, 0
    for x in pts:
        pv = space.from_unit(x)
        c = lc(pv)
        if not c.stable:
            continue
        v = max(0.0, c.ms / (0.99 * max_sensitivity) - 1.0)
        if not math.isnan(c.eso_rho):
            v += max(0.0, c.eso_rho - 0.999) * 10
        v += sum(max(0.0, r - radius_max) for r in lc.variant_radii(pv))
        v += sum(max(0.0, nrm / 0.98 - 1.0) for nrm in c.ilc_norms)
        n_ok += v == 0
        if v < best_v:
            best, best_v = x, v
    return n_ok / n, best, best_v


def ilc_trial_for(scs, given=None) -> int:
    """The ILC trial (samples) of a tuning run on the scenarios ``scs``: ``given`` when not
    ``None``, else the least common multiple of their whole-period trials when that is at most
    :data:`~fsmtune.sim.loop.MAX_TRIAL_LEN` (``ValueError`` otherwise, asking for it)."""
    from ..sim.loop import MAX_TRIAL_LEN

    if given is not None:
        n = int(given)
        if n != given or not 1 <= n <= 20000:
            raise ValueError(f"ilc_trial_len must be an integer in [1, 20000], got {given!r}")
        return n
    own = [sc.trial_len for sc in scs]
    n = 1
    for m in own:
        n = n * m // math.gcd(n, m) if m > 0 else 0
        if n == 0 or n > MAX_TRIAL_LEN:
            break
    if 0 < n <= MAX_TRIAL_LEN:
        return n
    long = [f"{sc.name} ({sc.trial_len or 'none'})" for sc in scs if not 0 < sc.trial_len <= MAX_TRIAL_LEN]
    raise ValueError("the scenarios have no common whole-period trial of at most "
                     f"{MAX_TRIAL_LEN} samples (whole-period samples: {', '.join(long) or 'their lcm is longer'});"
                     " give the ILC trial length (--ilc-trial-len N)")


def _lin_variants(plant, D):
    return [(plant.scaled(k=kf, wn=wf), D + extra) for _, kf, wf, extra in _VARIANTS]


def _solve_spaces(plant, spaces, scs, *, ts, D, u_max, hysteresis, seed, max_sensitivity, robust,
                  rate_weight, budget, say, eps_stages, starts_fn):
    """Screen every space, run the global stage on each, then polish the starts of the best
    ``budget['polish_spaces']`` spaces (by their global objective) through the smoothing stages.

    Returns (candidates, starts records, global records, skipped records, iterations)."""
    from .optimize import global_stage

    cands, starts_rec, glob_rec, skipped = [], [], [], []
    iters = 0
    lin_var = _lin_variants(plant, D) if robust else []
    ilc = any(bool(sp.options.get("ilc")) for sp in spaces)
    n_set = int(spaces[0].fixed.get("ilc_trial_len", 0)) if ilc else 0
    trial_lens = sorted({n_set or sc.trial_len for sc in scs}) if ilc else ()
    cvars = [v for v in robustness_variants(plant, scs) if v[0] in _COST_VARIANTS] if robust else []
    radius_max = float(budget.get("variant_radius", 0.999))
    linear = bool(spaces) and is_linear_loop(spaces[0].kind, u_max, scs, hysteresis)

    def build(sp, e, shared=None, radius=radius_max):
        # one objective for the global stage and the polish: the same constraints and margins
        if linear:
            return LinearProblem(plant, sp, scs, ts_s=ts, delay_frames=D,
                                 max_sensitivity=max_sensitivity, rate_weight=rate_weight,
                                 variants=lin_var, cost_variants=cvars, ratio_max=RMSE_RATIO_MAX,
                                 variant_radius_max=radius)
        return Problem(plant, sp, scs, ts_s=ts, delay_frames=D, u_max=u_max, hysteresis=hysteresis,
                       eps=e, max_sensitivity=max_sensitivity, rate_weight=rate_weight, seed=seed,
                       variants=lin_var, jit=budget.get("jit", True), cost_variants=cvars,
                       ratio_max=RMSE_RATIO_MAX, variant_radius_max=radius, shared=shared)

    # phase A: screen, first stage, global search — for every space
    stage_a = []
    for sp in spaces:
        frac, xbest, vbest = _screen(plant, sp, ts, D, max_sensitivity, lin_var, trial_lens, seed=seed)
        if frac == 0.0 and vbest > 0.5:
            skipped.append({"space": sp.label, "reason": f"no Sobol point meets the linear constraints "
                                                         f"(best violation {vbest:.3g})"})
            say(f"[{sp.label}] skipped: no point of the screen meets the linear constraints")
            continue
        t0 = time.perf_counter()
        P1 = build(sp, eps_stages[0])
        say(f"[{sp.label}] built stage 1 in {time.perf_counter() - t0:.1f} s "
            f"(screen: {100 * frac:.0f} % feasible)")
        starts = starts_fn(sp)
        if xbest is not None and frac < 0.05 and budget.get("screen_start", True):
            starts.append(("screen", xbest))
        if budget.get("global", True):
            glob, xg, fg = global_stage(P1, starts, seed, popsize=budget["popsize"],
                                        maxiter=budget["maxiter_global"], progress=say)
            glob_rec.append(glob)
            iters += glob["iterations"]
            starts.append(("global", xg))
        else:
            fg = min((P1.objective(x) for _, x in starts), default=BAD)
        stage_a.append((fg, sp, P1, starts))
    # phase B: polish the most promising spaces
    stage_a.sort(key=lambda t: t[0])
    for rank, (fg, sp, P1, starts) in enumerate(stage_a):
        if rank >= budget.get("polish_spaces", len(stage_a)) or fg >= BAD:
            skipped.append({"space": sp.label, "reason": f"not polished: global objective {fg:.4g} "
                                                         f"ranks {rank + 1} of {len(stage_a)}"})
            say(f"[{sp.label}] not polished (global objective {fg:.4g}, rank {rank + 1})")
            continue
        t0 = time.perf_counter()
        probs = [P1] + [build(sp, e, shared=P1) for e in eps_stages[1:]]
        if len(probs) > 1:
            say(f"[{sp.label}] built stages 2..{len(probs)} in {time.perf_counter() - t0:.1f} s")
        res, _ = solve(probs, starts, seed, run_global=False, maxiter_polish=budget["maxiter_polish"],
                       keep=budget.get("keep", 2), progress=say)
        iters += sum(r.iterations for r in res)
        starts_rec += [r.to_dict() for r in res]
        ok = sorted((r for r in res if math.isfinite(r.f_end) and r.f_end != BAD and r.f_end != BAD + 1.0),
                    key=lambda r: (not r.feasible, r.f_end))
        # distinct candidates only (starts often converge to the same point)
        seen = []
        for r in ok:
            if any(np.allclose(r.x, s.x, atol=1e-4) for s in seen):
                continue
            seen.append(r)
            if len(seen) >= budget["per_space"]:
                break
        cands += [(sp, r) for r in seen]
    return cands, starts_rec, glob_rec, skipped, iters


def _pick(plant, cands, scs, hysteresis, *, ts, D, u_max, seed, max_sensitivity, robust, say):
    """Exact nominal simulation of each candidate, then acceptance in order of exact cost until
    one is accepted. Returns (best_ps, Acceptance, space, StartResult, records)."""
    from ..sim.simulate import simulate

    scored = []
    for sp, r in cands:
        ps = ParamSet(sp.kind, ts, D, u_max, r.gains, dict(sp.options))
        sim = simulate(plant, ps, scs, hysteresis, seed=seed, analysis=False)
        ms = [s.rmse ** 2 for s in sim.scenarios]
        score = float(np.mean(ms)) if all(math.isfinite(m) for m in ms) else math.inf
        scored.append((score, ps, sp, r))
        say(f"[{sp.label}] candidate {r.name}: exact mean square {score:.4g}"
            f" (rmse {', '.join(f'{s.rmse:.3g}' for s in sim.scenarios)})")
    scored.sort(key=lambda t: t[0])
    records = []
    first = None
    for score, ps, sp, r in scored:
        if not math.isfinite(score):
            continue
        acc = acceptance(plant, ps, scs, hysteresis, seed=seed, max_sensitivity=max_sensitivity,
                         robust=robust)
        records.append({"space": sp.label, "start": r.name, "exact_mean_square": score,
                        "accepted": acc.accepted, "reasons": list(acc.reasons)})
        say(f"[{sp.label}] candidate {r.name}: {'accepted' if acc.accepted else 'rejected: ' + '; '.join(acc.reasons[:3])}")
        if first is None:
            first = (ps, acc, sp, r)
        if acc.accepted:
            return ps, acc, sp, r, records
    if first is None and scored:
        score, ps, sp, r = scored[0]
        acc = acceptance(plant, ps, scs, hysteresis, seed=seed, max_sensitivity=max_sensitivity,
                         robust=False)
        first = (ps, acc, sp, r)
    if first is None:
        return None, None, None, None, records
    return (*first, records)


def _ilc_screen(plant, spaces, ts, D, trial_lens, max_sensitivity, keep, variants=()):
    """Rank ILC spaces by the best lifted norm over a grid of ``P`` (``Γ``, ``φ`` at their lower
    bounds); returns the ``keep`` best spaces with a norm < 1 and their grid starts."""
    from .constraints import LinearChecks

    ranked = []
    for sp in spaces:
        ps = ParamSet(sp.kind, ts, D, math.inf, dict(sp.fixed), dict(sp.options))
        lc = LinearChecks(plant, ps, (), D, ts, trial_lens, variants)
        A, B, C, Dm = lc.closed_loop(np.zeros(0))
        best = (math.inf, None)
        for pval in np.logspace(-3, math.log10(2.0), 12):
            g = {"ilc_p": pval, "ilc_gamma": 1e-8, "ilc_forget_phi": sp.fixed.get("ilc_forget_phi", 1e-4) or 1e-4}
            nrm = max(lc.ilc_norm(np.zeros(0), n, A, B, C, Dm, g) for n in trial_lens)
            if nrm < 0.98 and variants:
                # the learning must also converge on every robustness variant
                vn = max(lc.variant_ilc_norms(np.zeros(0), g), default=0.0)
                if not vn < 0.999:
                    continue
            # prefer the largest gain that converges monotonically: fastest learning
            if nrm < 0.98 and (best[1] is None or nrm <= best[0] + 1e-3):
                best = (nrm, g)
        if best[1] is not None:
            x = sp.to_unit({k: v for k, v in best[1].items() if k in sp.names})
            ranked.append((best[0], sp, x))
    ranked.sort(key=lambda t: t[0])
    n_ok = len(ranked)
    # one entry per (architecture, lead, Q-filter): the forgetting variants screen alike
    out, seen = [], set()
    for t in ranked:
        o = t[1].options
        key = (o["ilc_arch"], t[1].fixed["ilc_lead"], t[1].fixed["ilc_q_halfwidth"])
        if key not in seen:
            seen.add(key)
            out.append(t)
    return out[:keep], n_ok


@dataclass
class _Run:
    """What one :func:`tune` call works with: its fixed inputs and the solver's records."""

    controller: str
    plant: object
    scs: tuple
    ts: float
    D: int
    umax: float
    hysteresis: object
    seed: int
    max_sensitivity: float
    robust: bool
    rate_weight: float
    bud: dict
    say: object
    eps_stages: tuple
    n_trial: int
    starts: list = field(default_factory=list)
    glob: list = field(default_factory=list)
    skipped: list = field(default_factory=list)
    iters: int = 0

    @property
    def fb_kind(self) -> str:
        return FEEDBACK_KIND.get(self.controller, self.controller)

    def solve(self, spaces, budget, eps_stages, starts_fn) -> list:
        """:func:`_solve_spaces` on this run, its records kept; returns the candidates."""
        cands, s, g, sk, it = _solve_spaces(
            self.plant, spaces, self.scs, ts=self.ts, D=self.D, u_max=self.umax,
            hysteresis=self.hysteresis, seed=self.seed, max_sensitivity=self.max_sensitivity,
            robust=self.robust, rate_weight=self.rate_weight, budget=budget, say=self.say,
            eps_stages=eps_stages, starts_fn=starts_fn)
        self.starts += s
        self.glob += g
        self.skipped += sk
        self.iters += it
        return cands

    def pick(self, cands):
        return _pick(self.plant, cands, self.scs, self.hysteresis, ts=self.ts, D=self.D,
                     u_max=self.umax, seed=self.seed, max_sensitivity=self.max_sensitivity,
                     robust=self.robust, say=self.say)

    def fail(self, msg):
        return AcceptanceError(f"tuning {self.controller}: {msg}",
                               _failure_payload(self.controller, msg, self.starts, self.skipped))


def _resolve_budget(budget, fb_kind) -> dict:
    """The budget dict of a run (a name of :data:`BUDGETS` or keys over ``default``)."""
    if isinstance(budget, str):
        check_names("budget", [budget], tuple(BUDGETS))
        bud = dict(BUDGETS[budget])
    else:
        check_names("budget key", dict(budget), tuple(BUDGETS["default"]))
        bud = {**BUDGETS["default"], **dict(budget)}
    if fb_kind == "improved-adrc":
        # improved-adrc and the feedback part of improved-adrc-ilc are one problem, so that a
        # run tunes it once and learns on top of it (``feedback=``): every observer choice is
        # polished, and the loop keeps a stability margin on every robustness variant — a
        # variant pole near the unit circle rings (aperiodically) for seconds, which no learning
        # removes, so that variant's RMSE would stay far above 3x the learned nominal
        bud["polish_spaces"] = bud.get("polish_spaces_ilc", bud["polish_spaces"])
        bud["variant_radius"] = bud.get("variant_radius_ilc", bud.get("variant_radius", 0.999))
    return bud


def _feedback_stage(run: _Run, feedback):
    """Steps 1–3 of :func:`tune` (or the given ``feedback`` set). Returns ``(ps, acceptance,
    space, start, records, candidates as (space, start) of the feedback kind, cost before,
    cost after)``."""
    fb_kind, is_ilc = run.fb_kind, run.controller == "improved-adrc-ilc"
    if feedback is not None:
        if not is_ilc:
            raise ValueError("feedback= applies to improved-adrc-ilc only")
        fbp = feedback if isinstance(feedback, ParamSet) else _load_ps(feedback)
        if fbp.controller != fb_kind:
            raise ValueError(f"feedback= must be a {fb_kind} parameter set, got {fbp.controller}")
        ps = ParamSet(fb_kind, run.ts, run.D, run.umax, fbp.gains,
                      {k: v for k, v in fbp.options.items() if k != "ilc"})
        run.say("feedback part given: learning only")
        return ps, None, Space(fb_kind, (), ps.gains, ps.options, "given feedback"), None, [], [], None, None

    def starts_fn(sp):
        out = []
        for name, g in (("paper", paper_start(sp)), ("bandwidth", bandwidth_start(sp, run.plant, run.ts, run.D))):
            if g and all(n in g for n in sp.names):
                out.append((name, sp.to_unit(g)))
        return out

    cands = run.solve(feedback_spaces(run.controller, run.plant, run.ts, run.D), run.bud,
                      run.eps_stages, starts_fn)
    fb_cands = [(replace(sp, kind=fb_kind) if is_ilc else sp, r) for sp, r in cands]
    ps, acc, sp_best, r_best, records = run.pick(fb_cands)
    if ps is None:
        raise run.fail("no candidate could be simulated (every start unstable, diverging or infeasible)")
    return ps, acc, sp_best, r_best, records, fb_cands, r_best.cost_start, r_best.cost_end


def _learning_stage(run: _Run, ps, r_best, fb_cands):
    """Step 4 of :func:`tune`: the learning on top of the feedback set ``ps``. Returns what
    :func:`_pick` returns for the learning candidates (``ps`` is ``None`` when none)."""
    D, bud = run.D, run.bud
    # the feedback candidates close to the chosen one (surrogate cost at most 2x) are
    # screened — a far worse loop leaves a larger residual for the learning and its screen
    # costs ~10 s; the learning goes on the one whose best learning choice has the smallest
    # lifted norm (fastest monotone convergence), the accepted feedback set winning ties
    c_ref = r_best.cost_end if r_best is not None and math.isfinite(r_best.cost_end) else math.inf
    fb_list = [ps] + [ParamSet(run.fb_kind, run.ts, D, run.umax, r.gains, dict(sp.options))
                      for sp, r in fb_cands if dict(r.gains) != dict(ps.gains)
                      and not r.cost_end > 2.0 * c_ref]
    best = None
    for fb_ps in fb_list[:3]:
        fb_opts = {k: v for k, v in fb_ps.options.items() if k != "ilc"}
        lspaces = ilc_spaces(run.controller, dict(fb_ps.gains), fb_opts, D, trial_len=run.n_trial)
        rk, n_ok = _ilc_screen(run.plant, lspaces, run.ts, D, [run.n_trial], run.max_sensitivity,
                               bud["ilc_spaces"], _lin_variants(run.plant, D) if run.robust else ())
        run.say(f"ILC screen on feedback {fb_opts.get('eso_model')}/{fb_opts.get('eso_disc')}: {n_ok} of "
                f"{len(lspaces)} learning choices converge monotonically"
                + (f" (best norm {rk[0][0]:.3g}, {rk[0][1].label})" if rk else ""))
        if rk and (best is None or rk[0][0] < best[0][0][0] - 1e-3):
            best = (rk, fb_ps)
    ranked = best[0] if best else []
    if not ranked:
        run.skipped.append({"space": "ilc", "reason": "no learning choice has a lifted norm < 1 on any "
                                                      "feedback candidate"})
        return None, None, None, None, []
    x0s = {s.label: x0 for _, s, x0 in ranked}
    lbud = {**bud, "popsize": bud["ilc_popsize"], "maxiter_global": bud["ilc_maxiter"],
            "polish_spaces": bud["ilc_spaces"], "maxiter_polish": bud["maxiter_polish"][-1:],
            "variant_radius": 0.999, "screen_start": False}
    # starts of the learning: the norm-grid point and the DE point (a Sobol screen point
    # of the linear checks adds nothing there: the lifted norm is what the grid ranks)
    lcands = run.solve([s for _, s, _ in ranked], lbud, (run.eps_stages[-1],),
                       lambda sp: [("norm-grid", x0s[sp.label])])
    if not lcands:
        return None, None, None, None, []
    return run.pick(lcands)


def tune(plant, controller: str = "improved-adrc-ilc", scenarios="paper-table1", hysteresis=None, *,
         ts_s: float | None = None, delay_frames: int | None = None, u_max: float | None = None,
         noise_rms: float | None = None, seed: int = 0, max_sensitivity: float = 2.0,
         robust: bool = True, rate_weight: float = RATE_WEIGHT, budget="default", progress=None,
         on_reject: str = "raise", feedback=None, ilc_trial_len: int | None = None) -> TuneResult:
    """Tune a controller kind for robust performance on a scenario set (issue 5).

    Parameters
    ----------
    plant : PlantModel, ``'paper'`` or path of a plant.json
    controller : {'improved-adrc-ilc', 'improved-adrc', 'adrc', 'pid', 'integrator'}
    scenarios : set name, scenario file, Scenario or sequence (default ``paper-table1``)
    hysteresis : optional hysteresis model in front of the plant
    ts_s, delay_frames, noise_rms : optional overrides of every scenario (s, frames, output unit)
    u_max : float, optional
        Actuator limit ``|u| ≤ u_max`` (input unit); ``None``: none.
    seed : int
        Seeds the noise of the scenario data and every random choice of the solver (DE, Sobol):
        the same call gives bit-for-bit the same gains and figures.
    max_sensitivity : float
        Bound on ``Ms`` of the linear part (default 2, a modulus margin of 0.5).
    robust : bool
        Check the robustness variants (CONTROL.md); ``False`` skips them (``--no-robust``).
    rate_weight : float
        ``ρ_u`` of the cost (control-rate penalty).
    budget : {'default', 'fast'} or dict
        Solver effort (:data:`BUDGETS`); ``fast`` is for tests and quick looks.
    progress : callable(str), optional
        Receives one line per start and stage (the CLI prints them on stderr).
    feedback : ParamSet or params.json path, optional
        ``improved-adrc-ilc`` only: an ``improved-adrc`` set to learn on top of (steps 1–3 are
        skipped; the whole set is still accepted or rejected on the exact simulations).
    ilc_trial_len : int, optional
        ILC kinds: the trial length (samples) the set learns over and its firmware runs.
        Default: the least common multiple of the scenarios' whole-period trials, when every
        scenario has one and it is at most :data:`~fsmtune.sim.loop.MAX_TRIAL_LEN`; otherwise it
        must be given (``ValueError`` says so).
    on_reject : {'raise', 'return'}
        ``raise``: a result that is not accepted raises :class:`~fsmtune.errors.AcceptanceError`
        whose ``payload`` is :meth:`TuneResult.to_dict` (the reasons in ``solver.acceptance``);
        ``return``: return it with ``accepted = False``.

    Returns
    -------
    TuneResult
    """
    from ..plant import load_plant
    from ..sim.scenarios import get_scenarios
    from ..sim.simulate import simulate

    if controller not in KIND_NAMES:
        raise ValueError(f"unknown controller kind {controller!r}; valid: {', '.join(KIND_NAMES)}")
    if on_reject not in ("raise", "return"):
        raise ValueError("on_reject must be 'raise' or 'return'")
    say = progress or (lambda s: None)
    t_start = time.perf_counter()
    plant = load_plant(plant)
    scs = get_scenarios(scenarios, ts_s=ts_s, delay_frames=delay_frames, noise_rms=noise_rms)
    ts = {sc.ts_s for sc in scs}
    Ds = {sc.delay_frames for sc in scs}
    if len(ts) != 1 or len(Ds) != 1:
        raise ValueError("all scenarios of a tuning run must share ts_s and delay_frames "
                         f"(got ts {sorted(ts)}, delay {sorted(Ds)}); override with ts_s/delay_frames")
    ts, D = ts.pop(), Ds.pop()
    umax = math.inf if u_max is None else float(u_max)
    is_ilc = controller == "improved-adrc-ilc"
    N_trial = ilc_trial_for(scs, ilc_trial_len) if is_ilc else 0
    fb_kind = FEEDBACK_KIND.get(controller, controller)
    bud = _resolve_budget(budget, fb_kind)
    smooth = fb_kind in ("adrc", "improved-adrc")
    eps_stages = tuple(bud["eps"]) if smooth else (None,)
    run = _Run(controller, plant, scs, ts, D, umax, hysteresis, seed, max_sensitivity, robust,
               rate_weight, bud, say, eps_stages, N_trial)

    # -- 1-3: the feedback part -------------------------------------------------------------
    ps, acc, sp_best, r_best, records, fb_cands, cost_before, cost_after = _feedback_stage(run, feedback)
    stage_rec = {"feedback": records}
    # -- 4: learning on top ----------------------------------------------------------------
    if is_ilc:
        if acc is not None and not acc.accepted:
            say("feedback part not accepted; learning is tuned on the best candidate anyway")
        ps2, acc2, sp2, r2, rec2 = _learning_stage(run, ps, r_best, fb_cands)
        if rec2:
            stage_rec["learning"] = rec2
        if ps2 is not None:
            ps, acc, sp_best, r_best = ps2, acc2, sp2, r2
            cost_after = r2.cost_end
            if cost_before is None:
                cost_before = r2.cost_start
        if not ps.option("ilc", False):
            # no learning set could be tuned: report the feedback part as an ILC set that does not learn
            raise run.fail("no ILC learning choice converges (lifted norm >= 1 for every architecture, "
                           "lead and Q-filter)")
    # -- baseline, report ------------------------------------------------------------------
    base_ps = baseline_params(controller, plant, ts, D, umax)
    try:
        baseline = simulate(plant, base_ps, scs, hysteresis, seed=seed, analysis=False)
    except ValueError:
        baseline = None
    wall = time.perf_counter() - t_start
    solver = {"status": "accepted" if acc.accepted else "rejected",
              "iterations": int(run.iters), "wall_s": round(wall, 3),
              "cost_before": _f(cost_before), "cost_after": _f(cost_after),
              "space": sp_best.label, "start": r_best.name if r_best else None, "seed": int(seed),
              "rate_weight": rate_weight, "eps_stages": [e for e in eps_stages],
              "budget": budget if isinstance(budget, str) else "custom",
              "starts": run.starts, "global": run.glob, "skipped_spaces": run.skipped,
              "candidates": stage_rec,
              "acceptance": {"accepted": acc.accepted, "reasons": list(acc.reasons),
                             "robust": bool(robust)}}
    result = TuneResult(ps, acc.accepted, acc.reasons, acc.nominal, baseline,
                        acc.robustness_dict(max_sensitivity), solver, int(seed))
    say(f"done in {wall:.1f} s: {'accepted' if acc.accepted else 'rejected'}")
    if not acc.accepted and on_reject == "raise":
        raise AcceptanceError(f"tuned {controller} set not accepted: {'; '.join(acc.reasons)}",
                              result.to_dict())
    return result
