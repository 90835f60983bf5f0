#!/usr/bin/env python3
"""Benchmark and accuracy figures of plant identification.

Measures, from the repository root with the project venv:

1. ``fsmtune identify`` wall time including interpreter start (subprocess, ``--out`` to a temp
   dir), on the bundled paper example and on the real CubeSpec channel;
2. the fit alone (:func:`fsmtune.identify.plant_fit.fit_plant`), best and median of repeats;
3. parameter recovery over the issue's whole grid: zeta 0.02..1.0, wn 2π·100..2π·2000 rad/s,
   delay 0..2 ms, 1 and 3 % complex noise, log and linear frequency grids (fn/10 .. 5·fn, 200
   points) — worst errors against the tolerances k, wn 1 %, zeta 3 % (or 0.005), delay 10 µs.

Usage: ``python benchmarks/bench_identify.py [--quick] [--json]``.
"""
from __future__ import annotations

import argparse
import itertools
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from fsmtune.data.frf import example_frf_path, read_frf, synthetic_frf  # noqa: E402
from fsmtune.identify.plant_fit import fit_plant  # noqa: E402
from fsmtune.plant import PlantModel  # noqa: E402

ZETAS = (0.02, 0.05, 0.1, 0.3, 0.7, 1.0)
FN_HZ = (100.0, 300.0, 600.0, 1000.0, 2000.0)
DELAYS = (0.0, 0.5e-3, 1e-3, 2e-3)
NOISES = (0.01, 0.03)
GRIDS = ("log", "lin")


def cli_wall(args, repeats):
    times = []
    with tempfile.TemporaryDirectory() as d:
        for _ in range(repeats):
            t = time.perf_counter()
            r = subprocess.run([sys.executable, "-m", "fsmtune", "identify", *args, "--out",
                                str(Path(d) / "p.json")], capture_output=True, text=True)
            times.append(time.perf_counter() - t)
            if r.returncode not in (0, 3):
                raise SystemExit(r.stderr)
    return {"min_s": min(times), "median_s": statistics.median(times)}


def fit_time(frf, repeats, **kw):
    fit_plant(frf, **kw)
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fit_plant(frf, **kw)
        times.append(time.perf_counter() - t)
    return {"min_s": min(times), "median_s": statistics.median(times), "n_points": frf.n}


def grid_recovery(quick):
    cases = list(itertools.product(ZETAS, FN_HZ, DELAYS, NOISES, GRIDS))
    if quick:
        cases = cases[::12]
    worst = {"k": 0.0, "wn": 0.0, "zeta_rel": 0.0, "zeta_abs": 0.0, "zeta_used": 0.0, "delay_s": 0.0}
    fails, times = [], []
    for i, (z, fn, tau, noise, grid) in enumerate(cases):
        truth = PlantModel(1.59, 2 * np.pi * fn, z, tau)
        f = np.geomspace(fn / 10, 5 * fn, 200) if grid == "log" else np.linspace(fn / 10, 5 * fn, 200)
        frf = synthetic_frf(truth, f, noise, seed=i)
        t = time.perf_counter()
        p = fit_plant(frf).plant
        times.append(time.perf_counter() - t)
        e = {"k": abs(p.k / truth.k - 1), "wn": abs(p.wn_rad_s / truth.wn_rad_s - 1),
             "zeta_rel": abs(p.zeta / z - 1), "zeta_abs": abs(p.zeta - z), "delay_s": abs(p.delay_s - tau)}
        # the tolerance on zeta is "3 % or 0.005 absolute": the smaller of the two normalised errors
        e["zeta_used"] = min(e["zeta_rel"] / 0.03, e["zeta_abs"] / 0.005)
        for kk in worst:
            worst[kk] = max(worst[kk], e[kk])
        if not (e["k"] < 0.01 and e["wn"] < 0.01 and e["zeta_used"] < 1 and e["delay_s"] < 10e-6):
            fails.append({"case": [z, fn, tau, noise, grid], **e})
    return {"n_cases": len(cases), "n_fail": len(fails), "failures": fails[:10], "worst": worst,
            "fit_time_max_s": max(times), "fit_time_median_s": statistics.median(times)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer repeats and every 12th grid case")
    ap.add_argument("--json", action="store_true", help="print the figures as JSON")
    a = ap.parse_args(argv)
    rep = 3 if a.quick else 7
    paper, real = example_frf_path("paper"), example_frf_path("cubespec")
    res = {
        "cli_wall_paper": cli_wall([str(paper)], rep),
        "cli_wall_cubespec_fmax500": cli_wall([str(real), "--fmax", "500"], rep),
        "fit_paper": fit_time(read_frf(paper), rep * 3),
        "fit_cubespec_fmax500": fit_time(read_frf(real), rep * 3, fmax_hz=500),
        "fit_cubespec_whole_band": fit_time(read_frf(real), rep),
        "fit_cubespec_3modes_fmax1100": fit_time(read_frf(real), rep, fmax_hz=1100, n_modes=3),
        "grid": grid_recovery(a.quick),
    }
    if a.json:
        print(json.dumps(res, indent=2))
    else:
        for k, v in res.items():
            if k == "grid":
                w = v["worst"]
                print(f"grid: {v['n_cases']} cases, {v['n_fail']} outside tolerance; worst |dk/k| "
                      f"{w['k']:.2e}, |dwn/wn| {w['wn']:.2e}, zeta {w['zeta_used']:.2f} of its "
                      f"tolerance, |dtau| {w['delay_s'] * 1e6:.2f} us; fit time median "
                      f"{v['fit_time_median_s'] * 1e3:.1f} ms, max {v['fit_time_max_s'] * 1e3:.1f} ms")
            else:
                print(f"{k}: min {v['min_s'] * 1e3:.1f} ms, median {v['median_s'] * 1e3:.1f} ms")
    return 0


if __name__ == "__main__":
    sys.exit(main())
