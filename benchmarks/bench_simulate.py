"""Throughput of the closed-loop simulator, in closed-loop steps per second.

The fast path is what the tuner calls: ``build_closed_loop(...)`` over ``paper-table1`` (4
scenarios × 4000 samples) as a CasADi function of free gains, interpreted and JIT-compiled
with gcc; beside it the plain Python loop (the oracle, ``run_numpy``). Run::

    /work/venv/bin/python benchmarks/bench_simulate.py [--repeat N] [--kinds a,b,...]

Target: over 1 million steps/s for improved ADRC on the fast path.
"""
from __future__ import annotations

import argparse
import dataclasses
import time

import numpy as np

from fsmtune.controllers.base import ParamSet
from fsmtune.plant import PAPER_PLANT
from fsmtune.sim import build_closed_loop, run_numpy, scenario_data
from fsmtune.sim.scenarios import paper_table1


def param_sets():
    from fsmtune.controllers.presets import load_params

    k = PAPER_PLANT.k
    return {
        "integrator": (ParamSet("integrator", gains={"g": 0.34, "g2": 0.05, "k": k}), ("g", "g2")),
        "pid": (ParamSet("pid", gains={}), ("kp", "ki")),
        "adrc": (ParamSet("adrc", gains={}), ("w0", "beta1", "beta2")),
        "improved-adrc": (load_params("paper:improved-adrc"), ("w0", "c", "lambda1", "mu1")),
        "improved-adrc-ilc": (load_params("paper:improved-adrc-ilc").with_gains(ilc_p=1e-3, ilc_gamma=0.0),
                              ("w0", "c", "lambda1", "mu1", "ilc_p")),
    }


def _time(f, repeat):
    f()  # warm-up
    t0 = time.perf_counter()
    for _ in range(repeat):
        f()
    return (time.perf_counter() - t0) / repeat


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=20)
    ap.add_argument("--kinds", default=None, help="comma-separated subset")
    args = ap.parse_args(argv)
    scs = paper_table1()
    n_steps = sum(s.n_samples for s in scs)
    oracle_sc = dataclasses.replace(scs[1], duration_s=0.5, metric_start_s=0.25)
    sets = param_sets()
    kinds = args.kinds.split(",") if args.kinds else list(sets)
    rows = []
    for kind in kinds:
        ps, free = sets[kind]
        row = [kind]
        for jit in (False, True):
            t0 = time.perf_counter()
            cl = build_closed_loop(PAPER_PLANT, ps, scs, free=free, jit=jit)
            build = time.perf_counter() - t0
            p0 = cl.p0
            dt = _time(lambda: cl.function(p0), args.repeat)
            row += [build, n_steps / dt]
        sd = scenario_data(PAPER_PLANT, oracle_sc)
        dt = _time(lambda: run_numpy(PAPER_PLANT, ps, sd), 2)
        row.append(sd.n / dt)
        rows.append(row)
    print(f"closed-loop steps/s over paper-table1 ({n_steps} steps per call, {args.repeat} calls)")
    hdr = f"{'kind':<18} {'build s':>8} {'casadi':>12} {'build s':>8} {'casadi+jit':>12} {'numpy oracle':>13}"
    print(hdr)
    print("-" * len(hdr))
    for kind, b0, s0, b1, s1, so in rows:
        print(f"{kind:<18} {b0:8.2f} {s0:12.3g} {b1:8.2f} {s1:12.3g} {so:13.3g}")
    return rows


if __name__ == "__main__":
    main()
