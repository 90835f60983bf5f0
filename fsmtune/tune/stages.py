"""The stages of :func:`fsmtune.tune.tuner.tune`: screen, global stage and polish per space,
exact pick of the candidates, the ILC screen, and the feedback and learning stages.

See docs/tuning.md for the procedure; :mod:`fsmtune.tune.tuner` composes these.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from ..controllers.base import ParamSet
from ..errors import AcceptanceError
from .acceptance import _COST_VARIANTS, _VARIANTS, acceptance, robustness_variants
from .analytic import is_linear_loop
from .optimize import BAD
from .space import (FEEDBACK_KIND, Space, bandwidth_start, feedback_spaces, ilc_spaces, paper_start,
                    quasi_random, serial_td_speed, sinc_q_filters)

__all__ = []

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
            radius_max=0.999, quasi=False):
    """Screen of the linear checks on ``n`` scrambled Sobol points (``quasi``: the sequence of
    :func:`~fsmtune.tune.space.quasi_random`): the fraction of feasible points and the best
    point (by the violation), so that hopeless spaces are skipped before anything is
    compiled."""
    from .constraints import LinearChecks

    ps = ParamSet(space.kind, ts, D, math.inf, dict(space.fixed), dict(space.options))
    lc = LinearChecks(plant, ps, space.names, D, ts, trial_lens, variants)
    if quasi:
        pts = quasi_random(n, space.dim, seed)
    else:
        from .sobol import sobol_points

        pts = sobol_points(n, space.dim, seed)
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


def _lin_variants(plant, D):
    return [(plant.scaled(k=kf, wn=wf), D + extra) for _, kf, wf, extra in _VARIANTS]


def _solve_spaces(plant, spaces, scs, *, ts, D, u_max, hysteresis, seed, max_sensitivity, robust,
                  rate_weight, budget, say, eps_stages, starts_fn, runner=None):
    """Screen every space, run the global stage on each, then polish the starts of the best
    ``budget['polish_spaces']`` spaces (by their global objective) through the smoothing stages.
    The spaces' work and the starts of a stage are tasks of ``runner``
    (:class:`~fsmtune.tune.tasks.Runner`: an executor, or this process).

    Returns (candidates, starts records, global records, skipped records, iterations)."""
    import uuid

    from .tasks import Context, Runner

    ilc = any(bool(sp.options.get("ilc")) for sp in spaces)
    n_set = int(spaces[0].fixed.get("ilc_trial_len", 0)) if ilc else 0
    ctx = Context(
        token=uuid.uuid4().hex, plant=plant, scenarios=tuple(scs), ts=ts, D=D, u_max=u_max,
        hysteresis=hysteresis, seed=seed, max_sensitivity=max_sensitivity,
        rate_weight=rate_weight, jit=bool(budget.get("jit", True)),
        lin_var=tuple(_lin_variants(plant, D)) if robust else (),
        cost_variants=tuple(v for v in robustness_variants(plant, scs) if v[0] in _COST_VARIANTS)
        if robust else (),
        radius_max=float(budget.get("variant_radius", 0.999)),
        linear=bool(spaces) and is_linear_loop(spaces[0].kind, u_max, scs, hysteresis),
        trial_lens=tuple(sorted({n_set or sc.trial_len for sc in scs})) if ilc else (),
        eps_stages=tuple(eps_stages))
    runner = runner or Runner()
    pre = (not ctx.linear and hysteresis is not None and bool(spaces)
           and is_linear_loop(spaces[0].kind, u_max, scs, None) and budget.get("global", True))
    if pre:
        return _with_analytic_stage(ctx, spaces, runner, budget=budget, say=say,
                                    starts_fn=starts_fn)
    if ctx.linear:
        budget = _analytic_budget(budget)
    stage_a, glob_rec, skipped, iters = _global_phase(ctx, spaces, runner, budget=budget, say=say,
                                                      starts_fn=starts_fn)
    cands, starts_rec, skipped_b, iters_b = _polish_phase(ctx, stage_a, runner, budget=budget,
                                                          say=say)
    return cands, starts_rec, glob_rec, skipped + skipped_b, iters + iters_b


#: analytic ends of a space kept for the simulated polish of a loop with hysteresis: the best,
#: then the next ones in turn while none gives a simulable candidate
_ANALYTIC_ENDS = 3


def _analytic_budget(budget) -> dict:
    # the analytic cost takes a millisecond: a larger global stage, and the polish of a few
    # more of its points, find the better of the PID's narrow basins
    return {**budget, "popsize": budget.get("analytic_popsize", budget["popsize"]),
            "maxiter_global": budget.get("analytic_maxiter", budget["maxiter_global"])}


def _with_analytic_stage(ctx, spaces, runner, *, budget, say, starts_fn):
    """:func:`_solve_spaces` for a linear kind whose loop is linear but for the hysteresis
    (docs/tuning.md#analytic-stage): the whole search on the analytic cost of the loop without
    it, then only the polish of its candidates on the simulated cost, the hysteresis in."""
    import uuid
    from dataclasses import replace as dc_replace

    # penalised: the constrained polish ends exactly on the Ms bound of the loop without the
    # hysteresis, where the loop with it limit-cycles (the demo's PID: no simulable candidate);
    # the penalised polish's ends, and its rule starts, lie inside
    lin = dc_replace(ctx, token=uuid.uuid4().hex, hysteresis=None, linear=True, penalised=True)
    tag = " (analytic)"
    lspaces = [dc_replace(sp, label=sp.label + tag) for sp in spaces]
    # only the best analytic end goes on to the simulated polish: the hysteresis moves the
    # objective by ~0.5 % (the demo's PID: 3.07 -> 3.054, its second end 3.093 -> 3.064), far
    # less than the gap between distinct ends, and each simulated polish costs 3-6 s of a worker.
    # The next ends are fallbacks, polished in turn only while none gives a simulable
    # candidate: an end on the edge of the loop without the hysteresis can limit-cycle with it
    # (the demo's PID with 8 DE generations: analytic 2.89, simulated 40 = unusable)
    lbud = {**_analytic_budget(budget), "per_space": _ANALYTIC_ENDS}
    stage_a, glob_rec, skipped, iters = _global_phase(lin, lspaces, runner, budget=lbud, say=say,
                                                      starts_fn=starts_fn)
    lcands, starts_rec, skipped_b, iters_b = _polish_phase(lin, stage_a, runner, budget=lbud,
                                                           say=say)
    by_label = {sp.label + tag: sp for sp in spaces}
    ends = {}  # space label -> its analytic ends, best first
    for lsp, r in lcands:
        ends.setdefault(by_label[lsp.label].label, (by_label[lsp.label], []))[1].append(r)
    cands, srec, skipped_c, iters_c = [], [], [], 0
    for turn in range(_ANALYTIC_ENDS):
        stage_b = [(rs[turn].f_end, sp, [(f"analytic {rs[turn].name}", rs[turn].x)], {})
                   for sp, rs in ends.values() if len(rs) > turn]
        if not stage_b:
            break
        c, r, sk, it = _polish_phase(ctx, stage_b, runner, budget=budget, say=say)
        cands, srec, skipped_c, iters_c = cands + c, srec + r, skipped_c + sk, iters_c + it
        if cands:
            break
    return (cands, starts_rec + srec, glob_rec, skipped + skipped_b + skipped_c,
            iters + iters_b + iters_c)


def _global_phase(ctx, spaces, runner, *, budget, say, starts_fn):
    """Phase A of :func:`_solve_spaces`, for every space: the screen (a hopeless space is
    skipped), the first stage's problem, the starts and the global stage
    (:func:`fsmtune.tune.tasks.space_global`, one task per space). Returns
    ``([(global objective, space, starts)], global records, skipped records, iterations)``.

    With several spaces the global stages race (docs/tuning.md#global-stage): each space's DE
    runs ``race_generations`` generations first, and only the spaces within ``race_gap`` of the
    best short run get the rest of it, from the state the race left (the population, its
    energies and the random generator's state), so a space that stays in the race ends
    exactly where an unraced run would. A space stopped in the race is
    farther behind than ``polish_gap`` and would not be polished anyway."""
    from .tasks import compiled_whole, idle_slots, space_de, space_global, space_gradient

    glob_rec, skipped = [], []
    iters = 0
    maxiter = int(budget["maxiter_global"])
    n_race = int(budget.get("race_generations", 0))
    racing = budget.get("global", True) and len(spaces) > 1 and 0 < n_race < maxiter
    futs = [runner.submit(space_global, ctx, sp, starts_fn(sp), budget, n_race if racing else 0)
            for sp in spaces]
    # the gradient of a space that goes on to its polish is compiled by a worker the global
    # stages leave idle (the best spaces of the race first); elsewhere the polish builds it
    # (docs/tuning.md#compiled-cost-and-the-cache). {space label: future}
    prefetch = budget.get("global", True)
    grads = ({spaces[0].label: runner.submit(space_gradient, ctx, spaces[0])}
             if prefetch and len(spaces) == 1 and idle_slots(runner, 1) > 0
             and compiled_whole(ctx, spaces[0]) else {})
    first = []
    for sp, fut in zip(spaces, futs):
        res = fut.result()
        for line in res["lines"]:
            say(line)
        if res["skipped"] is not None:
            skipped.append(res["skipped"])
            continue
        first.append((sp, res))
    if not budget.get("global", True):
        return [(res["f"], sp, res["starts"], {}) for sp, res in first], glob_rec, skipped, iters
    iters += sum(res["iterations"] for _, res in first)
    f_race = min((res["f"] for _, res in first), default=BAD)
    gap = float(budget.get("race_gap", math.inf))
    full = {}
    if racing:
        # the spaces still in the race get the rest of their DE, all at once
        keep = [(sp, res) for sp, res in first if not res["f"] > f_race + gap]
        for sp, res in keep:
            full[sp.label] = runner.submit(space_de, ctx, sp, res["starts"], budget, res["state"])
        n_idle = idle_slots(runner, len(keep)) if prefetch else 0
        near = float(budget.get("polish_gap", math.inf))  # farther behind: not polished
        for sp, res in sorted(keep, key=lambda t: t[1]["f"])[:n_idle]:
            if not res["f"] > f_race + near and compiled_whole(ctx, sp):
                grads[sp.label] = runner.submit(space_gradient, ctx, sp)
    stage_a = []
    for sp, res in first:
        if racing and sp.label not in full:
            rec = {**res["record"], "raced_out": True}
            say(f"[{sp.label}] global stopped after {rec['iterations']} generations: objective "
                f"{res['f']:.4g}, more than {gap:g} behind the best ({f_race:.4g})")
            xg, fg = res["x"], res["f"]
        elif racing:
            de = full[sp.label].result()
            for line in de["lines"]:
                say(line)
            rec, xg, fg = de["record"], de["x"], de["f"]
            res = {**res, "starts": de["starts"], "demoted": de["demoted"]}
            iters += de["iterations"]
        else:
            rec, xg, fg = res["record"], res["x"], res["f"]
        glob_rec.append(rec)
        stage_a.append((fg, sp, res["starts"] + [("global", xg)], res.get("demoted", {})))
    polished = {sp.label for _, sp, _, _ in stage_a}
    for label, fut in grads.items():
        if label not in polished:
            continue  # skipped by its screen: not waited for
        try:
            fut.result()
        except Exception:  # noqa: BLE001 - a lost worker, a failed build: the polish builds it
            pass
    return stage_a, glob_rec, skipped, iters


def _polish_phase(ctx, stage_a, runner, *, budget, say):
    """Phase B of :func:`_solve_spaces`: the spaces ranked by their global objective, the
    most promising polished through the smoothing stages — every simulable start at the first
    stage, the best ``budget['keep']`` of a space at each later one
    (:func:`fsmtune.tune.tasks.polish_start`, one task per start and stage) — and up to
    ``budget['per_space']`` distinct end points of each kept as candidates. Returns
    ``(candidates as (space, StartResult), starts records, skipped records, iterations)``."""
    from .solver import live_starts, stage_iterations, start_result
    from .tasks import polish_start

    cands, starts_rec, skipped = [], [], []
    stage_a.sort(key=lambda t: t[0])
    f_best = stage_a[0][0] if stage_a else BAD
    chosen = []
    for rank, (fg, sp, starts, demoted) in enumerate(stage_a):
        # a space whose global objective is far behind the best one's (log J units: a gap of 5
        # is a factor 150 in mean square) is not polished; the polish gains 0.1 to 4.3 units
        far = fg > f_best + budget.get("polish_gap", math.inf)
        if rank >= budget.get("polish_spaces", len(stage_a)) or fg >= BAD or far:
            skipped.append({"space": sp.label, "reason": f"not polished: global objective {fg:.4g} "
                                                         f"ranks {rank + 1} of {len(stage_a)}"})
            say(f"[{sp.label}] not polished (global objective {fg:.4g}, rank {rank + 1})")
            continue
        chosen.append((sp, starts, fg, demoted))
    n_st = len(ctx.eps_stages)
    iters_k = stage_iterations(budget["maxiter_polish"], n_st)
    keep = int(budget.get("keep", 2))
    records = {sp.label: [None] * len(starts) for sp, starts, _, _ in chosen}
    # a start this far behind its space's global objective is not polished: the polish gains
    # 0.1 to 4.3 units (the paper's gains, 1e3 times the DE point's mean square, took 25 % of
    # the improved-adrc polish's CPU and never won); nor is a rule start ``demoted`` behind a
    # better one (tasks._polish_starts)
    gap = float(budget.get("polish_gap", math.inf))
    for k in range(n_st):
        todo = {}
        for sp, starts, _, _ in chosen:
            recs = records[sp.label]
            # the first stage's records are made by its tasks (unsimulable starts skip there)
            todo[sp.label] = list(range(len(starts)) if k == 0 else live_starts(recs, k, keep))
        done = {label: set() for label in todo}
        while any(todo.values()):
            jobs = []
            for sp, starts, fg, demoted in chosen:
                recs = records[sp.label]
                for i in todo[sp.label]:
                    name, x = starts[i]
                    jobs.append((sp, i, runner.submit(polish_start, ctx, sp, recs[i], name, x, k,
                                                      iters_k[k], fg + gap,
                                                      demoted.get(name) if k == 0 else None)))
                done[sp.label].update(todo[sp.label])
                todo[sp.label] = []
            for sp, i, fut in jobs:
                res = fut.result()
                for line in res["lines"]:
                    say(line)
                records[sp.label][i] = res["record"]
                if k > 0 and res["record"].get("stage") != k:
                    # not usable at this width (a variant diverges there): the next best start
                    # of the space takes its place, so that a kept start is always polished
                    nxt = [j for j in live_starts(records[sp.label], k, len(records[sp.label]))
                           if j not in done[sp.label]
                           and records[sp.label][j].get("stage") == k - 1]
                    todo[sp.label] += nxt[:1]
    iters = 0
    for sp, _, _, _ in chosen:
        res = [start_result(r, sp.label, sp) for r in records[sp.label]]
        iters += sum(r.iterations for r in res)
        starts_rec += [r.to_dict() for r in res]
        cands += [(sp, r) for r in _distinct_ends(res, budget["per_space"])]
    return cands, starts_rec, skipped, iters


def _distinct_ends(res, per_space):
    """Up to ``per_space`` of the polished starts ``res`` with a usable objective, feasible ones
    first, then by objective, skipping any within 1e-4 (unit cube) of one already taken
    (starts often converge to the same point)."""
    ok = sorted((r for r in res if math.isfinite(r.f_end) and r.f_end != BAD and r.f_end != BAD + 1.0),
                key=lambda r: (not r.feasible, r.f_end))
    seen = []
    for r in ok:
        if any(np.allclose(r.x, s.x, atol=1e-4) for s in seen):
            continue
        seen.append(r)
        if len(seen) >= per_space:
            break
    return seen


def _pick(plant, cands, scs, hysteresis, *, ts, D, u_max, seed, max_sensitivity, robust, say,
          runner=None):
    """Exact nominal simulation of each candidate (all at once on ``runner``), then acceptance
    in order of exact cost until one is accepted. Returns (best_ps, Acceptance, space,
    StartResult, records)."""
    from .tasks import Runner, simulate_task

    runner = runner or Runner()
    pss = [ParamSet(sp.kind, ts, D, u_max, r.gains, dict(sp.options)) for sp, r in cands]
    futs = [runner.submit(simulate_task, plant, ps, scs, hysteresis, seed) for ps in pss]
    scored = []
    for (sp, r), ps, fut in zip(cands, pss, futs):
        sim = fut.result()
        ms = [s.rmse ** 2 for s in sim.scenarios]
        score = float(np.mean(ms)) if all(math.isfinite(m) for m in ms) else math.inf
        scored.append((score, ps, sp, r, sim))
        say(f"[{sp.label}] candidate {r.name}: exact mean square {score:.4g}"
            f" (rmse {', '.join(f'{s.rmse:.3g}' for s in sim.scenarios)})")
    scored.sort(key=lambda t: t[0])
    records = []
    first = None
    ex = runner.executor
    for score, ps, sp, r, sim in scored:
        if not math.isfinite(score):
            continue
        # a candidate that fails a check of its nominal loop (Ms, the observer) is not run on
        # the variants: it is rejected whatever they give
        acc = acceptance(plant, ps, scs, hysteresis, seed=seed, max_sensitivity=max_sensitivity,
                         robust=robust, nominal=sim, executor=ex, early_exit=True)
        records.append({"space": sp.label, "start": r.name, "exact_mean_square": score,
                        "accepted": acc.accepted, "reasons": list(acc.reasons)})
        say(f"[{sp.label}] candidate {r.name}: {'accepted' if acc.accepted else 'rejected: ' + '; '.join(acc.reasons[:3])}")
        if first is None:
            first = (ps, acc, sp, r)
        if acc.accepted:
            return ps, acc, sp, r, records
    n_var = len(robustness_variants(plant, scs)) if robust else 0
    if (first is not None and robust and len(first[1].variants) < n_var
            and not first[1].nominal.diverged):
        # none passes: the best-ranked is returned with its whole test, variants included
        ps, _, sp, r = first
        first = (ps, acceptance(plant, ps, scs, hysteresis, seed=seed,
                                max_sensitivity=max_sensitivity, robust=True,
                                nominal=first[1].nominal, executor=ex), sp, r)
    if first is None and scored:
        score, ps, sp, r, sim = scored[0]
        acc = acceptance(plant, ps, scs, hysteresis, seed=seed, max_sensitivity=max_sensitivity,
                         robust=False, nominal=sim)
        first = (ps, acc, sp, r)
    if first is None:
        return None, None, None, None, records
    return (*first, records)


def _ilc_screen(plant, spaces, ts, D, trial_lens, max_sensitivity, keep, variants=(), runner=None):
    """Rank ILC spaces by the best lifted norm over a grid of ``P`` (``Γ``, ``φ`` at their lower
    bounds); returns the ``keep`` best spaces with a norm < 1 and their grid starts, the best
    of each Q-filter family (Hann, windowed sinc) first. On a
    tune's own pool (a ``Runner`` with an executor) the spaces are screened in two halves on
    it, whose workers are idle then; on a pool shared with other tunes (a unit's lanes) a
    half could wait behind a baseline's long polish, so the screen stays here. Where a space
    is screened does not change the result."""
    from .tasks import Runner, ilc_screen_task

    spaces = list(spaces)
    args = (plant, ts, D, tuple(trial_lens), tuple(variants))
    if isinstance(runner, Runner) and runner.executor is not None:
        half = (len(spaces) + 1) // 2
        futs = [runner.submit(ilc_screen_task, args[0], part, *args[1:])
                for part in (spaces[:half], spaces[half:]) if part]
        ranked = [t for fut in futs for t in fut.result()]
    else:
        ranked = ilc_screen_task(args[0], spaces, *args[1:])
    ranked.sort(key=lambda t: t[0])
    n_ok = len(ranked)
    # one entry per (architecture, lead, Q-filter): the forgetting variants screen alike
    out, seen = [], set()
    for t in ranked:
        o = t[1].options
        key = (o["ilc_arch"], t[1].fixed["ilc_lead"], t[1].fixed["ilc_q_halfwidth"],
               t[1].fixed.get("ilc_q_cutoff_hz", 0.0))
        if key not in seen:
            seen.add(key)
            out.append(t)
    # the best choice of each Q-filter family first: the norm ranks convergence, where the Hann
    # filters' stronger low-pass wins, but not what the windowed sinc gains by passing the
    # disturbance (its residual 1 - Q), which only the simulation of the learning measures
    families, lead = set(), []
    for t in out:
        sinc = t[1].fixed.get("ilc_q_cutoff_hz", 0.0) > 0
        if sinc not in families:
            families.add(sinc)
            lead.append(t)
    out = lead + [t for t in out if all(t is not u for u in lead)]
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
    runner: object = None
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
            eps_stages=eps_stages, starts_fn=starts_fn, runner=self.runner)
        self.starts += s
        self.glob += g
        self.skipped += sk
        self.iters += it
        return cands

    def pick(self, cands):
        return _pick(self.plant, cands, self.scs, self.hysteresis, ts=self.ts, D=self.D,
                     u_max=self.umax, seed=self.seed, max_sensitivity=self.max_sensitivity,
                     robust=self.robust, say=self.say, runner=self.runner)

    def fail(self, msg):
        return AcceptanceError(f"tuning {self.controller}: {msg}",
                               _failure_payload(self.controller, msg, self.starts, self.skipped))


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


def _learning_stage(run: _Run, ps):
    """Step 4 of :func:`tune`: the learning on top of the feedback set ``ps``. Returns what
    :func:`_pick` returns for the learning candidates (``ps`` is ``None`` when none)."""
    D, bud = run.D, run.bud
    # the learning goes on the chosen feedback set alone — the one an improved-adrc tune of the
    # same run gives — so that tune(..., feedback=<that set>) is this very computation
    best = None
    for fb_ps in [ps]:
        fb_opts = {k: v for k, v in fb_ps.options.items() if k != "ilc"}
        lspaces = ilc_spaces(run.controller, dict(fb_ps.gains), fb_opts, D, trial_len=run.n_trial,
                             q_filters=sinc_q_filters(run.scs, run.ts, run.n_trial),
                             plant_sign=math.copysign(1.0, run.plant.k),
                             serial_r=serial_td_speed(run.scs, fb_ps.gains.get("h", 0.0),
                                                      fb_ps.gains.get("r", 0.0)))
        rk, n_ok = _ilc_screen(run.plant, lspaces, run.ts, D, [run.n_trial], run.max_sensitivity,
                               bud["ilc_spaces"], _lin_variants(run.plant, D) if run.robust else (),
                               runner=run.runner)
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
            "variant_radius": 0.999, "screen_start": False, "pop_starts": 0}
    # starts of the learning: the norm-grid point and the DE point (a Sobol screen point
    # of the linear checks adds nothing there: the lifted norm is what the grid ranks)
    lcands = run.solve([s for _, s, _ in ranked], lbud, (run.eps_stages[-1],),
                       lambda sp: [("norm-grid", x0s[sp.label])])
    if not lcands:
        return None, None, None, None, []
    return run.pick(lcands)


