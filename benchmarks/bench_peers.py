"""fsmtune beside what a user would otherwise reach for: a hand-written derivative-free search, and
python-control's simulators.

``search`` — tuning. For a kind (``pid``, ``improved-adrc``), ``fsmtune.tune.tune`` (budget
``default``, seed 1, robustness variants OFF: ``robust=False``) against scipy's Nelder–Mead
(and, with ``--de``, differential evolution) on the cost a user would write by hand: the mean
over ``paper-table1`` of the exact RMSE of the per-sample NumPy loop
(``fsmtune.sim.oracle.run_numpy``, noise seed 1); a diverged run costs between
:data:`PENALTY` and twice that, less the later it diverges (a flat penalty leaves a search
from an unstable start without a direction), a gain set the law rejects :data:`PENALTY`. The hand search gets the same free gains in the same log10
unit cube as the tuner (:class:`fsmtune.tune.space.Space`), inside the same bounds, and the
observer choice the tuner's result came from (the one discrete choice it is told); it starts
from the paper start (:func:`fsmtune.tune.space.paper_start`: the paper's gains, the PID
law's defaults) and stops at ``--cap-s`` seconds of wall time or ``--max-evals`` evaluations;
a Nelder–Mead run that converges inside that budget is restarted from a random point of the box
(seeded), the best point over all runs kept.
Neither side checks the robustness variants while it searches; fsmtune keeps its own problem's
constraints (``Ms ≤ 2``, observer stability), which the hand cost has not. Both results are
then simulated exactly (``simulate``, seed 1) and put through ``fsmtune.tune.acceptance``
with the variants on, so the table says which of them would pass fsmtune's check.

``simulator`` — simulation speed. One closed loop: the paper plant (exact ZOH at 1 kHz), the
discrete PID of ``fsmtune.controllers.pid`` (fixed gains :data:`PID_GAINS`, no actuator limit,
so it is linear), one frame of camera delay, ``paper-table1``'s 10 Hz scenario (ccd, 50 µrad
beam, 0.1 µrad noise, seed 1). Run by

* fsmtune's compiled loop, ``build_closed_loop(...).function`` (CasADi virtual machine, and
  JIT-compiled with gcc; build time apart), and ``simulate(..., engine="casadi")`` whole (the
  graph built on every call);
* fsmtune's NumPy oracle ``run_numpy``;
* python-control: the loop as discrete blocks (plant ``ss`` from ``c2d(..., "zoh")``, the PID
  as ``nlsys`` with the law's update and output functions, the frame delay, the summing
  junctions) joined by ``interconnect`` and run by ``input_output_response``; and the same
  loop with the PID as its transfer function, all linear, run by ``forced_response``.

The python-control loops are built from the plant's ``a0, a1, b`` and the PID's equations, not
from fsmtune's matrices; the largest |difference| of the residual ``e`` from the oracle's is
printed beside each, so every row is the same loop. Steps/s are the best of ``--repeat`` calls.
Run::

    python benchmarks/bench_peers.py [search|simulator|all] [--quick]
    python benchmarks/bench_peers.py search [--kinds pid,improved-adrc] [--cap-s 200] [--de]
    python benchmarks/bench_peers.py simulator [--horizon 4] [--repeat 5]

``--quick``: ``search`` caps each hand search at 20 s, ``simulator`` runs 1 s, twice.
"""
from __future__ import annotations

import argparse
import math
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

SEED = 1
#: cost of a rejected gain set (µrad; a working loop is a few µrad); a diverged run costs
#: between PENALTY and 2·PENALTY, less the later it diverges
PENALTY = 1e6
#: the simulator benchmark's PID (u per µrad, 1/s, s): a stable loop with every term acting
PID_GAINS = {"kp": 1.5e-3, "ki": 500.0, "kd": 1.1e-3, "tf_s": 1.4e-3, "kaw": 100.0}


def _load():
    uptime = Path("/proc/loadavg").read_text().split()[:3] if Path("/proc/loadavg").exists() else ["?"]
    return "load " + " ".join(uptime)


# ---------------------------------------------------------------------------------------------
# search
# ---------------------------------------------------------------------------------------------
class _Stop(Exception):
    """Raised by the cost when the budget is used up (scipy then returns nothing; the best point
    seen is kept by :class:`HandCost`)."""


class HandCost:
    """The cost a user would write: mean exact RMSE of ``run_numpy`` over the scenarios.

    Parameters
    ----------
    space : Space
        Free gains (log10 unit cube), fixed gains and options.
    scenarios : sequence of Scenario
        The runs (their data drawn once, noise seed :data:`SEED`).
    cap_s : float
        Wall-time budget (s) from construction.
    max_evals : int
        Evaluation budget.
    """

    def __init__(self, space, scenarios, cap_s, max_evals):
        from fsmtune.plant import PAPER_PLANT
        from fsmtune.sim import scenario_data

        self.space = space
        self.plant = PAPER_PLANT
        self.sds = [scenario_data(PAPER_PLANT, sc, SEED) for sc in scenarios]
        self.cap_s, self.max_evals = cap_s, max_evals
        self.n = 0
        self.best = (math.inf, None)
        self.trace = []  # (seconds, evaluations, best cost) at every improvement
        self.t0 = time.perf_counter()

    def params(self, x):
        from fsmtune.controllers.base import ParamSet

        sp = self.space
        return ParamSet(sp.kind, 1e-3, 1, math.inf, sp.gains(x), dict(sp.options))

    def value(self, x) -> float:
        from fsmtune.sim import run_numpy

        try:
            ps = self.params(x)
            total = 0.0
            for sd in self.sds:
                run = run_numpy(self.plant, ps, sd)
                if run.diverged:
                    # graded, so that diverging later is better: from an unstable start a flat
                    # penalty gives the search no direction at all
                    k = int(np.argmax(~np.isfinite(run.out[0]))) or sd.n
                    return PENALTY * (2.0 - k / sd.n)
                e = run.out[0, sd.mask]
                total += float(np.sqrt(np.mean(e * e)))
            f = total / len(self.sds)
            return f if math.isfinite(f) else PENALTY
        except (ValueError, ZeroDivisionError, FloatingPointError):
            return PENALTY

    def __call__(self, x):
        if self.n >= self.max_evals or time.perf_counter() - self.t0 >= self.cap_s:
            raise _Stop
        f = self.value(x)
        self.n += 1
        if f < self.best[0]:
            self.best = (f, np.array(x, dtype=float))
            self.trace.append((time.perf_counter() - self.t0, self.n, f))
        return f

    def time_to(self, target):
        """``(seconds, evaluations)`` when the best cost first reached ``target``, or ``None``."""
        for t, n, f in self.trace:
            if f <= target:
                return t, n
        return None


def _fsmtune_side(kind, cache):
    from fsmtune.plant import PAPER_PLANT
    from fsmtune.tune import tune

    os.environ["FSMTUNE_CACHE_DIR"] = str(cache)
    t0 = time.perf_counter()
    res = tune(PAPER_PLANT, kind, "paper-table1", seed=SEED, budget="default", robust=False,
               on_reject="return")
    return time.perf_counter() - t0, res


def _space_of(kind, label):
    from fsmtune.plant import PAPER_PLANT
    from fsmtune.tune.space import feedback_spaces

    spaces = feedback_spaces(kind, PAPER_PLANT)
    for sp in spaces:
        if sp.label == label:
            return sp
    return spaces[0]


def _hand_search(method, space, scs, cap_s, max_evals):
    """Run one scipy method on :class:`HandCost` from the paper start; the cost object."""
    from scipy.optimize import differential_evolution, minimize

    from fsmtune.tune.space import paper_start

    x0 = space.to_unit(paper_start(space))
    cost = HandCost(space, scs, cap_s, max_evals)
    cost.start_cost = cost.value(x0)
    cost.t0 = time.perf_counter()
    bounds = [(0.0, 1.0)] * space.dim
    cost.restarts = 0
    try:
        if method == "nelder-mead":
            # when a run stops inside the budget, restart from a random point of the box (as
            # one would, rather than leave the budget unused); the best point over all is kept
            rng = np.random.default_rng(SEED)
            x = x0
            while True:
                minimize(cost, x, method="Nelder-Mead", bounds=bounds,
                         options={"maxfev": max_evals, "xatol": 1e-6, "fatol": 1e-6})
                x = rng.uniform(0.0, 1.0, space.dim)
                cost.restarts += 1
        else:
            differential_evolution(cost, bounds, x0=x0, seed=SEED, polish=False, maxiter=10 ** 6,
                                   tol=0.0, atol=0.0)
    except _Stop:
        pass
    cost.wall_s = time.perf_counter() - cost.t0
    return cost


def _verdict(ps, scs):
    """``(exact RMSE per scenario, Ms, acceptance reasons with the variants on)``."""
    from fsmtune.plant import PAPER_PLANT
    from fsmtune.tune import acceptance

    acc = acceptance(PAPER_PLANT, ps, scs, seed=SEED, robust=True)
    rmse = [s.rmse for s in acc.nominal.scenarios]
    ms = acc.robustness_dict(2.0).get("sensitivity_peak")
    return rmse, ms, acc.reasons


def _verdict_text(reasons):
    """``accepted``, or the reasons in short: the nominal ones, then the failing variants."""
    if not reasons:
        return "accepted"
    nominal = [r for r in reasons if ":" not in r]
    variants = sorted({r.split(":")[0] for r in reasons if ":" in r})
    parts = nominal + ([f"variants failing: {', '.join(variants)}"] if variants else [])
    return "rejected: " + "; ".join(parts)


def _fmt(v):
    return "div" if v is None or not math.isfinite(v) else f"{v:.3g}"


def search(kinds, cap_s, max_evals, de):
    import casadi  # noqa: F401 (imported before the first timing)
    from fsmtune.sim.scenarios import paper_table1

    scs = paper_table1()
    print(f"\ntuning over paper-table1 from the paper start, robustness variants off while searching "
          f"(fsmtune: robust=False; hand: none); hand budget {cap_s:g} s or {max_evals} evaluations; "
          f"{_load()}")
    print("| kind | method | wall s | evaluations / iterations | s to reach fsmtune's mean |"
          " mean exact RMSE (µrad) | per scenario 5/10/15/20 Hz | Ms | fsmtune acceptance (variants on) |")
    print("|---|---|---|---|---|---|---|---|---|")
    rows = []
    for kind in kinds:
        with tempfile.TemporaryDirectory(prefix="fsmtune-bench-peers-") as cache:
            wall, res = _fsmtune_side(kind, Path(cache))
        rmse, ms, reasons = _verdict(res.params, scs)
        target = sum(rmse) / len(rmse)
        print(f"| {kind} | fsmtune tune ({res.solver['space']}, cold cache) | {wall:.1f} |"
              f" {res.solver['iterations']} it | - | {target:.3g} | {' / '.join(map(_fmt, rmse))} |"
              f" {_fmt(ms)} | {_verdict_text(reasons)} |", flush=True)
        rows.append((kind, "fsmtune", wall, res.solver["iterations"], None, target))
        space = _space_of(kind, res.solver["space"])
        for method in ("nelder-mead",) + (("differential-evolution",) if de else ()):
            cost = _hand_search(method, space, scs, cap_s, max_evals)
            hit = cost.time_to(target)
            hit_s = f"{hit[0]:.0f} ({hit[1]} ev)" if hit else "not reached"
            if cost.best[1] is None:
                print(f"| {kind} | {method} on run_numpy | {cost.wall_s:.1f} | {cost.n} ev | - | - | - | - | - |")
                continue
            rmse_h, ms_h, reasons_h = _verdict(cost.params(cost.best[1]), scs)
            mean_h = sum(rmse_h) / len(rmse_h)
            label = method + (f" ({cost.restarts} restarts)" if cost.restarts else "")
            print(f"| {kind} | {label} on run_numpy (start {_fmt(cost.start_cost)}) | {cost.wall_s:.1f} |"
                  f" {cost.n} ev | {hit_s} | {_fmt(mean_h)} | {' / '.join(map(_fmt, rmse_h))} |"
                  f" {_fmt(ms_h)} | {_verdict_text(reasons_h)} |",
                  flush=True)
            rows.append((kind, method, cost.wall_s, cost.n, hit, mean_h))
    return rows


# ---------------------------------------------------------------------------------------------
# simulator
# ---------------------------------------------------------------------------------------------
def _best_time(f, repeat):
    f()  # warm-up (and the result)
    best = math.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        f()
        best = min(best, time.perf_counter() - t0)
    return best


def python_control_loops(plant, ts, gains):
    """The loop as python-control systems: ``(nonlinear interconnection, linear closed loop)``,
    inputs ``[w + n, r]``, output the plant position ``x``."""
    import control as ct

    a0, a1, b = plant.a0, plant.a1, plant.b
    P = ct.c2d(ct.ss([[0.0, 1.0], [-a0, -a1]], [[0.0], [b]], [[1.0, 0.0]], [[0.0]]), ts, "zoh")
    P = ct.ss(P.A, P.B, P.C, P.D, dt=ts, inputs="u", outputs="x", name="plant")
    delay = ct.ss([[0.0]], [[1.0]], [[1.0]], [[0.0]], dt=ts, inputs="ym", outputs="ys", name="frame")
    sensor = ct.summing_junction(["x", "wn"], "ym", name="sensor")
    error = ct.summing_junction(["r", "-ys"], "e", name="error")
    kp, ki, kd, tf, kaw = (gains[k] for k in ("kp", "ki", "kd", "tf_s", "kaw"))
    pole, dgain = tf / (tf + ts), kd / (tf + ts)
    u_max = math.inf

    def _v(x, e):
        i, d, e_prev = x
        d = pole * d + dgain * (e - e_prev)
        return kp * e + i + d, d

    def upd(t, x, u, params):
        e = u[0]
        v, d = _v(x, e)
        sat = min(max(v, -u_max), u_max)
        return np.array([x[0] + ts * (ki * e + kaw * (sat - v)), d, e])

    def out(t, x, u, params):
        v, _ = _v(x, u[0])
        return np.array([min(max(v, -u_max), u_max)])

    pid = ct.nlsys(upd, out, inputs="e", outputs="u", states=3, dt=ts, name="pid")
    nonlinear = ct.interconnect([P, delay, sensor, error, pid], inputs=["wn", "r"], outputs="x")
    z = ct.tf([1.0, 0.0], [1.0], ts)
    C = kp + ki * ts / (z - 1) + kd * (z - 1) / ((tf + ts) * z - tf)
    Css = ct.ss(C, inputs="e", outputs="u", name="pid_lin")
    linear = ct.interconnect([P, delay, sensor, error, Css], inputs=["wn", "r"], outputs="x")
    return nonlinear, linear


def simulator(horizon_s, repeat):
    from dataclasses import replace

    import control as ct

    from fsmtune.controllers.base import ParamSet
    from fsmtune.plant import PAPER_PLANT
    from fsmtune.sim import build_closed_loop, run_numpy, scenario_data, simulate
    from fsmtune.sim.scenarios import paper_table1

    sc = replace(paper_table1()[1], duration_s=horizon_s, metric_start_s=horizon_s / 2)
    ts = sc.ts_s
    ps = ParamSet("pid", ts, 1, math.inf, dict(PID_GAINS), {})
    sd = scenario_data(PAPER_PLANT, sc, SEED)
    n = sd.n
    r, w, noise = sd.data[0], sd.data[1], sd.data[2]
    ref = run_numpy(PAPER_PLANT, ps, sd)
    e_ref = ref.out[0]
    rows = []

    def add(name, seconds, e, build=None):
        rows.append((name, build, seconds, n / seconds, float(np.max(np.abs(e - e_ref)))))

    # fsmtune: compiled graph, VM and JIT
    for jit in (False, True):
        with tempfile.TemporaryDirectory(prefix="fsmtune-bench-peers-") as cache:
            os.environ["FSMTUNE_CACHE_DIR"] = cache
            t0 = time.perf_counter()
            cl = build_closed_loop(PAPER_PLANT, ps, [sc], free=(), jit=jit, seed=SEED, outputs="all")
            build = time.perf_counter() - t0
            p = np.zeros(0)
            dt = _best_time(lambda: cl.function(p), repeat)
            e = np.asarray(cl.function(p)[2], dtype=float)[0]
        add(f"fsmtune build_closed_loop ({'casadi + gcc JIT' if jit else 'casadi VM'})", dt, e, build)
    res = {}

    def sim_call():
        res["r"] = simulate(PAPER_PLANT, ps, [sc], seed=SEED, engine="casadi", analysis=False)

    dt = _best_time(sim_call, repeat)
    add("fsmtune simulate() (casadi, graph built per call)", dt, res["r"].scenarios[0].e)
    dt = _best_time(lambda: run_numpy(PAPER_PLANT, ps, sd), max(1, repeat // 2))
    add("fsmtune run_numpy (NumPy oracle)", dt, e_ref)

    # python-control
    t0 = time.perf_counter()
    nonlinear, linear = python_control_loops(PAPER_PLANT, ts, PID_GAINS)
    build = time.perf_counter() - t0
    T = np.arange(n) * ts
    U = np.vstack([w + noise, r])
    out = {}

    def io():
        out["io"] = ct.input_output_response(nonlinear, T, U)

    dt = _best_time(io, max(1, repeat // 2))
    # ccd: the residual the camera sees is x + w and e = -(x + w)
    add("python-control input_output_response (nlsys PID, interconnect)", dt,
        -(out["io"].outputs.reshape(-1) + w), build)

    def fr():
        out["fr"] = ct.forced_response(linear, T, U)

    dt = _best_time(fr, repeat)
    add("python-control forced_response (linear closed-loop ss)", dt,
        -(out["fr"].outputs.reshape(-1) + w))

    print(f"\nsimulator speed: paper plant (ZOH, 1 kHz), PID {PID_GAINS}, 1 frame, {sc.name} "
          f"{horizon_s:g} s ({n} steps), best of {repeat} calls; {_load()}")
    print("| simulator | build s | s per run | steps/s | max abs diff of e from the oracle (µrad) |")
    print("|---|---|---|---|---|")
    for name, build, sec, sps, diff in rows:
        b = "-" if build is None else f"{build:.2f}"
        print(f"| {name} | {b} | {sec:.4g} | {sps:.3g} | {diff:.2e} |")
    print(f"(for scale: the residual e over the run has rms {np.sqrt(np.mean(e_ref ** 2)):.3g} µrad)")
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("part", nargs="?", default="all", choices=("search", "simulator", "all"))
    ap.add_argument("--kinds", default="pid,improved-adrc", help="search: comma-separated kinds")
    ap.add_argument("--cap-s", type=float, default=None,
                    help="search: wall-time budget of each hand search (s; default 200, --quick 20)")
    ap.add_argument("--max-evals", type=int, default=5000, help="search: evaluation budget of each")
    ap.add_argument("--de", action="store_true", help="search: differential evolution too")
    ap.add_argument("--horizon", type=float, default=None, help="simulator: seconds (default 4, --quick 1)")
    ap.add_argument("--repeat", type=int, default=None, help="simulator: timed calls (default 5, --quick 2)")
    ap.add_argument("--quick", action="store_true", help="a short run of each part")
    args = ap.parse_args(argv)
    q = args.quick
    if args.part in ("search", "all"):
        cap = args.cap_s if args.cap_s is not None else (20.0 if q else 200.0)
        search([k for k in args.kinds.split(",") if k], cap, args.max_evals, args.de)
    if args.part in ("simulator", "all"):
        simulator(args.horizon if args.horizon is not None else (1.0 if q else 4.0),
                  args.repeat if args.repeat is not None else (2 if q else 5))


if __name__ == "__main__":
    main()
