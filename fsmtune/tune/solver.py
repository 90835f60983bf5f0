"""The solver of a tuning space: the global stage and the polish through the smoothing stages.

:func:`global_stage` runs differential evolution on one :class:`~fsmtune.tune.optimize.Problem`;
:func:`solve` polishes named starts with L-BFGS-B on a sequence of problems of decreasing
smoothing width (the stages) and returns one :class:`StartResult` per start
(docs/tuning.md#global-stage-and-polish, docs/tuning.md#smoothing-stages). The problems provide
``objective``, ``cost``, ``simulable``, ``feasible``, ``global_search`` and ``polish``; an
analytic :class:`~fsmtune.tune.analytic.LinearProblem` is solved the same way. Also importable
from :mod:`fsmtune.tune.optimize`.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

__all__ = ["StartResult", "global_stage", "solve"]


@dataclass(frozen=True)
class StartResult:
    """One start of one space after the polish.

    Attributes
    ----------
    name : str
        ``paper``, ``bandwidth``, ``global`` (best DE point), ...
    space : str
        Label of the space (the discrete choice).
    x : numpy.ndarray
        Unit-cube point (log10 of the gains, scaled to the bounds).
    gains : dict
        All gains (fixed and free).
    f_start, f_end : float
        Objective (``log J`` + penalty) at the start and after the polish.
    cost_start, cost_end : float
        ``J`` (smooth surrogate, µrad²) at the start and after the polish.
    feasible : bool
        No constraint violated at the end (linear checks).
    iterations, evaluations : int
    wall_s : float
    status : str
    """

    name: str
    space: str
    x: np.ndarray = field(repr=False)
    gains: dict
    f_start: float
    f_end: float
    cost_start: float
    cost_end: float
    feasible: bool
    iterations: int
    evaluations: int
    wall_s: float
    status: str

    def to_dict(self) -> dict:
        def num(v):
            return float(v) if math.isfinite(v) else None

        return {"name": self.name, "space": self.space, "cost_before": num(self.cost_start),
                "cost_after": num(self.cost_end), "objective_before": num(self.f_start),
                "objective_after": num(self.f_end), "feasible": self.feasible,
                "iterations": self.iterations, "evaluations": self.evaluations,
                "wall_s": round(self.wall_s, 3), "status": self.status}


def global_stage(problem, starts, seed: int, *, popsize=6, maxiter=15, progress=None,
                 stop_after=None, resume=None):
    """Differential evolution on ``problem``, the first of the given starts joining the Sobol
    initial population (:meth:`~fsmtune.tune.optimize.Problem.global_search`).

    Parameters
    ----------
    problem : Problem or LinearProblem
        The space's first smoothing stage; its :meth:`objective` is minimised on the unit cube.
    starts : list of (str, numpy.ndarray)
        Named unit-cube starts; only the first one's point is used (``x0`` of the DE), none
        when empty.
    seed : int
        Seed of the DE's random generator (and its Sobol population).
    popsize : int
        DE population factor (``popsize × dim`` individuals).
    maxiter : int
        DE generations.
    progress : callable(str) or None
        Receives one line with the generations, evaluations, best objective and wall time.
    stop_after : int, optional
        Stop after that many generations and return the search's state
        (:meth:`~fsmtune.tune.optimize.Problem.global_search`).
    resume : dict, optional
        Such a state: go on from it to ``maxiter`` generations.

    Returns
    -------
    (dict, numpy.ndarray, float, dict or None)
        ``record`` (the ``solver.global`` entry: space, method, iterations, evaluations,
        objective, wall_s), the best unit-cube point, its objective and, with ``stop_after``,
        the search's state.
    """

    say = progress or (lambda s: None)
    label = problem.space.label
    t0 = time.perf_counter()
    x0 = starts[0][1] if starts else None
    xg, fg, res = problem.global_search(seed, popsize=popsize, maxiter=maxiter, x0=x0,
                                        stop_after=stop_after, resume=resume)
    rec = {"space": label, "method": "differential_evolution", "iterations": int(res.nit),
           "evaluations": int(res.nfev), "objective": fg if math.isfinite(fg) else None,
           "wall_s": round(time.perf_counter() - t0, 3)}
    say(f"[{label}] global (DE, {res.nit} gen, {res.nfev} evals): objective {fg:.4g}"
        f" in {time.perf_counter() - t0:.1f} s" + (" after the race" if resume else ""))
    return rec, xg, fg, res.get("state")


def solve(problems, starts, seed: int, *, run_global=True, popsize=6, maxiter_global=15,
          maxiter_polish=60, keep=2, progress=None):
    """Global stage on the first problem, then polish the starts through the stages.

    Stage 1 polishes every start whose loop can be simulated; each later stage polishes only
    the best ``keep`` of them (by objective) from where the previous stage left them.

    Parameters
    ----------
    problems : list of Problem
        The same space at decreasing smoothing widths (the stages): the global search uses
        ``problems[0]``; the starts are polished on each problem in turn.
    starts : list of (name, unit point)
        Named starts (paper gains, bandwidth rule, ...); ``global`` is added from the DE.
    seed : int
        Seed of the global stage's DE.
    run_global : bool
        Run :func:`global_stage` first (``False``: the starts already hold its result).
    popsize : int
        DE population factor of the global stage.
    maxiter_global : int
        DE generations of the global stage.
    maxiter_polish : int or sequence of int
        L-BFGS-B iterations per stage (a sequence shorter than ``problems`` repeats its last
        entry).
    keep : int
        Starts carried into the stages after the first (the best by objective).
    progress : callable(str) or None
        Receives one line per start and stage.

    Returns
    -------
    (list of StartResult, dict)
        One :class:`StartResult` per start (after its last stage; a start that cannot be
        simulated keeps its start objective and says so in ``status``), and the global-stage
        record (empty with ``run_global=False``).
    """

    say = progress or (lambda s: None)
    P0 = problems[0]
    label = P0.space.label
    starts = list(starts)
    glob = {}
    if run_global:
        glob, xg, _, _ = global_stage(P0, starts, seed, popsize=popsize, maxiter=maxiter_global,
                                   progress=progress)
        starts.append(("global", xg))
    iters = stage_iterations(maxiter_polish, len(problems))
    runs = [start_record(P0, name, x, say) for name, x in starts]
    for k, P in enumerate(problems):
        for i in live_starts(runs, k, keep):
            _polish_run(P, runs[i], k, iters[k], len(problems), label, say)
    for r in runs:
        finish_record(problems[r.get("stage", 0)], r)
    return [start_result(r, label, P0.space) for r in runs], glob


def stage_iterations(maxiter_polish, n_stages: int) -> list:
    """L-BFGS-B iterations of each of ``n_stages`` stages: ``maxiter_polish`` (an int, or a
    sequence whose last entry repeats)."""
    iters = (list(maxiter_polish) if isinstance(maxiter_polish, (list, tuple))
             else [maxiter_polish] * n_stages)
    return iters + [iters[-1]] * (n_stages - len(iters))


def start_record(P0, name, x, say) -> dict:
    """The record of start ``name`` at unit point ``x`` before its first stage on ``P0``; a
    start that cannot be simulated keeps its start objective and is not polished."""
    x = np.asarray(x, dtype=float)
    rec = {"name": name, "x": x, "f_start": P0.objective(x), "c_start": P0.cost(x), "iters": 0,
           "evals": 0, "status": "not started", "wall": 0.0, "f": math.inf,
           "ok": P0.simulable(x)}
    if not rec["ok"]:
        rec.update(f=rec["f_start"], status="start not simulable (unstable or diverging)")
        say(f"[{P0.space.label}] start {name}: not simulable, skipped")
    return rec


def live_starts(runs, k: int, keep: int) -> list:
    """The indices of the records polished at stage ``k``: every simulable one at the first
    stage, the best ``keep`` of them (by objective) at each later one."""
    live = [i for i, r in enumerate(runs) if r["ok"]]
    return live if k == 0 else sorted(live, key=lambda i: runs[i]["f"])[:keep]


def finish_record(P, r) -> None:
    """Add the smooth cost and the feasibility at the record's end point on ``P``, the problem
    of its last stage."""
    r["cost_end"] = P.cost(r["x"])
    r["feasible"] = P.feasible(r["x"])


def start_result(r, label, space) -> StartResult:
    """The :class:`StartResult` of a finished record (:func:`finish_record`)."""
    x = r["x"]
    return StartResult(r["name"], label, x, space.gains(x), r["f_start"], r["f"], r["c_start"],
                       r["cost_end"], r["feasible"], r["iters"], r["evals"], r["wall"], r["status"])


def _polish_run(P, r, k, maxiter, n_stages, label, say):
    """Polish the start record ``r`` on the problem ``P`` of stage ``k`` (``maxiter`` L-BFGS-B
    iterations) in place: its point, objective, iteration and evaluation counts, status, wall
    time and last stage; one progress line."""
    from .optimize import BAD

    t0 = time.perf_counter()
    n0 = P.n_grad
    x0 = np.asarray(r["x"], dtype=float)
    f0 = r["f_start"] if k == 0 else P.objective(x0)
    eps_s = "exact" if P.eps is None else f"eps={P.eps:g}"
    if k > 0 and not f0 < BAD:
        # a narrower smoothing width can make the previous stage's end unusable (a robustness
        # variant diverges there): the start keeps that stage's result for the exact pick
        r["status"] += f"; not usable at stage {k + 1} ({eps_s}), kept from stage {k}"
        say(f"[{label}] start {r['name']}, stage {k + 1}/{n_stages} ({eps_s}): not usable there, "
            f"kept from stage {k} (objective {r['f']:.4g})")
        return
    x, f, res = P.polish(x0, maxiter=maxiter)
    r["iters"] += int(res.nit)
    r["evals"] += P.n_grad - n0
    r["status"] = "converged" if res.success else str(res.message)
    if int(res.nit) == 0 and not f < BAD:
        # no finite gradient at the start itself: in the smoothed loop a robustness variant
        # diverges there (its penalty is then not defined), so the point is not a candidate
        x = x0
        r["status"] = f"start unusable: no finite gradient there ({r['status']})"
    elif not f <= f0:
        # the polish never loses its start: a point it could not improve (a line search that
        # found only worse points) stays as it was
        x, f = x0, f0
        r["status"] = f"start kept: the polish found no better point ({r['status']})"
    r["x"], r["f"] = x, f
    r["wall"] += time.perf_counter() - t0
    r["stage"] = k
    say(f"[{label}] start {r['name']}, stage {k + 1}/{n_stages} ({eps_s}): "
        f"objective {r['f']:.4g} after {res.nit} it")
