"""Tuning cost by CasADi gradients against derivative-free search, and against the horizon.

One cost for every method: ``f(x) = log J`` with ``J`` the mean over the scenarios of the window
mean square of the error (docs/model.md ``paper-table1``: ccd, 1 ms, 1 frame, 0.1 µrad noise) of the
``pid`` baseline, its four gains (``kp, ki, kd, tf``) free in log10 space inside the tuner's
bounds, exact ops, no constraints (the PID's cost is finite from both starts; the ADRC kinds'
paper and bandwidth starts are unstable at 1 frame, which would make the comparison one of
failure handling). From the same starts (the law's defaults — its "paper" start — and the
tuner's bandwidth rule) it is minimised by

* ``lbfgsb-casadi``: scipy L-BFGS-B with the exact CasADi gradient of the JIT-compiled graph;
* ``ipopt-casadi``: CasADi ``nlpsol('ipopt')``, exact gradients, limited-memory Hessian;
* ``nm-compiled``: scipy Nelder–Mead on the same compiled function (no gradients);
* ``nm-numpy``: Nelder–Mead on the per-sample NumPy loop (``run_numpy``, the way one would
  write it by hand), capped at ``--nm-numpy-evals`` evaluations (it is ~100× slower per call);
* ``de-compiled``: scipy differential evolution on the compiled function (seeded).

Then the tuning time (build + L-BFGS-B from the paper start) against the horizon, 1, 2, 4, 8 s
per scenario (metric window the last half, at most 1 s). Run::

    /work/venv/bin/python benchmarks/bench_tune.py [--horizon 4] [--nm-numpy-evals 150] [--quick]
"""
from __future__ import annotations

import argparse
import math
import time
from dataclasses import replace

import numpy as np

from fsmtune.controllers.base import ParamSet
from fsmtune.plant import PAPER_PLANT
from fsmtune.sim import graph as _loop
from fsmtune.sim import build_closed_loop, run_numpy, scenario_data
from fsmtune.sim.scenarios import paper_table1
from fsmtune.tune.space import Space, Var, bandwidth_start, feedback_spaces, paper_start

SEED = 1


def space():
    return feedback_spaces("pid", PAPER_PLANT)[0]


def scenarios(horizon_s):
    m = min(1.0, horizon_s / 2)
    return tuple(replace(s, duration_s=horizon_s, metric_start_s=horizon_s - m) for s in paper_table1())


class CompiledCost:
    """``log J`` on the CasADi graph (JIT), with its gradient."""

    def __init__(self, sp, scs, jit=True):
        import casadi as ca

        t0 = time.perf_counter()
        ps = ParamSet(sp.kind, 1e-3, 1, math.inf, dict(sp.fixed), dict(sp.options))
        # the tuner caches compiled horizons by structure; a benchmark times every compile
        _loop._COMPILED.clear()
        cl = build_closed_loop(PAPER_PLANT, ps, scs, free=sp.names, jit=jit, seed=SEED)
        p = ca.MX.sym("p", sp.dim)
        J = sum(cl.mean_squares(p)) / len(scs)
        # x in the unit cube -> p = 10^(lo + x (hi - lo)), so every method sees the same f(x)
        x = ca.MX.sym("x", sp.dim)
        lo = ca.DM([math.log10(v.lo) for v in sp.variables])
        hi = ca.DM([math.log10(v.hi) for v in sp.variables])
        px = 10 ** (lo + x * (hi - lo))
        fx = ca.log(ca.substitute(J, p, px))
        self.x = x
        self.fx = fx
        self.f = ca.Function("f", [x], [fx])
        self.fg = ca.Function("fg", [x], [fx, ca.gradient(fx, x)])
        self.fg(np.full(sp.dim, 0.5))
        self.build_s = time.perf_counter() - t0
        self.n = 0

    def __call__(self, x):
        self.n += 1
        with np.errstate(all="ignore"):
            v = float(self.f(np.asarray(x, dtype=float)))
        return v if math.isfinite(v) else 50.0

    def with_grad(self, x):
        self.n += 1
        with np.errstate(all="ignore"):
            v, g = self.fg(np.asarray(x, dtype=float))
        v, g = float(v), np.asarray(g, dtype=float).ravel()
        if not (math.isfinite(v) and np.all(np.isfinite(g))):
            return 50.0, np.zeros_like(g)
        return v, g


class NumpyCost:
    """The same ``log J`` written by hand: the per-sample NumPy loop of ``run_numpy``."""

    def __init__(self, sp, scs):
        self.sp = sp
        self.scs = scs
        self.sds = [scenario_data(PAPER_PLANT, sc, SEED) for sc in scs]
        self.n = 0

    def __call__(self, x):
        self.n += 1
        gains = self.sp.gains(np.clip(x, 0, 1))
        ps = ParamSet(self.sp.kind, 1e-3, 1, math.inf, gains, dict(self.sp.options))
        ms = []
        for sd in self.sds:
            run = run_numpy(PAPER_PLANT, ps, sd)
            if run.diverged:
                return 50.0
            e = run.out[0]
            ms.append(float(np.mean(e[sd.mask] ** 2)))
        return math.log(float(np.mean(ms)))


def run_methods(sp, scs, starts, nm_numpy_evals, quick):
    from scipy.optimize import differential_evolution, minimize

    import casadi as ca

    cc = CompiledCost(sp, scs)
    rows = []
    bounds = [(0.0, 1.0)] * sp.dim
    for sname, x0 in starts:
        f0 = cc(x0)
        # L-BFGS-B + CasADi gradients
        cc.n = 0
        t0 = time.perf_counter()
        r = minimize(cc.with_grad, x0, jac=True, method="L-BFGS-B", bounds=bounds,
                     options={"maxiter": 200, "ftol": 1e-10})
        rows.append(("lbfgsb-casadi", sname, time.perf_counter() - t0, cc.n, f0, r.fun))
        # IPOPT, exact gradient, L-BFGS Hessian
        S = ca.nlpsol("S", "ipopt", {"x": cc.x, "f": cc.fx},
                      {"ipopt.hessian_approximation": "limited-memory", "ipopt.print_level": 0,
                       "print_time": False, "ipopt.max_iter": 200, "ipopt.tol": 1e-8})
        t0 = time.perf_counter()
        sol = S(x0=x0, lbx=0, ubx=1)
        st = S.stats()
        rows.append(("ipopt-casadi", sname, time.perf_counter() - t0, int(st.get("iter_count", -1)), f0,
                     float(sol["f"])))
        # Nelder–Mead on the compiled function
        cc.n = 0
        t0 = time.perf_counter()
        r = minimize(cc, x0, method="Nelder-Mead", bounds=bounds,
                     options={"maxfev": 400 if quick else 2000, "xatol": 1e-5, "fatol": 1e-7})
        rows.append(("nm-compiled", sname, time.perf_counter() - t0, cc.n, f0, r.fun))
        # Nelder–Mead on the per-sample NumPy loop (capped)
        nc = NumpyCost(sp, scs)
        t0 = time.perf_counter()
        r = minimize(nc, x0, method="Nelder-Mead", bounds=bounds,
                     options={"maxfev": nm_numpy_evals, "xatol": 1e-5, "fatol": 1e-7})
        rows.append(("nm-numpy (capped)", sname, time.perf_counter() - t0, nc.n, f0, r.fun))
    cc.n = 0
    t0 = time.perf_counter()
    r = differential_evolution(cc, bounds, maxiter=10 if quick else 40, popsize=8, rng=np.random.default_rng(SEED),
                               polish=False, init="sobol", tol=1e-6)
    rows.append(("de-compiled", "sobol", time.perf_counter() - t0, cc.n, float("nan"), r.fun))
    return cc.build_s, rows


def horizon_scaling(sp, x0, horizons):
    from scipy.optimize import minimize

    out = []
    for h in horizons:
        scs = scenarios(h)
        cc = CompiledCost(sp, scs)
        t0 = time.perf_counter()
        r = minimize(cc.with_grad, x0, jac=True, method="L-BFGS-B", bounds=[(0, 1)] * sp.dim,
                     options={"maxiter": 100})
        t_solve = time.perf_counter() - t0
        t0 = time.perf_counter()
        for _ in range(5):
            cc.with_grad(x0)
        t_grad = (time.perf_counter() - t0) / 5
        out.append((h, cc.build_s, t_solve, int(r.nit), t_grad, float(r.fun)))
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--horizon", type=float, default=4.0, help="seconds per scenario for the method table")
    ap.add_argument("--nm-numpy-evals", type=int, default=150)
    ap.add_argument("--quick", action="store_true", help="fewer iterations (smoke run)")
    ap.add_argument("--horizons", default="1,2,4,8")
    args = ap.parse_args(argv)
    sp = space()
    starts = [("paper", sp.to_unit(paper_start(sp))),
              ("bandwidth", sp.to_unit(bandwidth_start(sp, PAPER_PLANT, 1e-3, 1)))]
    scs = scenarios(args.horizon)
    build_s, rows = run_methods(sp, scs, starts, args.nm_numpy_evals, args.quick)
    print(f"## Same cost (log J, pid, 4 gains, paper-table1 {args.horizon:g} s; "
          f"graph build + JIT {build_s:.1f} s, not included)\n")
    print("| method | start | wall s | evaluations/iterations | cost J before | cost J after |")
    print("| --- | --- | --- | --- | --- | --- |")
    for m, s, t, n, f0, f1 in rows:
        j0 = "" if not math.isfinite(f0) else f"{math.exp(f0):.4g}"
        print(f"| {m} | {s} | {t:.2f} | {n} | {j0} | {math.exp(f1):.4g} |")
    hs = [float(h) for h in args.horizons.split(",")]
    print("\n## Tuning time against horizon (L-BFGS-B + CasADi gradients from the paper start)\n")
    print("| horizon s | build+JIT s | solve s | iterations | cost+gradient ms | cost J after |")
    print("| --- | --- | --- | --- | --- | --- |")
    for h, b, t, it, tg, f in horizon_scaling(sp, starts[0][1], hs):
        print(f"| {h:g} | {b:.1f} | {t:.2f} | {it} | {1e3 * tg:.1f} | {math.exp(f):.4g} |")


if __name__ == "__main__":
    main()
