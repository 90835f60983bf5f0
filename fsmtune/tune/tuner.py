"""``tune``: robust auto-tuning of a controller kind over simulated closed loops (docs/tuning.md).

Procedure (one call of :func:`tune`):

1. The kind's discrete choices are enumerated as :class:`~fsmtune.tune.space.Space` objects
   (observer model/discretisation for the ADRC kinds). A space whose linear constraints cannot
   be met anywhere (a Sobol screen of the linear checks) is skipped, with the reason recorded.
2. Each space is solved by :func:`fsmtune.tune.solver.solve`: differential evolution on the
   smoothed cost, then L-BFGS-B polish of the DE point, the paper's gains and a bandwidth-rule
   start, through the smoothing stages (``eps`` tightened).
3. The best candidates are simulated *exactly* (non-smooth :func:`~fsmtune.sim.simulate.simulate`)
   and accepted or rejected (:func:`acceptance`): no divergence, ``Ms ≤ max_sensitivity`` of the
   linear part, ESO spectral radius < 1, ILC norm < 1 on every trial, steady state not riding
   the actuator limit, and on each robustness variant (docs/model.md#robustness-variants:
   ``k ×0.7``, ``×1.3``, ``wn ×0.8``, ``×1.2``, one extra frame of delay) no divergence and RMSE
   at most 3× nominal on every scenario. The best accepted candidate (by exact nominal mean square) is the result.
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
from dataclasses import dataclass

from ..controllers.base import ParamSet
from ..controllers.registry import check_names
from ..errors import AcceptanceError
from ..validate import LIMITS
from .acceptance import (RMSE_RATIO_MAX, VARIANT_NAMES, Acceptance, _f, acceptance,
                         robustness_variants)
from .optimize import RATE_WEIGHT
from .space import FEEDBACK_KIND, KIND_NAMES
from .stages import _feedback_stage, _learning_stage, _lin_variants, _primary_gains, _Run  # noqa: F401 (_lin_variants: tests)

__all__ = ["TuneResult", "Acceptance", "tune", "acceptance", "robustness_variants", "baseline_params",
           "ilc_trial_for",
           "BUDGETS", "VARIANT_NAMES", "RMSE_RATIO_MAX"]

#: solver effort: DE population factor and generations, polish iterations per stage, smoothing
#: stages, candidates simulated exactly per space, starts kept into the later stages, spaces
#: polished (best by global objective), ILC learning spaces optimised and their DE effort, the
#: bound on the linear loop's spectral radius on every robustness variant for the ILC kind's
#: feedback part, and the race of the spaces' global stages (after ``race_generations`` DE
#: generations a space more than ``race_gap`` behind the best is stopped)
BUDGETS = {
    "default": dict(popsize=5, maxiter_global=10, maxiter_polish=(30, 20), eps=(1.0, 0.1), per_space=2,
                    keep=1, polish_spaces=2, polish_spaces_ilc=2, ilc_spaces=2, ilc_popsize=5, ilc_maxiter=6,
                    jit=True, variant_radius_ilc=0.98, variant_radius=0.999, screen_start=True,
                    polish_gap=5.0, race_generations=3, race_gap=10.0,
                    analytic_popsize=6, analytic_maxiter=15, analytic_pop_starts=2,
                    pop_starts=0, rule_starts=1, **{"global": True}),
    "fast": dict(popsize=4, maxiter_global=4, maxiter_polish=(15,), eps=(1.0,), per_space=1, keep=1,
                 polish_spaces=1, ilc_spaces=1, ilc_popsize=4, ilc_maxiter=3, jit=False,
                 variant_radius_ilc=0.98, analytic_popsize=4, analytic_maxiter=4,
                 analytic_pop_starts=0, pop_starts=0, rule_starts=1),
}


def baseline_params(kind, plant, ts_s, delay_frames, u_max) -> ParamSet:
    """The baseline of a kind: the paper's gains where they exist (``paper:improved-adrc``,
    ``paper:improved-adrc-ilc``; ``adrc`` with the paper's TD/ESO and the NLSEF defaults), else
    the law's defaults (``integrator``/``pid``; ``k`` set to the plant's static gain, which the
    integrator normalises by). ``Ts``, delay and actuator limit those of the run
    (docs/tuning.md#baseline).

    Parameters
    ----------
    kind : str
        The controller kind.
    plant : PlantModel
        The plant (its static gain ``k`` for the integrator).
    ts_s : float
        Controller period (s).
    delay_frames : int
        Camera delay the set is designed for (periods).
    u_max : float
        Actuator limit (input unit; ``inf``: none).

    Returns
    -------
    ParamSet
    """
    from ..controllers.base import get_law
    from ..controllers.presets import PRESETS

    # a mirror whose gain is negative gets the same sets with the sign of the plant's gain in
    # the gains that act through it (the ADRC's b0, the PID's kp, ki, kd)
    flip = -1.0 if plant.k < 0 else 1.0
    if kind in ("improved-adrc", "improved-adrc-ilc"):
        ps = PRESETS[f"paper:{kind}"]
        return ParamSet(kind, ts_s, delay_frames, u_max, {**ps.gains, "b0": flip * ps.gains["b0"]},
                        ps.options)
    if kind == "adrc":
        src = PRESETS["paper:improved-adrc"]
        law = get_law("adrc")
        gains = {k: v for k, v in src.gains.items() if k in law.gain_names}
        gains["b0"] = flip * gains["b0"]
        return ParamSet(kind, ts_s, delay_frames, u_max, gains,
                        {k: v for k, v in src.options.items() if k in law.default_options})
    gains = dict(get_law(kind).defaults)
    if kind == "integrator":
        gains["k"] = plant.k
    else:
        gains.update({n: flip * gains[n] for n in ("kp", "ki", "kd")})
    return ParamSet(kind, ts_s, delay_frames, u_max, gains, {})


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


def ilc_trial_for(scs, given=None) -> int:
    """The ILC trial (samples) of a tuning run on the scenarios ``scs``: ``given`` when not
    ``None``, else the least common multiple of their whole-period trials when that is at most
    :data:`~fsmtune.sim.loop.MAX_TRIAL_LEN` (``ValueError`` otherwise, asking for it)."""
    from ..sim.loop import MAX_TRIAL_LEN

    if given is not None:
        n = int(given)
        hi = LIMITS["ilc_trial_len"][1]
        if n != given or not 1 <= n <= hi:
            raise ValueError(f"ilc_trial_len must be an integer in [1, {hi}], got {given!r}")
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


def _resolve_budget(budget, fb_kind) -> dict:
    """The budget dict of a run (a name of :data:`BUDGETS` or keys over ``default``)."""
    if isinstance(budget, str):
        check_names("budget", [budget], tuple(BUDGETS))
        bud = dict(BUDGETS[budget])
    else:
        from .space import check_budget

        check_names("budget key", dict(budget), tuple(BUDGETS["default"]))
        bud = {**BUDGETS["default"], **check_budget(budget, path="budget")}
    if fb_kind == "improved-adrc":
        # improved-adrc and the feedback part of improved-adrc-ilc are one problem, so that a
        # run tunes it once and learns on top of it (``feedback=``): every observer choice is
        # polished, and the loop keeps a stability margin on every robustness variant — a
        # variant pole near the unit circle rings (aperiodically) for seconds, which no learning
        # removes, so that variant's RMSE would stay far above 3x the learned nominal
        bud["polish_spaces"] = bud.get("polish_spaces_ilc", bud["polish_spaces"])
        bud["variant_radius"] = bud.get("variant_radius_ilc", bud.get("variant_radius", 0.999))
    elif fb_kind == "adrc" and isinstance(budget, str):
        # the traditional ADRC is a baseline: only its best space by global objective is
        # polished (a second space's polish is 60 % of the kind's time on the paper plant)
        bud["polish_spaces"] = 1
    return bud


def _shared_loop(scs):
    """``(ts_s, delay_frames)`` that all scenarios of a tuning run share (``ValueError`` when
    they do not)."""
    ts = {sc.ts_s for sc in scs}
    Ds = {sc.delay_frames for sc in scs}
    if len(ts) != 1 or len(Ds) != 1:
        raise ValueError("all scenarios of a tuning run must share ts_s and delay_frames "
                         f"(got ts {sorted(ts)}, delay {sorted(Ds)}); override with ts_s/delay_frames")
    return ts.pop(), Ds.pop()


def _solver_record(run, acc, sp_best, r_best, stage_rec, cost_before, cost_after, wall, budget):
    """The ``solver`` block of ``params.json`` (docs/formats.md#parameter-solver)."""
    return {"status": "accepted" if acc.accepted else "rejected",
            "iterations": int(run.iters), "wall_s": round(wall, 3),
            "cost_before": _f(cost_before), "cost_after": _f(cost_after),
            "space": sp_best.label, "start": r_best.name if r_best else None, "seed": int(run.seed),
            "rate_weight": run.rate_weight, "eps_stages": [e for e in run.eps_stages],
            "budget": budget if isinstance(budget, str) else "custom",
            "starts": run.starts, "global": run.glob, "skipped_spaces": run.skipped,
            "candidates": stage_rec,
            "acceptance": {"accepted": acc.accepted, "reasons": list(acc.reasons),
                           "robust": bool(run.robust)}}


def tune(plant, controller: str = "improved-adrc-ilc", scenarios="paper-table1", hysteresis=None, *,
         ts_s: float | None = None, delay_frames: int | None = None, u_max: float | None = None,
         noise_rms: float | None = None, seed: int = 0, max_sensitivity: float = 2.0,
         robust: bool = True, rate_weight: float = RATE_WEIGHT, budget="default", progress=None,
         on_reject: str = "raise", feedback=None, ilc_trial_len: int | None = None,
         executor=None) -> TuneResult:
    """Tune a controller kind for robust performance on a scenario set (docs/tuning.md).

    Parameters
    ----------
    plant : PlantModel, ``'paper'`` or path of a plant.json
        The plant the loop is tuned on (its own delay plus the scenarios' camera delay).
    controller : {'improved-adrc-ilc', 'improved-adrc', 'adrc', 'pid', 'integrator'}
        The kind to tune.
    scenarios : set name, scenario file, Scenario or sequence (default ``paper-table1``)
        They must share ``ts_s`` and ``delay_frames`` (after the overrides).
    hysteresis : object, optional
        Hysteresis model in front of the plant.
    ts_s : float, optional
        Controller period (s) for every scenario instead of its own.
    delay_frames : int, optional
        Camera delay (periods) for every scenario instead of its own.
    noise_rms : float, optional
        Measurement noise rms (output unit) for every scenario instead of its own.
    u_max : float, optional
        Actuator limit ``|u| ≤ u_max`` (input unit); ``None``: none.
    seed : int
        Seeds the noise of the scenario data and every random choice of the solver (DE, its
        screens and populations):
        the same call gives bit-for-bit the same gains and figures.
    max_sensitivity : float
        Bound on ``Ms`` of the linear part (default 2, a modulus margin of 0.5).
    robust : bool
        Check the robustness variants (docs/model.md#robustness-variants); ``False`` skips
        them (``--no-robust``).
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
    executor : concurrent.futures.Executor, optional
        Runs the tune's independent work — each space's screen and global stage, each start of
        a smoothing stage — as tasks (a ``ProcessPoolExecutor``, a Dask client's
        ``get_executor()``; docs/tuning.md#parallel-work). The result is the same as without
        one, bit for bit. ``None`` (default): everything in this process.

    Returns
    -------
    TuneResult

    Notes
    -----
    The function is long for its parameter documentation; the body only checks the inputs and
    runs the steps of the module docstring in order (:mod:`fsmtune.tune.stages`).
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
    ts, D = _shared_loop(scs)
    umax = math.inf if u_max is None else float(u_max)
    is_ilc = controller == "improved-adrc-ilc"
    N_trial = ilc_trial_for(scs, ilc_trial_len) if is_ilc else 0
    fb_kind = FEEDBACK_KIND.get(controller, controller)
    bud = _resolve_budget(budget, fb_kind)
    smooth = fb_kind in ("adrc", "improved-adrc")
    eps_stages = tuple(bud["eps"]) if smooth else (None,)
    from .tasks import Runner

    run = _Run(controller, plant, scs, ts, D, umax, hysteresis, seed, max_sensitivity, robust,
               rate_weight, bud, say, eps_stages, N_trial, runner=Runner(executor))

    # -- 1-3: the feedback part -------------------------------------------------------------
    ps, acc, sp_best, r_best, records, _, cost_before, cost_after = _feedback_stage(run, feedback)
    stage_rec = {"feedback": records}
    # -- 4: learning on top ----------------------------------------------------------------
    if is_ilc:
        if acc is not None and not acc.accepted:
            say("feedback part not accepted; learning is tuned on the best candidate anyway")
        ps2, acc2, sp2, r2, rec2 = _learning_stage(run, ps)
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
    solver = _solver_record(run, acc, sp_best, r_best, stage_rec, cost_before, cost_after, wall,
                            budget)
    result = TuneResult(ps, acc.accepted, acc.reasons, acc.nominal, baseline,
                        acc.robustness_dict(max_sensitivity), solver, int(seed))
    say(f"done in {wall:.1f} s: {'accepted' if acc.accepted else 'rejected'}")
    if not acc.accepted and on_reject == "raise":
        from .acceptance import rejection_text

        raise AcceptanceError(f"tuned {controller} set not accepted: "
                              + rejection_text(plant, ps, scs, acc.reasons), result.to_dict())
    return result
