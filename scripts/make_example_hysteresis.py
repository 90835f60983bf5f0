#!/usr/bin/env python
"""Make the bundled example hysteresis log ``fsmtune/data/examples/hysteresis_loop.csv``.

A piezo tip/tilt actuator is simulated with the rate-independent Bouc–Wen model of docs/model.md#bouc-wen
(known parameters below, written into the file's comment header), driven by a 5 Hz sine in three
amplitude blocks (10, 20, 30 V; 4 cycles each, the amplitude ramping over one cycle between
blocks), sampled at 5 kHz, with Gaussian sensor noise of 0.3 % of the output peak-to-peak
(seed 20261214). The output is in µrad. ``fsmtune hysteresis`` on this file must find widths
close to the noise-free ones printed by this script, and recover the parameters.

Usage::

    python scripts/make_example_hysteresis.py [--out PATH]
"""
from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from fsmtune.identify.hysteresis_models import BoucWen

#: the known truth (docs/model.md#bouc-wen form; output µrad, input V)
TRUTH = BoucWen(d_p=2.0, alpha=0.4, beta=0.03, gamma=0.015, n=1.0, substeps=8)
FREQ_HZ = 5.0
FS_HZ = 5000.0
AMPLITUDES_V = (10.0, 20.0, 30.0)
CYCLES = 4
NOISE_FRACTION = 0.003
SEED = 20261214


def excitation(amplitudes=AMPLITUDES_V, freq_hz=FREQ_HZ, fs_hz=FS_HZ, cycles=CYCLES):
    """``t, u``: ``u = −A(t)·cos(2π f t)``, ``A`` constant over ``cycles`` cycles per block and
    ramping linearly over one cycle between blocks (so the input is continuous)."""
    per = cycles + 1
    n_cyc = per * len(amplitudes) - 1
    t = np.arange(int(round(n_cyc * fs_hz / freq_hz))) / fs_hz
    c = t * freq_hz                      # time in cycles
    k = np.minimum((c // per).astype(int), len(amplitudes) - 1)
    a = np.asarray(amplitudes)[k]
    ramp = (c - k * per) >= cycles        # the transition cycle after each block
    nxt = np.asarray(amplitudes)[np.minimum(k + 1, len(amplitudes) - 1)]
    frac = c - k * per - cycles
    a = np.where(ramp, a + (nxt - a) * frac, a)
    return t, -a * np.cos(2 * np.pi * freq_hz * t)


def make(seed=SEED):
    t, u = excitation()
    v = TRUTH.simulate(u)
    rng = np.random.default_rng(seed)
    y = v + NOISE_FRACTION * np.ptp(v) * rng.standard_normal(t.size)
    return t, u, y, v


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(Path(__file__).resolve().parents[1]
                                         / "fsmtune/data/examples/hysteresis_loop.csv"))
    args = ap.parse_args(argv)
    t, u, y, v = make()
    p = TRUTH
    head = [
        "# fsmtune example hysteresis log (synthetic), made by scripts/make_example_hysteresis.py",
        f"# Bouc-Wen truth: d_p={p.d_p} urad/V alpha={p.alpha} beta={p.beta} gamma={p.gamma} "
        f"n={p.n}; {FREQ_HZ:g} Hz sine, amplitudes {AMPLITUDES_V} V x {CYCLES} cycles, "
        f"fs {FS_HZ:g} Hz, noise {NOISE_FRACTION:.1%} of output p-p, seed {SEED}",
        "time_s,input (V),output (urad)",
    ]
    body = [f"{a:.6f},{b:.6f},{c:.6f}" for a, b, c in zip(t, u, y)]
    Path(args.out).write_text("\n".join(head + body) + "\n")
    print(f"wrote {args.out}: {t.size} samples")


if __name__ == "__main__":
    main()
