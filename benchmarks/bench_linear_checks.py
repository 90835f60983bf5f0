"""Time of the tuner's linear checks per call, this checkout against another revision.

For each kind (default ``improved-adrc``, ``adrc``, ``pid``) and each of its feedback spaces
(``fsmtune.tune.space.feedback_spaces``, paper plant, 1 ms, one frame), a
``LinearChecks`` with the tuner's five robustness variants is evaluated at ``--points``
random points of the unit cube (seeded; the same points on both sides): the time of
``LinearChecks.__call__`` per call over all points and over the stable ones only (where the
``Ms`` peak is computed: most of a tuning run's evaluations), of ``variant_radii`` per call (the
best of ``--repeat`` passes), and whether the values (``CheckValues`` and the radii) are the
same on both sides.

The other side is either a git revision (``--rev``, default the commit before the fast
linear checks; its tree is exported with ``git archive`` to a temporary directory and
imported from there in a subprocess) or, with ``--reference``, this checkout with
``peak_gain`` forced onto the batched solve over the whole grid (``fsmtune.sim.lti.solve_path``).

Run from the repository root::

    nice -n 10 python benchmarks/bench_linear_checks.py [--rev REV | --reference] [--points 200]

and write the load (``uptime``) beside the figures.
"""
from __future__ import annotations

import argparse
import json
import math
import os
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


def _worker(args):
    res = measure(args.kinds, args.points, args.repeat, args.seed, args.reference)
    # inf/nan as strings: JSON has neither
    print(json.dumps(res, default=str, allow_nan=True))


def _run(src: Path, args, reference=False) -> list:
    cmd = [sys.executable, str(Path(__file__).resolve()), "--worker", "--points", str(args.points),
           "--repeat", str(args.repeat), "--seed", str(args.seed), "--kinds", *args.kinds]
    if reference:
        cmd.append("--reference")
    env = {**os.environ, "PYTHONPATH": str(src)}
    proc = subprocess.run(cmd, cwd=str(src), env=env, capture_output=True, text=True, check=True)
    return json.loads(proc.stdout.strip().splitlines()[-1])


def _export(rev: str, into: Path) -> Path:
    tar = into / "tree.tar"
    with open(tar, "wb") as fh:
        subprocess.run(["git", "archive", rev], cwd=str(ROOT), stdout=fh, check=True)
    with tarfile.open(tar) as tf:
        tf.extractall(into / "tree")
    return into / "tree"


def _same(a, b) -> bool:
    return json.dumps(a["values"]) == json.dumps(b["values"]) and json.dumps(a["radii"]) == json.dumps(b["radii"])


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rev", default=BASE_REV, help="git revision to compare with (default %(default)s)")
    ap.add_argument("--reference", action="store_true",
                    help="compare with this checkout on the solve-only peak_gain instead of --rev")
    ap.add_argument("--points", type=int, default=200)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--kinds", nargs="+", default=["improved-adrc", "adrc", "pid"])
    ap.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.worker:
        return _worker(args)
    with tempfile.TemporaryDirectory() as tmp:
        if args.reference:
            before, label = _run(ROOT, args, reference=True), "solve-only peak_gain"
        else:
            before, label = _run(_export(args.rev, Path(tmp)), args), f"rev {args.rev}"
        after = _run(ROOT, args)
    print(f"LinearChecks per call, {args.points} random points per space, best of {args.repeat}; "
          f"before = {label}, after = this checkout\n")
    print("µs per call, before → after (speed-up)\n")
    print("| kind | space | stable | `__call__`, all points | `__call__`, stable points "
          "| `variant_radii` | same values |")
    print("|---|---|---|---|---|---|---|")
    keys = ("call_s", "stable_s", "radii_s")
    tot = {k: [0.0, 0.0] for k in keys}

    def cell(tb, ta):
        return f"{tb * 1e6:.0f} → {ta * 1e6:.0f} ({tb / ta:.2f}x)"

    for b, a in zip(before, after):
        for k in keys:
            tot[k][0] += b[k]
            tot[k][1] += a[k]
        print(f"| {a['kind']} | {a['space']} | {a['stable']}/{args.points} | "
              + " | ".join(cell(b[k], a[k]) for k in keys) + f" | {'yes' if _same(a, b) else 'NO'} |")
    print("| sum | | | " + " | ".join(cell(*tot[k]) for k in keys) + " | |")


if __name__ == "__main__":
    main()
