#!/usr/bin/env python3
"""Write N synthetic FRF logs of a production line (for trying ``fsmtune run`` batch mode).

Each unit is the paper's plant (docs/model.md#the-plant) with its own scatter — ``k`` ±10 %, ``wn`` ±8 %,
``zeta`` ±10 % (uniform), a delay of 1 frame plus 0–100 µs — measured by
:func:`fsmtune.data.frf.synthetic_frf` (1.5 % complex noise, 200 points, 5 Hz – 5 kHz). The
truth of each unit is in its header comment and in ``truth.txt``.

Usage: ``python scripts/make_synthetic_units.py OUT_DIR [--n 8] [--seed 1]``
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from fsmtune.data.frf import synthetic_frf  # noqa: E402
from fsmtune.plant import PAPER_PLANT, PlantModel  # noqa: E402


def make(out: Path, n: int = 8, seed: int = 1) -> list:
    rng = np.random.default_rng(seed)
    out.mkdir(parents=True, exist_ok=True)
    f = np.geomspace(5.0, 5000.0, 200)
    rows = ["unit,k,wn_rad_s,zeta,delay_s"]
    paths = []
    for i in range(n):
        p = PlantModel(PAPER_PLANT.k * rng.uniform(0.9, 1.1),
                       PAPER_PLANT.wn_rad_s * rng.uniform(0.92, 1.08),
                       PAPER_PLANT.zeta * rng.uniform(0.9, 1.1), 1e-3 + rng.uniform(0, 1e-4))
        name = f"unit-{i + 1:02d}"
        path = out / f"{name}.csv"
        synthetic_frf(p, f, noise=0.015, seed=seed * 1000 + i).write_csv(
            path, comment=f"synthetic unit {name}: k = {p.k:.6g}, wn_rad_s = {p.wn_rad_s:.6g}, "
                          f"zeta = {p.zeta:.6g}, delay_s = {p.delay_s:.6g}")
        rows.append(f"{name},{p.k:.8g},{p.wn_rad_s:.8g},{p.zeta:.8g},{p.delay_s:.8g}")
        paths.append(path)
    (out / "truth.txt").write_text("\n".join(rows) + "\n")
    return paths


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out", type=Path)
    ap.add_argument("--n", type=int, default=8)
    ap.add_argument("--seed", type=int, default=1)
    a = ap.parse_args(argv)
    for p in make(a.out, a.n, a.seed):
        print(p)
    return 0


if __name__ == "__main__":
    sys.exit(main())
