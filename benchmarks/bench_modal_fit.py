#!/usr/bin/env python3
"""Modal fit of the real CubeSpec channel against scikit-rf's vector fitting.

For the whole measured band and for the band up to 1.1 kHz: fsmtune's modal fit
(``fit_plant(n_modes="auto")``) beside ``skrf.vectorFitting.VectorFitting`` with as many
complex pole pairs as the modal fit has modes, on the same points, the delay of the modal fit
removed first (vector fitting has no delay). Columns: modes (pole pairs), rms magnitude error
(dB), rms phase error (deg), rms complex log error, wall time (s).

scikit-rf is an optional extra (``pip install scikit-rf`` or ``pip install .[bench]``); without
it only fsmtune's rows are printed. Usage: ``python benchmarks/bench_modal_fit.py``.

``--perturb N`` fits N copies of the channel whose response is multiplied by
``1 + eps·n`` (``n`` standard normal, seeds 1..N; ``--eps``, default 1e-9; ``--first-seed``)
and prints the spread of the whole-band result: the order scan's many short refinements make
the chosen order and error depend on rounding, so one fit of the bundled file is one draw
(docs/model.md#plant-identification).
"""
from __future__ import annotations

import argparse
import dataclasses
import math
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from fsmtune.data.frf import example_frf_path, read_frf  # noqa: E402
from fsmtune.identify.plant_fit import fit_plant  # noqa: E402


def errors(H, G):
    r = np.log(H / G)
    r = r.real + 1j * np.angle(np.exp(1j * r.imag))
    return (float(np.sqrt(np.mean((20 / math.log(10) * r.real) ** 2))),
            float(np.degrees(np.sqrt(np.mean(r.imag ** 2)))), float(np.sqrt(np.mean(np.abs(r) ** 2))))


def vector_fit(frf, n_pairs, tau):
    import skrf
    from skrf.vectorFitting import VectorFitting

    f = frf.f_hz
    Hc = frf.H * np.exp(1j * frf.w_rad_s * tau)
    nw = skrf.Network(frequency=skrf.Frequency.from_f(f, unit="hz"), s=Hc.reshape(-1, 1, 1))
    t = time.perf_counter()
    vf = VectorFitting(nw)
    vf.vector_fit(n_poles_real=0, n_poles_cmplx=n_pairs)
    G = vf.get_model_response(0, 0, freqs=f) * np.exp(-1j * frf.w_rad_s * tau)
    return time.perf_counter() - t, G


def perturbed(frf_all, n, eps=1e-9, first=1):
    """Whole-band fits of ``n`` perturbations ``1 + eps·n`` of the channel (seeds from
    ``first``)."""
    fit_plant(frf_all, n_modes=1)  # imports out of the timing
    rows = []
    for seed in range(first, first + n):
        rng = np.random.default_rng(seed)
        noise = 1 + eps * rng.standard_normal(frf_all.n)
        frf = dataclasses.replace(frf_all, H=frf_all.H * noise)
        t = time.perf_counter()
        fit = fit_plant(frf, n_modes="auto")
        dt = time.perf_counter() - t
        rows.append((len(fit.plant.all_modes), fit.metrics["rms_log_error"], dt))
        print(f"seed {seed:>3}: {rows[-1][0]:>2} modes, log rms {rows[-1][1]:.4f}, {dt:.2f} s")
    lg = np.array([r[1] for r in rows])
    print(f"log rms: median {np.median(lg):.4f}, min {lg.min():.4f}, max {lg.max():.4f}; "
          f"<= 0.15 in {int(np.sum(lg <= 0.15))}/{n}; modes {min(r[0] for r in rows)}.."
          f"{max(r[0] for r in rows)}; median time {np.median([r[2] for r in rows]):.2f} s")


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--perturb", type=int, default=0, metavar="N",
                    help="spread of the whole-band fit over N rounding-level perturbations")
    ap.add_argument("--eps", type=float, default=1e-9, help="relative size of the perturbation")
    ap.add_argument("--first-seed", type=int, default=1, help="seed of the first copy")
    args = ap.parse_args()
    frf_all = read_frf(example_frf_path("cubespec"))
    if args.perturb > 0:
        perturbed(frf_all, args.perturb, args.eps, args.first_seed)
        return
    try:
        import skrf  # noqa: F401
        have_skrf = True
    except ImportError:
        have_skrf = False
        print("scikit-rf is not installed (pip install scikit-rf): fsmtune rows only")
    print(f"{'band':<14}{'method':<22}{'modes':>6}{'dB rms':>9}{'deg rms':>9}{'log rms':>9}{'time s':>9}")
    for label, fmax in (("whole band", None), ("<= 1.1 kHz", 1100.0)):
        frf = frf_all.band(None, fmax)
        fit_plant(frf, n_modes=1)  # imports out of the timing
        t = time.perf_counter()
        fit = fit_plant(frf, n_modes="auto")
        dt = time.perf_counter() - t
        n = len(fit.plant.all_modes)
        db, deg, lg = errors(frf.H, fit.freqresp(frf.w_rad_s))
        print(f"{label:<14}{'fsmtune modal':<22}{n:>6}{db:>9.2f}{deg:>9.1f}{lg:>9.3f}{dt:>9.2f}")
        if have_skrf:
            try:
                dt, G = vector_fit(frf, n, fit.plant.delay_s)
                db, deg, lg = errors(frf.H, G)
                print(f"{label:<14}{'skrf VectorFitting':<22}{n:>6}{db:>9.2f}{deg:>9.1f}{lg:>9.3f}{dt:>9.2f}")
            except Exception as exc:  # a failed comparison is a row, not a crash
                print(f"{label:<14}{'skrf VectorFitting':<22}{n:>6}  failed: {exc}")


if __name__ == "__main__":
    main()
