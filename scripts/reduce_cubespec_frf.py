#!/usr/bin/env python3
"""Reduce the real CubeSpec FSM measurement to one SISO channel FRF for the package.

Input (read only here, never by fsmtune at run time or in tests):
``../shared/data/external/cubespec_fsm/{u,y}_100mV_test.npy`` — arrays of shape
(8192 samples per period, 3 channels, 3 experiments, 2 periods), fs = 6400 Hz, orthogonal
random-phase multisines on all three piezo inputs exciting bins 1..3839 (0.78 Hz .. 2999 Hz);
outputs are mirror displacements in m (see SOURCE.txt there).

Method: DFT of every period, averaged over the 2 periods (steady state, so averaging removes
noise but not the response); per excited bin k the 3×3 MIMO FRF is G(k) = Y(k)·U(k)⁻¹ with
U, Y the matrices whose columns are the 3 experiments (orthogonal multisines make U invertible).
The SISO channel kept is G11 (piezo input 1 → displacement at reference point 1), converted to
µm/V, every 2nd bin (1.5625 Hz spacing, 1920 points), written as ``freq_hz,re,im``.

Output: ``fsmtune/data/examples/cubespec_fsm_g11_frf.csv`` and the licence/attribution note
``cubespec_fsm_LICENCE.txt`` beside it. Run from the repository root:
``python scripts/reduce_cubespec_frf.py``.
"""
from __future__ import annotations

import hashlib
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
SRC = ROOT.parent / "shared" / "data" / "external" / "cubespec_fsm"
OUT_DIR = ROOT / "fsmtune" / "data" / "examples"
FS_HZ = 6400.0
N = 8192
BINS = np.arange(1, 3840, 2)   # excited bins 1..3839, every 2nd

NOTE = """CubeSpec Fine Steering Mirror — SISO channel FRF G11 (cubespec_fsm_g11_frf.csv)

Derived from the "CubeSpec Fine Steering Mirror benchmark dataset" (KU Leuven), GitHub
repository merijnfloren/fsm-benchmark-data, files data/u_100mV_test.npy and data/y_100mV_test.npy
(repo commit 539a12fef384b086a8562b500498b2fa3899ef70).

Licence: Creative Commons Attribution 4.0 International (CC BY 4.0),
Copyright (c) 2025 Merijn Floren, KU Leuven. https://creativecommons.org/licenses/by/4.0/
Changes made: the time-domain multisine data were reduced to one frequency-response channel
(period-averaged DFTs, G = Y·U^-1 over the 3 experiments, entry (1,1), converted from m/V to
um/V, every 2nd excited bin) by scripts/reduce_cubespec_frf.py of fsmtune.

Please cite: M. Floren, L. Peri, J. De Maeyer, W. De Munter, D. Vandepitte, J.-P. Noel,
"Data-driven state-space identification and nonlinearity assessment of the CubeSpec Fine
Steering Mirror", ISMA-USD 2024, pp. 2042-2052.

Source file SHA-256:
  {sha_u}  u_100mV_test.npy
  {sha_y}  y_100mV_test.npy
"""


def reduce(src: Path = SRC):
    """Return ``(f_hz, G11 in um/V)`` from the 100 mV test set."""
    u = np.load(src / "u_100mV_test.npy")
    y = np.load(src / "y_100mV_test.npy")
    U = np.fft.rfft(u, axis=0).mean(axis=-1)     # (bins, channel, experiment)
    Y = np.fft.rfft(y, axis=0).mean(axis=-1)
    G11 = np.array([(Y[k] @ np.linalg.inv(U[k]))[0, 0] for k in BINS]) * 1e6
    return BINS * FS_HZ / N, G11


def main() -> int:
    if not SRC.is_dir():
        print(f"source data not found: {SRC}", file=sys.stderr)
        return 2
    f, G = reduce()
    lines = ["# CubeSpec FSM (KU Leuven), measured FRF, channel G11: piezo input 1 -> displacement at point 1",
             "# 100 mV rms random-phase multisine, fs 6400 Hz, 2 periods averaged, 3 experiments (G = Y U^-1)",
             "# CC BY 4.0, (c) 2025 Merijn Floren, KU Leuven; see cubespec_fsm_LICENCE.txt",
             "# made by scripts/reduce_cubespec_frf.py",
             "# units: input=V, output=um",
             "freq_hz,re,im"]
    lines += [f"{a:.5f},{b:.7e},{c:.7e}" for a, b, c in zip(f, G.real, G.imag)]
    OUT_DIR.mkdir(parents=True, exist_ok=True)
    (OUT_DIR / "cubespec_fsm_g11_frf.csv").write_text("\n".join(lines) + "\n")
    sha = {n: hashlib.sha256((SRC / f"{n}_100mV_test.npy").read_bytes()).hexdigest() for n in "uy"}
    (OUT_DIR / "cubespec_fsm_LICENCE.txt").write_text(NOTE.format(sha_u=sha["u"], sha_y=sha["y"]))
    print(f"wrote {len(f)} points to {OUT_DIR.relative_to(ROOT)}/cubespec_fsm_g11_frf.csv")
    return 0


if __name__ == "__main__":
    sys.exit(main())
