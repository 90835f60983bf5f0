"""Time one ``fsm_ctrl_step`` of the exported C per controller kind (issue 6, "Must show").

    /work/venv/bin/python benchmarks/bench_c_step.py [--steps N] [--cc gcc] [--opt -O2]

For each kind a parameter set is exported, compiled with the SPEC.md warning flags and ``-O2``
together with a small C timing harness (written here), and run as a native program:

The controller runs in closed loop with the paper plant (exact ZOH matrices computed here, one
frame of camera delay, ``w = 50·sin(2π·10·t)`` µrad, small noise), so it computes on the
numbers it meets in service (an open-loop run of an ADRC with the plant-model ESO would run off
to NaN, whose arithmetic takes other times).

* ``mean ns``: wall time of ``--steps`` consecutive loop samples divided by their number, minus
  the same loop with the controller replaced by a constant (plant and signals only); it
  includes the ILC end-of-trial update, amortised over the trial;
* ``median ns`` / ``boundary ns``: per-call timing (``clock_gettime`` around each call, its own
  overhead subtracted) — the median of all calls, and the median of the calls at the end of an
  ILC trial (the one sample that also runs the trial update, O(N·Q) work);
* ``sizeof``: ``sizeof(fsm_ctrl_t)`` and ``sizeof(fsm_gains_t)`` in bytes.

Target (issue 6): under 200 ns per step for improved ADRC-ILC on this machine.
"""
from __future__ import annotations

import argparse
import math
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from fsmtune.controllers.base import ParamSet  # noqa: E402
from fsmtune.controllers.presets import PRESETS  # noqa: E402
from fsmtune.export import export_c  # noqa: E402
from fsmtune.export.cbuild import WARN_FLAGS, find_compiler  # noqa: E402

HAND = dict(w0=20.0, b0=100.0, c=2.0, lambda1=7.0, mu1=0.5, gamma1=0.01, d_max=1.0)

#: name -> (params (ParamSet, preset or path), ILC trial length or None)
SETS = {
    "adrc": (ParamSet("adrc", 1e-3, 1, math.inf, {}, {}), None),
    "improved-adrc (paper)": (PRESETS["paper:improved-adrc"], None),
    "improved-adrc (zoh, delay comp 2)": (ParamSet("improved-adrc", 1e-3, 2, 10.0, HAND,
                                                   {"eso_model": "none", "eso_disc": "zoh",
                                                    "eso_delay_comp": True}), None),
    "improved-adrc-ilc (tuned, tests/data, N=100)": (ROOT / "tests" / "data" / "export_ilc_tuned.json", 100),
    "improved-adrc-ilc (tuned, tests/data, N=200)": (ROOT / "tests" / "data" / "export_ilc_tuned.json", 200),
    "improved-adrc-ilc (hand set, Q m=2, N=100)": (ROOT / "tests" / "data" / "export_ilc_handset.json", None),
    "improved-adrc-ilc (hand set, Q m=2, N=200)": (ROOT / "tests" / "data" / "export_ilc_handset.json", 200),
    "pid": (ParamSet("pid", 1e-3, 1, 20.0, {"kd": 1e-4}, {}), None),
    "integrator": (ParamSet("integrator", 1e-3, 1, 10.0, {"g": 0.34, "g2": 0.05}, {}), None),
}

BENCH_C = r"""
#define _POSIX_C_SOURCE 199309L
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <time.h>
#include "fsm_ctrl.h"
#include "plant.h"

static fsm_ctrl_t st;
volatile float sink;

static double now_ns(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec * 1e9 + (double)ts.tv_nsec;
}

static int cmp(const void *a, const void *b)
{
    const double x = *(const double *)a, y = *(const double *)b;
    return (x > y) - (x < y);
}

/* closed loop with the plant; timing: 0 none, 1 per call around fsm_ctrl_step; ctl 0: u = 0 */
static double run(long n, int ctl, double *per, double overhead, double *bnd, long *nb)
{
    double x0 = 0.0, x1 = 0.0, y_prev = 0.0, t0, t1;
    unsigned int s = 12345u;
    long k;
    t0 = now_ns();
    for (k = 0; k < n; ++k) {
        const double w = 50.0 * sin(6.283185307179586 * 10.0 * (double)(k % 1000) * 1e-3);
        double y, xn0;
        float u = 0.0f;
        s = s * 1103515245u + 12345u;
        y = x0 + w + 0.1 * ((double)((s >> 8) % 2001u) / 1000.0 - 1.0);
        if (ctl) {
            if (per) {
                double a = now_ns();
                u = fsm_ctrl_step(&st, 0.0f, (float)y_prev);
                per[k] = now_ns() - a - overhead;
                if (FSM_ILC_TRIAL_LEN > 0 && (k % (FSM_ILC_TRIAL_LEN > 0 ? FSM_ILC_TRIAL_LEN : 1))
                                                 == FSM_ILC_TRIAL_LEN - 1) {
                    bnd[(*nb)++] = per[k];
                }
            } else {
                u = fsm_ctrl_step(&st, 0.0f, (float)y_prev);
            }
        }
        sink = u;
        y_prev = y;
        xn0 = AD00 * x0 + AD01 * x1 + BD0 * (double)u;
        x1 = AD10 * x0 + AD11 * x1 + BD1 * (double)u;
        x0 = xn0;
    }
    t1 = now_ns();
    return (t1 - t0) / (double)n;
}

int main(int argc, char **argv)
{
    long steps = argc > 1 ? atol(argv[1]) : 2000000L;
    long calls = 400000L, i, nb = 0;
    double *per = malloc((size_t)calls * sizeof(double)), *bnd = malloc((size_t)calls * sizeof(double));
    double base, full, overhead;
    fsm_ctrl_init(&st, &FSM_GAINS);
    run(100000L, 1, NULL, 0.0, NULL, &nb); /* warm up */
    base = run(steps, 0, NULL, 0.0, NULL, &nb);
    fsm_ctrl_reset(&st);
    full = run(steps, 1, NULL, 0.0, NULL, &nb);
    for (i = 0; i < calls; ++i) { double a = now_ns(); per[i] = now_ns() - a; }
    qsort(per, (size_t)calls, sizeof(double), cmp);
    overhead = per[calls / 2];
    fsm_ctrl_reset(&st);
    nb = 0;
    run(calls, 1, per, overhead, bnd, &nb);
    qsort(per, (size_t)calls, sizeof(double), cmp);
    if (nb) qsort(bnd, (size_t)nb, sizeof(double), cmp);
    printf("%zu %zu %.2f %.2f %.2f %d\n", sizeof(fsm_ctrl_t), sizeof(fsm_gains_t), full - base,
           per[calls / 2], nb ? bnd[nb / 2] : 0.0, isfinite(st.g->ts) && isfinite((double)sink));
    free(per);
    free(bnd);
    return 0;
}
"""


def _plant_header():
    """Exact ZOH of the paper plant (CONTROL.md: k = 1.59, wn = 3768 rad/s, zeta = 0.8), 1 ms."""
    import numpy as np
    from scipy.linalg import expm

    k, wn, zeta, ts = 1.59, 3768.0, 0.8, 1e-3
    M = np.zeros((3, 3))
    M[0, 1] = 1.0
    M[1, :] = [-wn ** 2, -2 * zeta * wn, k * wn ** 2]
    E = expm(M * ts)
    return "".join(f"#define {n} ({float(v)!r})\n" for n, v in
                   [("AD00", E[0, 0]), ("AD01", E[0, 1]), ("AD10", E[1, 0]), ("AD11", E[1, 1]),
                    ("BD0", E[0, 2]), ("BD1", E[1, 2])])


def bench(params, trial, cc, opt, steps, workdir):
    export_c(params, workdir, ilc_trial_len=trial)
    (workdir / "bench.c").write_text(BENCH_C)
    (workdir / "plant.h").write_text(_plant_header())
    # the controller under the SPEC.md flags; the harness (POSIX clock, printf) with plain -std=c99
    subprocess.run([cc, *WARN_FLAGS, opt, "-c", "fsm_ctrl.c", "-o", "fsm_ctrl.o"], cwd=workdir, check=True)
    subprocess.run([cc, "-std=c99", opt, "bench.c", "fsm_ctrl.o", "-o", "bench", "-lm"], cwd=workdir, check=True)
    out = subprocess.run([str(workdir / "bench"), str(steps)], capture_output=True, text=True, check=True).stdout
    st, gs, mean, med, bnd, finite = out.split()
    if finite != "1":
        raise RuntimeError(f"{params}: the closed loop left the finite range; not a benchmark set")
    return int(st), int(gs), float(mean), float(med), float(bnd)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=2_000_000)
    ap.add_argument("--cc", default=None)
    ap.add_argument("--opt", default="-O2")
    a = ap.parse_args(argv)
    cc = a.cc or find_compiler()
    if cc is None:
        print("no C compiler found", file=sys.stderr)
        return 2
    ver = subprocess.run([cc, "--version"], capture_output=True, text=True).stdout.splitlines()[0]
    print(f"compiler: {ver}; flags: {' '.join(WARN_FLAGS)} {a.opt}; {a.steps} steps\n")
    print(f"| set | sizeof(fsm_ctrl_t) B | sizeof(fsm_gains_t) B | mean ns/step | median ns | trial-end ns |")
    print("| --- | ---: | ---: | ---: | ---: | ---: |")
    for name, (params, trial) in SETS.items():
        with tempfile.TemporaryDirectory() as d:
            st, gs, mean, med, bnd = bench(params, trial, cc, a.opt, a.steps, Path(d))
        print(f"| {name} | {st} | {gs} | {mean:.1f} | {med:.1f} | {bnd:.0f} |" if bnd
              else f"| {name} | {st} | {gs} | {mean:.1f} | {med:.1f} | - |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
