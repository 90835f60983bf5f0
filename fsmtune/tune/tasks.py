"""The tuner's independent pieces of work, as tasks any executor can run.

A tune's spaces are independent until their global objectives are compared, and the starts of
a space are independent within a smoothing stage. :func:`space_global` (the screen, the first
stage's problem and the global stage of one space), :func:`space_de` (a space's full global
stage after the race), :func:`space_gradient` (a space's gradient, built ahead of its
polish) and :func:`polish_start` (one start through one smoothing stage) are
module-level functions of picklable arguments: the tuner submits them to an executor
(``concurrent.futures`` process pool, ``dask.distributed``'s ``Client.get_executor()``) or runs
them in its own process, and gets the same numbers either way (docs/tuning.md#parallel-work).

A task builds the problems it needs from a :class:`Context` and keeps the last few for the
next tasks of the same tune in the same process (:func:`problem`); the compiled costs come from the
on-disk cache (:mod:`fsmtune.sim.compile`), so a worker's first build is a library load.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

__all__ = []

#: built problems of the recent tunes in this process, least recently used first:
#: {(token, space label, stage): Problem} (several tunes may share one worker)
_PROBLEMS: dict = {}
_PROBLEMS_MAX = 12


@dataclass(frozen=True)
class Context:
    """What a task needs to build a space's problems: the loop, the scenarios, the options.

    ``token`` names the tune (problems of another tune are dropped from this process's memo).
    ``penalised``: a linear problem polishes with the penalised constraints (L-BFGS-B) and its
    rule starts, as the analytic stage of a loop with hysteresis does
    (docs/tuning.md#analytic-stage)."""

    token: str
    plant: object
    scenarios: tuple
    ts: float
    D: int
    u_max: float
    hysteresis: object
    seed: int
    max_sensitivity: float
    rate_weight: float
    jit: bool
    lin_var: tuple
    cost_variants: tuple
    radius_max: float
    linear: bool
    trial_lens: tuple
    eps_stages: tuple
    penalised: bool = False


def problem(ctx: Context, sp, k: int = 0):
    """The problem of space ``sp`` at smoothing stage ``k`` (built once per process and tune;
    later stages share the first one's compiled cost)."""
    from .acceptance import RMSE_RATIO_MAX
    from .analytic import LinearProblem
    from .optimize import Problem

    key = (ctx.token, sp.label, k)
    P = _PROBLEMS.pop(key, None)
    if P is not None:
        _PROBLEMS[key] = P  # now the most recent
        return P
    e = ctx.eps_stages[k]
    if ctx.linear:
        P = LinearProblem(ctx.plant, sp, ctx.scenarios, ts_s=ctx.ts, delay_frames=ctx.D,
                          max_sensitivity=ctx.max_sensitivity, rate_weight=ctx.rate_weight,
                          variants=list(ctx.lin_var), cost_variants=list(ctx.cost_variants),
                          ratio_max=RMSE_RATIO_MAX, variant_radius_max=ctx.radius_max,
                          constrained=not ctx.penalised)
    else:
        shared = problem(ctx, sp, 0) if k > 0 else None
        P = Problem(ctx.plant, sp, ctx.scenarios, ts_s=ctx.ts, delay_frames=ctx.D,
                    u_max=ctx.u_max, hysteresis=ctx.hysteresis, eps=e,
                    max_sensitivity=ctx.max_sensitivity, rate_weight=ctx.rate_weight,
                    seed=ctx.seed, variants=list(ctx.lin_var), jit=ctx.jit,
                    cost_variants=list(ctx.cost_variants), ratio_max=RMSE_RATIO_MAX,
                    variant_radius_max=ctx.radius_max, shared=shared)
    while len(_PROBLEMS) >= _PROBLEMS_MAX:
        _PROBLEMS.pop(next(iter(_PROBLEMS)))
    _PROBLEMS[key] = P
    return P


def space_global(ctx: Context, sp, starts, budget: dict, n_race: int) -> dict:
    """The first part of a space's work: the screen of the linear checks (a hopeless
    space is skipped), the first stage's problem, the screen's start where few points are
    feasible, and the global stage — ``n_race`` generations when racing (0: the whole one).

    Returns ``{'lines', 'skipped', 'starts', 'record', 'x', 'f', 'iterations', 'state'}`` and,
    after a whole global stage, ``'demoted'`` (:func:`_polish_starts`)."""
    from .solver import global_stage
    from .stages import _screen

    lines = []
    frac, xbest, vbest = _screen(ctx.plant, sp, ctx.ts, ctx.D, ctx.max_sensitivity,
                                 list(ctx.lin_var), ctx.trial_lens, seed=ctx.seed, quasi=ctx.linear)
    if frac == 0.0 and vbest > 0.5:
        lines.append(f"[{sp.label}] skipped: no point of the screen meets the linear constraints")
        return {"lines": lines, "skipped": {"space": sp.label, "reason": (
            f"no screen point meets the linear constraints (best violation {vbest:.3g})")}}
    t0 = time.perf_counter()
    P1 = problem(ctx, sp, 0)
    lines.append(f"[{sp.label}] built stage 1 in {time.perf_counter() - t0:.1f} s "
                 f"(screen: {100 * frac:.0f} % feasible)")
    starts = list(starts)
    if xbest is not None and frac < 0.05 and budget.get("screen_start", True):
        starts.append(("screen", xbest))
    out = {"lines": lines, "skipped": None, "starts": starts}
    if not budget.get("global", True):
        from .optimize import BAD

        f = min((P1.objective(x) for _, x in starts), default=BAD)
        return {**out, "record": None, "x": None, "f": f, "iterations": 0}
    rec, xg, fg, state = global_stage(P1, starts, ctx.seed, popsize=budget["popsize"],
                                      maxiter=int(budget["maxiter_global"]),
                                      stop_after=n_race if n_race > 0 else None,
                                      progress=lines.append if n_race <= 0 else None)
    if n_race <= 0:
        out["starts"], out["demoted"] = _polish_starts(ctx, P1, starts, xg, fg, budget)
    return {**out, "record": rec, "x": xg, "f": fg, "iterations": rec["iterations"], "state": state}


def _polish_starts(ctx: Context, P, starts, xg, fg, budget: dict):
    """The named starts a space's polish gets after its whole global stage on ``P`` (best
    point ``xg`` with objective ``fg``, appended by the caller), and ``{name: reason}`` of
    those it records without polishing.

    A simulated kind gets ``starts`` and ``budget['pop_starts']`` distinct points of the DE's
    final population. Of its rule starts (the gains of a rule, the screen's point) within
    ``polish_gap`` of ``fg`` only the best ``budget['rule_starts']`` by objective are polished:
    they are the fallbacks for a DE point the polish cannot use, and a second one has not won
    (the demo's ``adrc``: paper 7.63 → 6.21 against screen 6.75 → 3.41, for 19 s of a worker).
    On the analytic cost the DE's points only, up to ``budget['analytic_pop_starts']`` of
    them: the rule starts are in that population (the first one as its first individual), and
    the constrained polish (LinearProblem.polish) from the DE's points reaches the best basin;
    the penalised one keeps its rule starts."""
    if ctx.linear:
        return (list(starts) if ctx.penalised else []) + _population_starts(
            P, xg, int(budget.get("analytic_pop_starts", 0))), {}
    n_rule = budget.get("rule_starts")
    demoted = {}
    if n_rule is not None and len(starts) > int(n_rule):
        gap = float(budget.get("polish_gap", math.inf))
        with np.errstate(all="ignore"):
            fs = [(P.objective(x), i) for i, (_, x) in enumerate(starts)]
        near = sorted(t for t in fs if t[0] <= fg + gap)
        for f, i in near[int(n_rule):]:
            demoted[starts[i][0]] = (f"not polished: {int(n_rule)} better rule start(s) within "
                                     f"polish_gap are (objective {f:.4g})")
    return list(starts) + _population_starts(P, xg, int(budget.get("pop_starts", 0))), demoted


def _population_starts(P, xg, n: int) -> list:
    """Up to ``n`` of the global stage's final population, best first, apart from its best
    point ``xg`` and from each other (0.02 in the unit cube: a population that has converged
    into one basin gives none), as named starts."""
    out = []
    for x in getattr(P, "last_population", ())[: 4 * n + 1]:
        if len(out) >= n:
            break
        if np.allclose(x, xg, atol=0.02) or any(np.allclose(x, y, atol=0.02) for _, y in out):
            continue
        out.append((f"population {len(out) + 1}", np.asarray(x, dtype=float)))
    return out


def compiled_whole(ctx: Context, sp) -> bool:
    """Space ``sp``'s cost is compiled as a whole into the disk cache (a simulated loop without
    learning; :class:`~fsmtune.tune.optimize.Problem`): what one process builds, another loads."""
    from ..controllers.base import ParamSet
    from ..controllers.ilc import learning_arch

    from ..sim import compile as cc

    if ctx.linear or not ctx.jit:
        return False
    if cc.cache_is_private():
        return False
    ps = ParamSet(sp.kind, ctx.ts, ctx.D, ctx.u_max, dict(sp.fixed), dict(sp.options))
    return learning_arch(ps) is None


def idle_slots(runner, busy: int) -> int:
    """How many of ``runner``'s workers have nothing to do: the size of the tune's own process
    pool less its ``busy`` tasks; on a pool shared through :class:`Lanes`, its slots that no
    task runs in or waits for (any tune's); 0 in this process, or on an executor whose size is
    not known (Dask)."""
    ex = getattr(runner, "executor", None)
    if ex is None:
        return 0
    if isinstance(ex, _Lane):
        return ex.free_slots()
    n = getattr(ex, "_max_workers", None)
    return max(0, int(n or 0) - int(busy))


def space_gradient(ctx: Context, sp) -> float:
    """Build (or load) the gradient of space ``sp``'s cost into the disk cache, while another
    worker runs its global stage, so that its polish finds it compiled; the seconds it took."""
    return problem(ctx, sp, 0).prepare_gradient()


def space_de(ctx: Context, sp, starts, budget: dict, state=None) -> dict:
    """The rest of a space's global stage after the race: from the race's ``state`` (see
    :meth:`~fsmtune.tune.optimize.Problem.global_search`; ``None``: from the start with the
    same seed), to the same end as an uninterrupted run. Returns ``{'lines', 'record', 'x',
    'f', 'iterations', 'starts', 'demoted'}`` (the polish's starts and those recorded without
    polishing, :func:`_polish_starts`); ``iterations`` counts the generations after the race."""
    from .solver import global_stage

    lines = []
    P = problem(ctx, sp, 0)
    rec, xg, fg, _ = global_stage(P, starts, ctx.seed, popsize=budget["popsize"],
                                  maxiter=int(budget["maxiter_global"]), progress=lines.append,
                                  resume=state)
    if state is not None:
        rec = {**rec, "race_generations": int(state["nit"])}
    polish, demoted = _polish_starts(ctx, P, starts, xg, fg, budget)
    return {"lines": lines, "record": rec, "x": xg, "f": fg,
            "iterations": rec["iterations"] - (int(state["nit"]) if state is not None else 0),
            "starts": polish, "demoted": demoted}


def polish_start(ctx: Context, sp, rec: dict | None, name: str, x, k: int, maxiter: int,
                 f_skip: float = math.inf, skip: str | None = None) -> dict:
    """One start of space ``sp`` through smoothing stage ``k`` (:func:`~.solver._polish_run`).

    ``rec`` is the start's record after stage ``k − 1`` (``None`` at stage 0: it is made
    here, from the start ``name`` at unit point ``x``; a start whose objective there is above
    ``f_skip``, or given a ``skip`` reason, is recorded but not polished). Returns
    ``{'lines', 'record'}``; the record carries ``cost_end`` and ``feasible`` on the problem of
    its last stage."""
    from .solver import _polish_run, finish_record, start_record

    lines = []
    P = problem(ctx, sp, k)
    label, n = sp.label, len(ctx.eps_stages)
    fresh = rec is None
    rec = start_record(P, name, x, lines.append) if fresh else dict(rec)
    if fresh and rec["ok"] and rec["f_start"] > f_skip:
        rec.update(f=rec["f_start"], status=f"not polished: start objective above {f_skip:.4g}")
        lines.append(f"[{label}] start {name}: not polished (objective {rec['f_start']:.4g}, "
                     f"far behind the global stage's)")
    elif fresh and rec["ok"] and skip:
        rec.update(f=rec["f_start"], status=skip)
        lines.append(f"[{label}] start {name}: {skip}")
    elif rec["ok"]:
        _polish_run(P, rec, k, maxiter, n, label, lines.append)
    finish_record(problem(ctx, sp, rec.get("stage", 0)), rec)
    return {"lines": lines, "record": rec}


def ilc_screen_task(plant, spaces, ts, D, trial_lens, variants) -> list:
    """The ILC screen of ``spaces`` (:func:`fsmtune.tune.stages._ilc_screen`): for each space
    whose learning converges monotonically at a point of the grid of ``P``, ``(norm, space,
    unit point)`` of the largest such gain, in the order of ``spaces``."""
    from ..controllers.base import ParamSet
    from .constraints import LinearChecks

    out = []
    checks = {}
    for sp in spaces:
        # the loop is that of the feedback gains and the architecture: one set of checks per
        # feedback part and options, the space's learning constants given with each norm
        fixed_fb = {k: v for k, v in sp.fixed.items() if not k.startswith("ilc_")}
        key = (sp.kind, tuple(sorted(sp.options.items())), tuple(sorted(fixed_fb.items())))
        if key not in checks:
            ps = ParamSet(sp.kind, ts, D, math.inf, dict(sp.fixed), dict(sp.options))
            lc = LinearChecks(plant, ps, (), D, ts, trial_lens, variants)
            checks[key] = (lc, lc.closed_loop(np.zeros(0)))
        lc, (A, B, C, Dm) = checks[key]
        learning = {k: v for k, v in sp.fixed.items() if k.startswith("ilc_")}
        best = (math.inf, None)
        # the grid spans the space's own ilc_p (bounds and sign), Γ at its smallest value
        vp, vg = (next(v for v in sp.variables if v.name == n) for n in ("ilc_p", "ilc_gamma"))
        for pval in vp.sign * np.logspace(math.log10(vp.lo), math.log10(vp.hi), 12):
            g = {**learning, "ilc_p": pval, "ilc_gamma": vg.sign * vg.lo,
                 "ilc_forget_phi": sp.fixed.get("ilc_forget_phi", 1e-4) or 1e-4}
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
            out.append((best[0], sp, sp.to_unit({k: v for k, v in best[1].items() if k in sp.names})))
    return out


def simulate_task(plant, ps, scenarios, hysteresis, seed):
    """``simulate(plant, ps, scenarios, hysteresis, seed=seed, analysis=False)`` (a task of the
    exact pick and of the acceptance test)."""
    from ..sim.simulate import simulate

    return simulate(plant, ps, scenarios, hysteresis, seed=seed, analysis=False)


class _Deferred:
    """A task run when its result is first asked for (the in-process runner: progress lines
    then come out between the tasks, as they would from a pool)."""

    def __init__(self, fn, args):
        self._fn, self._args, self._done, self._value, self._exc = fn, args, False, None, None

    def result(self):
        if not self._done:
            try:
                self._value = self._fn(*self._args)
            except Exception as exc:  # noqa: BLE001 - re-raised below, as a future would
                self._exc = exc
            self._done = True
        if self._exc is not None:
            raise self._exc
        return self._value


class Runner:
    """Runs tasks on an executor, or in this process when there is none."""

    def __init__(self, executor=None):
        self.executor = executor

    def submit(self, fn, *args):
        """A future (``result()``) of ``fn(*args)``."""
        if self.executor is not None:
            return self.executor.submit(fn, *args)
        return _Deferred(fn, args)


class Lanes:
    """An executor's tasks in priority order: at most ``slots`` of them submitted at a time,
    the rest held here, the lowest lane first, then the lowest rank within a lane, then first
    come. :meth:`lane` gives an executor-like view with one priority and rank, so the tunes on
    a unit's critical path (the feedback kind, then its learning) go ahead of the baselines'
    tasks in a shared pool, and among the baselines the tune started first (the longest, the
    ``adrc``) goes on ahead of those started after it: its polish, pick and acceptance are one
    chain, which the others' tasks would otherwise delay to the end of the run."""

    def __init__(self, executor, slots: int, reserve: bool = True):
        import threading

        self.executor = executor
        self.slots = max(1, int(slots))
        self._lock = threading.Lock()
        self._held = []
        self._running = 0
        self._running_low = 0
        self._count = 0
        # while the first lane is open, the others leave it one slot (of two or more), so a
        # task on the critical path never waits behind a long one of a baseline
        self._reserve = bool(reserve) and self.slots > 1

    def release(self) -> None:
        """The first lane is done: the other lanes may use every slot."""
        with self._lock:
            self._reserve = False
        self._dispatch()

    def lane(self, priority: int, rank: int = 0) -> "_Lane":
        """An object with ``submit(fn, *args) -> Future`` whose tasks have ``priority`` (the
        lane) and ``rank`` (the order within it)."""
        return _Lane(self, (int(priority), int(rank)))

    def _submit(self, priority, fn, args):
        import heapq
        from concurrent.futures import Future

        fut = Future()
        with self._lock:
            self._count += 1
            heapq.heappush(self._held, (*priority, self._count, fn, args, fut))
        self._dispatch()
        return fut

    def _dispatch(self):
        import heapq

        while True:
            with self._lock:
                if self._running >= self.slots or not self._held:
                    return
                low = self._held[0][0] > 0
                if low and self._reserve and self._running_low >= self.slots - 1:
                    return
                _, _, _, fn, args, fut = heapq.heappop(self._held)
                self._running += 1
                self._running_low += low
            try:
                inner = self.executor.submit(fn, *args)
            except Exception as exc:  # noqa: BLE001 - the caller sees it on its future
                with self._lock:
                    self._running -= 1
                    self._running_low -= low
                fut.set_exception(exc)
                continue
            inner.add_done_callback(lambda f, out=fut, lo=low: self._done(f, out, lo))

    def _done(self, inner, out, low):
        with self._lock:
            self._running -= 1
            self._running_low -= low
        if inner.cancelled():
            out.cancel()
        elif inner.exception() is not None:
            out.set_exception(inner.exception())
        else:
            out.set_result(inner.result())
        self._dispatch()


class _Lane:
    def __init__(self, lanes, priority):
        self._lanes, self._priority = lanes, priority

    def free_slots(self) -> int:
        """Slots of the shared pool that a task of this lane would start in now."""
        ln = self._lanes
        with ln._lock:
            free = ln.slots - ln._running - len(ln._held)
            if self._priority[0] > 0 and ln._reserve:
                free = min(free, ln.slots - 1 - ln._running_low)
        return max(0, free)

    def submit(self, fn, *args):
        return self._lanes._submit(self._priority, fn, args)
