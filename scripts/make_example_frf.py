#!/usr/bin/env python3
"""Make the bundled example FRF of the paper's plant: ``fsmtune/data/examples/paper_plant_frf.csv``.

The plant is the paper's identified one (docs/model.md#the-plant: a0 = 1.42e7, a1 = 6.03e3, b = 2.26e7, i.e.
k = 1.59 µrad/V, wn = 3768 rad/s = 600 Hz, zeta = 0.80) with a 1 ms pure delay (a camera frame at
1 kHz). "Realistic" noise, as a swept-sine or multisine measurement would show it:

- 1.5 % rms multiplicative complex noise (input-side amplitude/phase jitter, constant SNR);
- additive output noise of rms 0.004·|k| (sensor noise floor), which dominates above ~2 kHz
  where the plant rolls off at −40 dB/decade, so the high-frequency points get noisy;
- 300 log-spaced points from 5 Hz to 5 kHz; phase written wrapped to ±180° (as analysers do);
- a coherence column consistent with that noise: γ² = SNR/(1 + SNR), SNR = |H|²/σ².

Deterministic: seed 20261214. Run from the repository root: ``python scripts/make_example_frf.py``.
"""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from fsmtune.plant import PAPER_PLANT  # noqa: E402

SEED = 20261214
DELAY_S = 1e-3
REL_NOISE = 0.015
ABS_NOISE = 0.004   # times |k|
OUT = ROOT / "fsmtune" / "data" / "examples" / "paper_plant_frf.csv"


def make(seed: int = SEED):
    """Return ``(f_hz, H_noisy, coherence, truth)`` of the example."""
    rng = np.random.default_rng(seed)
    truth = PAPER_PLANT.scaled(delay_add_s=DELAY_S)
    f = np.geomspace(5.0, 5000.0, 300)
    w = 2 * np.pi * f
    H = truth.freqresp(w)
    n = f.size
    cn = lambda: (rng.standard_normal(n) + 1j * rng.standard_normal(n)) / np.sqrt(2)  # noqa: E731
    sig_abs = ABS_NOISE * abs(truth.k)
    Hn = H * (1 + REL_NOISE * cn()) + sig_abs * cn()
    var = (REL_NOISE * np.abs(H)) ** 2 + sig_abs ** 2
    snr = np.abs(H) ** 2 / var
    coh = snr / (1 + snr)
    return f, Hn, coh, truth


def main() -> int:
    f, Hn, coh, truth = make()
    mag_db = 20 * np.log10(np.abs(Hn))
    ph = np.degrees(np.angle(Hn))  # wrapped to (-180, 180]
    lines = [
        "# fsmtune example FRF: the paper's FSM plant (docs/model.md#the-plant) with a 1 ms delay and noise",
        f"# truth: k = {truth.k:.6g}, wn_rad_s = {truth.wn_rad_s:.6g}, zeta = {truth.zeta:.6g}, "
        f"delay_s = {truth.delay_s:.6g}",
        f"# noise: {REL_NOISE * 100:g} % multiplicative complex + additive {ABS_NOISE:g}*|k|; "
        f"seed {SEED}; made by scripts/make_example_frf.py",
        "# units: input=V, output=urad",
        "freq_hz,mag_db,phase_deg,coherence",
    ]
    lines += [f"{a:.6f},{b:.5f},{c:.4f},{d:.5f}" for a, b, c, d in zip(f, mag_db, ph, coh)]
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text("\n".join(lines) + "\n")
    print(f"wrote {OUT.relative_to(ROOT)} ({f.size} points)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
