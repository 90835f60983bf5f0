"""Wall time and result of ``fsmtune tune`` for every kind, cold and warm, beside another checkout.

For each kind, ``fsmtune tune --plant paper --controller KIND --seed 1 --json`` runs as a whole
process (interpreter start included):

* ``cold``: with an empty compiled-function cache (``FSMTUNE_CACHE_DIR`` a new folder);
* ``warm``: again with the cache the cold run filled.

``--other DIR`` runs the same commands against the checkout in ``DIR`` (for instance the
previous ``main``: ``git worktree add /tmp/main0 origin/main``) in the same session, so both
columns meet the same machine load. ``--scaling`` adds the tuning time against the horizon (1, 2,
4, 8 s per scenario, metric window the last second or half) and against the number of scenarios
(1, 4, 8 sines between 5 and 20 Hz), for the kinds given with ``--scaling-kinds``. Run::

    python benchmarks/bench_tune_kinds.py [--kinds pid,integrator] [--other /tmp/main0] [--scaling]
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
    print("| checkout | kind | cold s | warm s | iterations | exact RMSE per scenario (µrad) | exit |")
    print("|---|---|---|---|---|---|---|")
    for kind in kinds:
        for label, co in checkouts:
            with tempfile.TemporaryDirectory(prefix="fsmtune-bench-cache-") as cache:
                cold, doc, rc = run_tune(co, kind, Path(cache))
                warm, doc2, rc2 = run_tune(co, kind, Path(cache))
            print(f"| {label} | {kind} | {cold:.1f} | {warm:.1f} | {_iters(doc)} | {_rmse(doc)} | {rc} |",
                  flush=True)


def _scenario_file(folder: Path, name: str, freqs, horizon_s: float) -> Path:
    window = min(1.0, horizon_s / 2)
    lines = []
    for f in freqs:
        lines += ["[[scenario]]", f'name = "ccd-{f:g}hz"', 'topology = "ccd"', f"duration_s = {horizon_s}",
                  f"metric_start_s = {horizon_s - window}", "noise_rms = 0.1",
                  f"beam = [{{amplitude = 50.0, freq_hz = {f}}}]", ""]
    path = folder / f"{name}.toml"
    path.write_text("\n".join(lines))
    return path


def scaling(checkout: Path, kinds):
    freqs8 = (5, 7.5, 10, 12.5, 15, 17.5, 20, 10)
    with tempfile.TemporaryDirectory(prefix="fsmtune-bench-scen-") as tmp:
        tmp = Path(tmp)
        print("\n| kind | horizon s | scenarios | wall s (warm cache) | exact RMSE |")
        print("|---|---|---|---|---|")
        for kind in kinds:
            cases = [(h, (5, 10, 15, 20)) for h in (1, 2, 4, 8)] + [(4, (10,)), (4, freqs8)]
            for h, fr in cases:
                path = _scenario_file(tmp, f"s{h}-{len(fr)}", fr, h)
                cache = tmp / f"cache-{kind}-{h}-{len(fr)}"
                run_tune(checkout, kind, cache, path)  # fills the cache
                wall, doc, rc = run_tune(checkout, kind, cache, path)
                print(f"| {kind} | {h} | {len(fr)} | {wall:.1f} | {_rmse(doc)} |", flush=True)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--kinds", default=",".join(KINDS))
    ap.add_argument("--other", default=None, metavar="DIR", help="another checkout to run beside this one")
    ap.add_argument("--scaling", action="store_true", help="also time against horizon and scenario count")
    ap.add_argument("--scaling-kinds", default="integrator,improved-adrc")
    args = ap.parse_args(argv)
    checkouts = [("this", ROOT)] + ([("other", Path(args.other).resolve())] if args.other else [])
    kinds_table(checkouts, [k for k in args.kinds.split(",") if k])
    if args.scaling:
        scaling(ROOT, [k for k in args.scaling_kinds.split(",") if k])


if __name__ == "__main__":
    main()
