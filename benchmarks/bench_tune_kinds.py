"""Wall time and result of ``fsmtune tune`` for every kind, cold and warm; or its scaling.

Default mode: for each kind, ``fsmtune tune --plant paper --controller KIND --seed 1 --json``
runs as a whole process (interpreter start included):

* ``cold``: with an empty compiled-function cache (``FSMTUNE_CACHE_DIR`` a new folder);
* ``warm``: again with the cache the cold run filled.

``--serial-too`` adds this checkout with ``--workers 1`` (everything in one process; by default
``fsmtune tune`` runs the tasks of the kinds that simulate on two processes where there are two
cores). ``--other DIR`` runs the same commands against the checkout in ``DIR`` (for instance the
previous ``main``: ``git worktree add /tmp/main0 origin/main``) in the same session, so both
columns meet the same machine load.

``--scaling`` instead times the library call ``fsmtune.tune.tune(plant, kind, scenarios,
seed=1, budget="default", robust=True)`` in this process, for one linear kind (``pid``) and one
nonlinear kind (``improved-adrc``; ``--scaling-kinds``), against

* the horizon: 1, 2, 4, 8 s per scenario, four scenarios (``paper-table1``'s 5/10/15/20 Hz);
* the number of scenarios: 1 (10 Hz), 4, 8 (adding 2.5/7.5/12.5/17.5 Hz) at 4 s;

every scenario a copy of ``paper-table1``'s with that horizon and beam frequency, the metric
window the last second (the last half of a shorter horizon). Each case runs cold (empty
compiled-function caches) and warm (the same call again), and prints the wall time, the
solver's iterations and the exact nominal RMSE per scenario. Run::

    python benchmarks/bench_tune_kinds.py [--kinds pid,integrator] [--other /tmp/main0] [--quick]
    python benchmarks/bench_tune_kinds.py --scaling [--scaling-kinds pid,improved-adrc] [--quick]

``--quick``: the kinds ``integrator`` and ``pid``; with ``--scaling``, horizons 1 and 2 s and
1 or 4 scenarios at 1 s, cold only.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
KINDS = ("integrator", "pid", "improved-adrc", "adrc", "improved-adrc-ilc")
QUICK_KINDS = ("integrator", "pid")
#: ``--scaling``: one linear kind and one nonlinear kind
SCALING_KINDS = ("pid", "improved-adrc")


def run_tune(checkout: Path, kind: str, cache: Path, scenarios="paper-table1", extra=()):
    """``(wall_s, document or None, exit status)`` of one ``fsmtune tune`` process."""
    env = {**os.environ, "PYTHONPATH": str(checkout), "FSMTUNE_CACHE_DIR": str(cache)}
    cmd = [sys.executable, "-m", "fsmtune", "tune", "--plant", "paper", "--controller", kind,
           "--seed", "1", "--scenarios", str(scenarios), "--json", *extra]
    t0 = time.perf_counter()
    res = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=str(checkout))
    wall = time.perf_counter() - t0
    try:
        doc = json.loads(res.stdout)
    except json.JSONDecodeError:
        doc = None
    return wall, doc, res.returncode


def _rmse(doc):
    if not doc or "predicted" not in doc:
        return "-"
    return " / ".join(f"{s['rmse']:.3g}" if s.get("rmse") is not None else "div"
                      for s in doc["predicted"]["scenarios"])


def _iters(doc):
    return (doc or {}).get("solver", {}).get("iterations", "-")


def kinds_table(checkouts, kinds):
    """One row per kind and checkout; a checkout is ``(label, dir)`` or ``(label, dir, extra
    arguments of fsmtune tune)``."""
    print("| checkout | kind | cold s | warm s | iterations | exact RMSE per scenario (µrad) | exit |")
    print("|---|---|---|---|---|---|---|")
    for kind in kinds:
        for label, co, *extra in checkouts:
            extra = tuple(extra[0]) if extra else ()
            with tempfile.TemporaryDirectory(prefix="fsmtune-bench-cache-") as cache:
                cold, doc, rc = run_tune(co, kind, Path(cache), extra=extra)
                warm, doc2, rc2 = run_tune(co, kind, Path(cache), extra=extra)
            print(f"| {label} | {kind} | {cold:.1f} | {warm:.1f} | {_iters(doc)} | {_rmse(doc)} | {rc} |",
                  flush=True)


#: the scaling grid: horizons (s) at the paper's four sines, scenario counts at ``COUNT_HORIZON_S``
HORIZONS = (1.0, 2.0, 4.0, 8.0)
COUNTS = (1, 4, 8)
COUNT_HORIZON_S = 4.0
#: ``--quick``: two horizons, and the counts at the shortest horizon
QUICK_HORIZONS = (1.0, 2.0)
QUICK_COUNTS = (1, 4)
QUICK_COUNT_HORIZON_S = 1.0
#: beam frequencies (Hz) of the 1-, 4- and 8-scenario sets: the 4 are ``paper-table1``'s, the 8
#: add the mid-points; the single scenario is ``paper-table1``'s 10 Hz one
FREQS = {1: (10.0,), 4: (5.0, 10.0, 15.0, 20.0),
         8: (5.0, 10.0, 15.0, 20.0, 2.5, 7.5, 12.5, 17.5)}


def scaled_set(horizon_s: float, count: int):
    """``paper-table1`` with another horizon and number of sines: each scenario a copy of
    ``paper-table1``'s first (ccd, 50 µrad beam, 1 ms, 1 frame, 0.1 µrad noise) with its own
    beam frequency, name and noise seed, ``duration_s = horizon_s`` and the metric window the
    last second, or the last half of a shorter horizon."""
    from dataclasses import replace

    from fsmtune.sim.scenarios import Sine, paper_table1

    proto = paper_table1()[0]
    window = min(1.0, horizon_s / 2)
    return tuple(replace(proto, name=f"ccd-{f:g}hz", beam=(Sine(50.0, f),), duration_s=horizon_s,
                         metric_start_s=horizon_s - window, seed=i)
                 for i, f in enumerate(FREQS[count]))


def _tune_once(kind, scs, cache: Path, cold: bool):
    """``(wall_s, TuneResult or None, note)`` of one library call ``tune(...)`` in this process,
    budget ``default``, robustness variants on, seed 1. ``cold``: the compiled-function caches
    (on disk: ``FSMTUNE_CACHE_DIR = cache``, a new folder; in memory: the graph's) start empty."""
    from fsmtune.errors import AcceptanceError
    from fsmtune.plant import PAPER_PLANT
    from fsmtune.sim import graph
    from fsmtune.tune import tune

    os.environ["FSMTUNE_CACHE_DIR"] = str(cache)
    if cold:
        graph._COMPILED.clear()
    t0 = time.perf_counter()
    try:
        res = tune(PAPER_PLANT, kind, scs, seed=1, budget="default", robust=True, on_reject="return")
        note = "accepted" if res.accepted else "rejected"
    except (AcceptanceError, ValueError) as exc:
        res, note = None, f"error: {exc}"
    return time.perf_counter() - t0, res, note


def _rmse_cells(res):
    """``(mean, per scenario)`` of the exact nominal RMSE (µrad) of a result."""
    if res is None:
        return "-", "-"
    v = [s.rmse for s in res.predicted.scenarios]
    per = " / ".join(f"{x:.3g}" if x != float("inf") else "div" for x in v)
    return f"{sum(v) / len(v):.3g}", per


def scaling(kinds, quick=False, warm=True):
    """The tuning time of each kind against the horizon (at four scenarios) and against the
    number of scenarios (at one horizon), one table row per case, printed as it is measured."""
    horizons, counts, hc = ((QUICK_HORIZONS, QUICK_COUNTS, QUICK_COUNT_HORIZON_S) if quick
                            else (HORIZONS, COUNTS, COUNT_HORIZON_S))
    cases = [(h, 4) for h in horizons] + [(hc, c) for c in counts if c != 4 or hc not in horizons]
    print("\ntuning time of fsmtune.tune.tune (budget default, robustness variants on, seed 1), "
          "one process; cold: empty compiled-function caches, warm: the same call again")
    print("| kind | horizon s | scenarios | samples | cold s | warm s | iterations | status |"
          " mean exact RMSE (µrad) | per scenario |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    import casadi  # noqa: F401 (imported before the first timing, as in any later call)
    import fsmtune.tune  # noqa: F401

    rows = []
    with tempfile.TemporaryDirectory(prefix="fsmtune-bench-scaling-") as tmp:
        for kind in kinds:
            for h, c in cases:
                scs = scaled_set(h, c)
                cache = Path(tmp) / f"cache-{kind}-{h:g}-{c}"
                cold, res, note = _tune_once(kind, scs, cache, cold=True)
                warm_s = "-"
                if warm:
                    w, res2, _ = _tune_once(kind, scs, cache, cold=False)
                    warm_s = f"{w:.1f}"
                it = res.solver.get("iterations", "-") if res is not None else "-"
                mean, per = _rmse_cells(res)
                n = sum(s.n_samples for s in scs)
                print(f"| {kind} | {h:g} | {c} | {n} | {cold:.1f} | {warm_s} | {it} | {note} | {mean} | {per} |",
                      flush=True)
                rows.append((kind, h, c, cold, warm_s, it, note, mean))
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--kinds", default=None,
                    help=f"comma-separated kinds of the table (default {','.join(KINDS)})")
    ap.add_argument("--other", default=None, metavar="DIR", help="another checkout to run beside this one")
    ap.add_argument("--serial-too", action="store_true",
                    help="also run this checkout with --workers 1 (one process, as before the "
                         "tuner's tasks; the default uses two processes on two cores)")
    ap.add_argument("--scaling", action="store_true",
                    help="time the library's tune against the horizon and the scenario count instead")
    ap.add_argument("--scaling-kinds", default=",".join(SCALING_KINDS))
    ap.add_argument("--no-warm", action="store_true", help="--scaling: cold runs only")
    ap.add_argument("--quick", action="store_true",
                    help=f"short run: kinds {','.join(QUICK_KINDS)}; --scaling: horizons "
                         f"{'/'.join(f'{h:g}' for h in QUICK_HORIZONS)} s, cold only")
    args = ap.parse_args(argv)
    if args.scaling:
        sys.path.insert(0, str(ROOT))
        return scaling([k for k in args.scaling_kinds.split(",") if k], quick=args.quick,
                       warm=not (args.no_warm or args.quick))
    kinds = args.kinds.split(",") if args.kinds else list(QUICK_KINDS if args.quick else KINDS)
    checkouts = [("this", ROOT)]
    if args.serial_too:
        checkouts.append(("this, --workers 1", ROOT, ("--workers", "1")))
    checkouts += [("other", Path(args.other).resolve())] if args.other else []
    kinds_table(checkouts, [k for k in kinds if k])


if __name__ == "__main__":
    main()
