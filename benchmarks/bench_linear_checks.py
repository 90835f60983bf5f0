"""Time of the tuner's linear checks per call, this checkout against another revision.

For each kind (default ``improved-adrc``, ``adrc``, ``pid``) and each of its feedback spaces
(``fsmtune.tune.space.feedback_spaces``, paper plant, 1 ms, one frame), a
``LinearChecks`` with the tuner's five robustness variants is evaluated at ``--points``
random points of the unit cube (seeded; the same points on both sides): the time of
``LinearChecks.__call__`` per call over all points and over the stable ones only (where the
``Ms`` peak is computed: most of a tuning run's evaluations), of ``variant_radii`` per call (the
best of ``--repeat`` passes), and whether the values (``CheckValues`` and the radii) are the
same on both sides.

With ``--tune KIND`` the points are instead those the tuner evaluates: ``tune('paper', KIND,
seed=1)`` is run once on this checkout with every ``LinearChecks`` it builds and every point it
evaluates recorded, and both sides replay them (same constructors, same calls, same order).

The other side is either a git revision (``--rev``, default the commit before the fast
linear checks; its tree is exported with ``git archive`` to a temporary directory and
imported from there in a subprocess) or, with ``--reference``, this checkout with
``peak_gain`` forced onto the batched solve over the whole grid (``fsmtune.sim.lti.solve_path``).

Run from the repository root::

    nice -n 10 python benchmarks/bench_linear_checks.py [--rev REV | --reference] [--points 200]
    nice -n 10 python benchmarks/bench_linear_checks.py --tune improved-adrc

and write the load (``uptime``) beside the figures.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import pickle
import subprocess
import sys
import tarfile
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
#: the last commit before the modal peak_gain and the stacked closed loops
BASE_REV = "1c94985"


def measure(kinds, n_points, repeat, seed, reference=False):
    """Per space: times (s per call) of ``__call__`` and ``variant_radii`` and the values."""
    import contextlib

    import numpy as np

    from fsmtune.controllers.base import ParamSet
    from fsmtune.plant import PAPER_PLANT
    from fsmtune.tune.constraints import LinearChecks
    from fsmtune.tune.space import feedback_spaces
    from fsmtune.tune.stages import _lin_variants

    ctx = contextlib.nullcontext()
    if reference:
        from fsmtune.sim.lti import solve_path

        ctx = solve_path()
    ts, D = 1e-3, 1
    out = []
    with ctx:
        for kind in kinds:
            for sp in feedback_spaces(kind, PAPER_PLANT, ts, D):
                ps = ParamSet(sp.kind, ts, D, math.inf, dict(sp.fixed), dict(sp.options))
                lc = LinearChecks(PAPER_PLANT, ps, sp.names, D, ts, (), _lin_variants(PAPER_PLANT, D))
                rng = np.random.default_rng(seed)
                pts = [sp.from_unit(x) for x in rng.random((n_points, sp.dim))]
                vals = [lc(p) for p in pts]          # warm-up, and the values
                radii = [lc.variant_radii(p) for p in pts]
                stable = [p for p, v in zip(pts, vals) if v.stable]
                t_call = t_radii = t_stable = math.inf
                for _ in range(repeat):
                    t0 = time.perf_counter()
                    for p in pts:
                        lc(p)
                    t1 = time.perf_counter()
                    for p in pts:
                        lc.variant_radii(p)
                    t2 = time.perf_counter()
                    for p in stable:
                        lc(p)
                    t3 = time.perf_counter()
                    t_call = min(t_call, (t1 - t0) / n_points)
                    t_radii = min(t_radii, (t2 - t1) / n_points)
                    t_stable = min(t_stable, (t3 - t2) / max(len(stable), 1))
                out.append({
                    "kind": kind, "space": sp.label, "stable": sum(v.stable for v in vals),
                    "call_s": t_call, "radii_s": t_radii, "stable_s": t_stable,
                    "values": [[v.ms, v.rho_cl, v.eso_rho, list(v.ilc_norms)] for v in vals],
                    "radii": [list(r) for r in radii],
                })
    return out


def record_tune(kind, path):
    """Run ``tune('paper', kind, seed=1)`` recording each ``LinearChecks`` (constructor
    arguments) and the points of its ``__call__`` and ``variant_radii`` calls, into ``path``."""
    from fsmtune.tune import constraints, tune

    rec = []
    init, call, radii = (constraints.LinearChecks.__init__, constraints.LinearChecks.__call__,
                         constraints.LinearChecks.variant_radii)

    def rec_init(self, *a, **k):
        init(self, *a, **k)
        self._bench = len(rec)
        rec.append({"args": a, "kwargs": k, "calls": [], "radii": []})

    def rec_call(self, pvec, *a, **k):
        rec[self._bench]["calls"].append(list(map(float, pvec)))
        return call(self, pvec, *a, **k)

    def rec_radii(self, pvec):
        rec[self._bench]["radii"].append(list(map(float, pvec)))
        return radii(self, pvec)

    constraints.LinearChecks.__init__ = rec_init
    constraints.LinearChecks.__call__ = rec_call
    constraints.LinearChecks.variant_radii = rec_radii
    try:
        tune("paper", kind, seed=1, on_reject="return")
    finally:
        constraints.LinearChecks.__init__, constraints.LinearChecks.__call__ = init, call
        constraints.LinearChecks.variant_radii = radii
    with open(path, "wb") as fh:
        pickle.dump(rec, fh)


def replay(path, repeat, reference=False):
    """Time the recorded calls (one row for all of them)."""
    import contextlib

    from fsmtune.tune.constraints import LinearChecks

    with open(path, "rb") as fh:
        rec = pickle.load(fh)
    ctx = contextlib.nullcontext()
    if reference:
        from fsmtune.sim.lti import solve_path

        ctx = solve_path()
    with ctx:
        lcs = [LinearChecks(*r["args"], **r["kwargs"]) for r in rec]
        vals = [[lc(p) for p in r["calls"]] for lc, r in zip(lcs, rec)]
        radii = [[lc.variant_radii(p) for p in r["radii"]] for lc, r in zip(lcs, rec)]
        n_call = sum(len(r["calls"]) for r in rec)
        n_radii = sum(len(r["radii"]) for r in rec)
        t_call = t_radii = math.inf
        for _ in range(repeat):
            t0 = time.perf_counter()
            for lc, r in zip(lcs, rec):
                for p in r["calls"]:
                    lc(p)
            t1 = time.perf_counter()
            for lc, r in zip(lcs, rec):
                for p in r["radii"]:
                    lc.variant_radii(p)
            t2 = time.perf_counter()
            t_call, t_radii = min(t_call, (t1 - t0) / n_call), min(t_radii, (t2 - t1) / max(n_radii, 1))
    flat = [v for vs in vals for v in vs]
    return [{"kind": "tune", "space": f"{len(rec)} evaluators, {n_call} calls, {n_radii} radii",
             "stable": sum(v.stable for v in flat), "n": n_call,
             "call_s": t_call, "radii_s": t_radii, "stable_s": math.nan,
             "values": [[v.ms, v.rho_cl, v.eso_rho, list(v.ilc_norms)] for v in flat],
             "radii": [list(r) for rs in radii for r in rs]}]


def _worker(args):
    if args.record:
        record_tune(args.tune, args.record)
        return None
    if args.replay:
        res = replay(args.replay, args.repeat, args.reference)
    else:
        res = measure(args.kinds, args.points, args.repeat, args.seed, args.reference)
    # inf/nan as strings: JSON has neither
    print(json.dumps(res, default=str, allow_nan=True))


def _run(src: Path, args, reference=False, extra=()) -> list:
    cmd = [sys.executable, str(Path(__file__).resolve()), "--worker", "--points", str(args.points),
           "--repeat", str(args.repeat), "--seed", str(args.seed), "--kinds", *args.kinds, *extra]
    if reference:
        cmd.append("--reference")
    env = {**os.environ, "PYTHONPATH": str(src)}
    proc = subprocess.run(cmd, cwd=str(src), env=env, capture_output=True, text=True)
    if proc.returncode:
        sys.exit(f"worker failed ({src}):\n{proc.stderr}")
    lines = proc.stdout.strip().splitlines()
    return json.loads(lines[-1]) if lines else None


def _export(rev: str, into: Path) -> Path:
    tar = into / "tree.tar"
    with open(tar, "wb") as fh:
        subprocess.run(["git", "archive", rev], cwd=str(ROOT), stdout=fh, check=True)
    with tarfile.open(tar) as tf:
        tf.extractall(into / "tree", **({"filter": "data"} if hasattr(tarfile, "data_filter") else {}))
    return into / "tree"


def _same(a, b) -> bool:
    return all(json.dumps(a[k]) == json.dumps(b[k]) for k in ("values", "radii"))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rev", default=BASE_REV, help="git revision to compare with (default %(default)s)")
    ap.add_argument("--reference", action="store_true",
                    help="compare with this checkout on the solve-only peak_gain instead of --rev")
    ap.add_argument("--points", type=int, default=200)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--kinds", nargs="+", default=["improved-adrc", "adrc", "pid"])
    ap.add_argument("--tune", metavar="KIND", help="replay the points tune('paper', KIND) evaluates")
    ap.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--record", help=argparse.SUPPRESS)
    ap.add_argument("--replay", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.worker:
        return _worker(args)
    with tempfile.TemporaryDirectory() as tmp:
        extra = ()
        if args.tune:
            rec = str(Path(tmp) / "points.pkl")
            _run(ROOT, args, extra=("--tune", args.tune, "--record", rec))
            extra = ("--replay", rec)
        if args.reference:
            before, label = _run(ROOT, args, reference=True, extra=extra), "solve-only peak_gain"
        else:
            before, label = _run(_export(args.rev, Path(tmp)), args, extra=extra), f"rev {args.rev}"
        after = _run(ROOT, args, extra=extra)
    pts = f"the points of tune('paper', {args.tune!r}, seed=1)" if args.tune else \
        f"{args.points} random points per space"
    print(f"LinearChecks per call, {pts}, best of {args.repeat}; "
          f"before = {label}, after = this checkout\n")
    print("µs per call, before → after (speed-up)\n")
    print("| kind | space | stable | `__call__`, all points | `__call__`, stable points "
          "| `variant_radii` | same values |")
    print("|---|---|---|---|---|---|---|")
    keys = ("call_s", "stable_s", "radii_s")
    tot = {k: [0.0, 0.0] for k in keys}

    def cell(tb, ta):
        if not (math.isfinite(tb) and math.isfinite(ta)):
            return "–"
        return f"{tb * 1e6:.0f} → {ta * 1e6:.0f} ({tb / ta:.2f}x)"

    for b, a in zip(before, after):
        for k in keys:
            tot[k][0] += b[k]
            tot[k][1] += a[k]
        print(f"| {a['kind']} | {a['space']} | {a['stable']}/{a.get('n', args.points)} | "
              + " | ".join(cell(b[k], a[k]) for k in keys) + f" | {'yes' if _same(a, b) else 'NO'} |")
    print("| sum | | | " + " | ".join(cell(*tot[k]) for k in keys) + " | |")


if __name__ == "__main__":
    main()
