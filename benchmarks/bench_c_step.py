"""Time one ``fsm_ctrl_step`` of the exported C per controller kind (issues 6 and 15).

    /work/venv/bin/python benchmarks/bench_c_step.py [--steps N] [--trials T] [--cc gcc] [--opt -O2]
                                                    [--c-src DIR] [--only TEXT]

For each kind a parameter set is exported, compiled with the warning flags of docs/formats.md#firmware-c and ``-O2``
together with a small C timing harness (written here), and run as a native program.
``--c-src DIR`` times another ``fsm_ctrl.c``/``fsm_ctrl.h`` (e.g. an older revision, checked
out into DIR) with the same generated header, for before/after tables.

The controller runs in closed loop with the paper plant (exact ZOH matrices computed here, one
frame of camera delay, ``w = 50·sin(2π·10·t)`` µrad, small noise), so it computes on the
numbers it meets in service (an open-loop run of an ADRC with the plant-model ESO would run off
to NaN, whose arithmetic takes other times).

* ``mean ns``: wall time of ``--steps`` consecutive loop samples divided by their number, minus
  the same loop with the controller replaced by a constant (plant and signals only); it
  includes the ILC update, amortised over the trial;
* per-call timing (``clock_gettime`` around each call, its own overhead subtracted) over
  ``--trials`` ILC trials (at least 4e5 calls): ``median ns`` of all calls; of the calls that
  end a trial (which finish the ILC update) the median, the 99th percentile and the largest;
  ``end/median``, the ratio of the two medians; and the slowest trial position: the largest
  over the positions ``t`` in the trial of the median over the trials of the call at ``t``.
  The largest single call includes whatever the OS did meanwhile (interrupts, preemption on a
  shared machine: up to milliseconds), so it is an upper bound, not the controller's cost;
* ``sizeof``: ``sizeof(fsm_ctrl_t)`` and ``sizeof(fsm_gains_t)`` in bytes.

Targets: under 200 ns per step for improved ADRC-ILC on this machine; the trial-end
call within 3x the median call at every trial length.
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

DATA = ROOT / "tests" / "data"
HAND = dict(w0=20.0, b0=100.0, c=2.0, lambda1=7.0, mu1=0.5, gamma1=0.01, d_max=1.0)

#: name -> (params (ParamSet, preset or path), ILC trial length or None)
SETS = {
    "adrc": (ParamSet("adrc", 1e-3, 1, math.inf, {}, {}), None),
    "improved-adrc (paper)": (PRESETS["paper:improved-adrc"], None),
    "improved-adrc (zoh, delay comp 2)": (ParamSet("improved-adrc", 1e-3, 2, 10.0, HAND,
                                                   {"eso_model": "none", "eso_disc": "zoh",
                                                    "eso_delay_comp": True}), None),
    "improved-adrc-ilc (tuned, tests/data, Q m=5, N=100)": (DATA / "export_ilc_tuned.json", 100),
    "improved-adrc-ilc (tuned, tests/data, Q m=5, N=200)": (DATA / "export_ilc_tuned.json", 200),
    "improved-adrc-ilc (tuned, tests/data, Q m=5, N=1000)": (DATA / "export_ilc_tuned.json", 1000),
    "improved-adrc-ilc (hand set, Q m=2, N=100)": (DATA / "export_ilc_handset.json", None),
    "improved-adrc-ilc (hand set, Q m=2, N=200)": (DATA / "export_ilc_handset.json", 200),
    "improved-adrc-ilc (hand set, Q m=2, N=1000)": (DATA / "export_ilc_handset.json", 1000),
    "pid": (ParamSet("pid", 1e-3, 1, 20.0, {"kd": 1e-4}, {}), None),
    "integrator": (ParamSet("integrator", 1e-3, 1, 10.0, {"g": 0.34, "g2": 0.05}, {}), None),
}

BENCH_C = r"""
#define _POSIX_C_SOURCE 199309L
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>
#include "fsm_ctrl.h"
#include "plant.h"

#define NTRIAL (FSM_ILC_TRIAL_LEN > 0 ? FSM_ILC_TRIAL_LEN : 1)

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

static double median(double *v, long n)
{
    qsort(v, (size_t)n, sizeof(double), cmp);
    return v[n / 2];
}

/* closed loop with the plant; per != NULL: time each call (minus overhead); ctl 0: u = 0 */
static double run(long n, int ctl, double *per, double overhead)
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

/* prints: sizeof state, sizeof gains, mean ns, median ns, and with ILC the trial-end median,
 * 99th percentile and max, the slowest trial position's median and that position; then finite flag */
int main(int argc, char **argv)
{
    long steps = argc > 1 ? atol(argv[1]) : 2000000L;
    long trials = argc > 2 ? atol(argv[2]) : 4000L;
    long calls = trials * NTRIAL, i, p;
    double *per, *tmp;
    double base, full, overhead, med, end_med = 0.0, end_p99 = 0.0, end_max = 0.0, pos_med = 0.0;
    long pos = -1;
    if (calls < 400000L) {
        calls = 400000L - 400000L % NTRIAL; /* whole trials, at least 4e5 calls */
    }
    trials = calls / NTRIAL;
    per = malloc((size_t)calls * sizeof(double));
    tmp = malloc((size_t)calls * sizeof(double));
    fsm_ctrl_init(&st, &FSM_GAINS);
    run(100000L, 1, NULL, 0.0); /* warm up */
    base = run(steps, 0, NULL, 0.0);
    fsm_ctrl_reset(&st);
    full = run(steps, 1, NULL, 0.0);
    for (i = 0; i < calls; ++i) { double a = now_ns(); tmp[i] = now_ns() - a; }
    overhead = median(tmp, calls);
    memset(per, 0, (size_t)calls * sizeof(double)); /* no page faults while timing */
    fsm_ctrl_reset(&st); /* trial 1 starts at call 0 */
    run(calls, 1, per, overhead);
    memcpy(tmp, per, (size_t)calls * sizeof(double));
    med = median(tmp, calls);
    if (FSM_ILC_TRIAL_LEN > 0) {
        for (p = 0; p < NTRIAL; ++p) { /* per trial position: the median over the trials */
            double m;
            for (i = 0; i < trials; ++i) {
                tmp[i] = per[i * NTRIAL + p];
            }
            m = median(tmp, trials);
            if (p == NTRIAL - 1) {
                end_med = m;
                end_p99 = tmp[(trials - 1) * 99 / 100];
                end_max = tmp[trials - 1];
            }
            if (pos < 0 || m > pos_med) {
                pos_med = m;
                pos = p;
            }
        }
    }
    printf("%zu %zu %.2f %.2f %.2f %.2f %.2f %.2f %ld %d\n", sizeof(fsm_ctrl_t), sizeof(fsm_gains_t),
           full - base, med, end_med, end_p99, end_max, pos_med, pos,
           isfinite(st.g->ts) && isfinite((double)sink));
    free(per);
    free(tmp);
    return 0;
}
"""


def _plant_header():
    """Exact ZOH of the paper plant (docs/model.md#the-plant: k = 1.59, wn = 3768 rad/s, zeta = 0.8), 1 ms."""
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


def bench(params, trial, cc, opt, steps, trials, workdir, c_src=None):
    export_c(params, workdir, ilc_trial_len=trial)
    if c_src is not None:  # another fsm_ctrl.c/.h (e.g. an older revision) with the same header
        for name in ("fsm_ctrl.c", "fsm_ctrl.h"):
            (workdir / name).write_text((Path(c_src) / name).read_text())
    (workdir / "bench.c").write_text(BENCH_C)
    (workdir / "plant.h").write_text(_plant_header())
    # the controller under the firmware's warning flags; the harness (POSIX clock, printf) with plain -std=c99
    subprocess.run([cc, *WARN_FLAGS, opt, "-c", "fsm_ctrl.c", "-o", "fsm_ctrl.o"], cwd=workdir, check=True)
    subprocess.run([cc, "-std=c99", opt, "bench.c", "fsm_ctrl.o", "-o", "bench", "-lm"], cwd=workdir, check=True)
    out = subprocess.run([str(workdir / "bench"), str(steps), str(trials)], capture_output=True, text=True,
                         check=True).stdout.split()
    if out[-1] != "1":
        raise RuntimeError(f"{params}: the closed loop left the finite range; not a benchmark set")
    st, gs = int(out[0]), int(out[1])
    mean, med, end_med, end_p99, end_max, pos_med = map(float, out[2:8])
    return st, gs, mean, med, end_med, end_p99, end_max, pos_med, int(out[8])


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=2_000_000)
    ap.add_argument("--trials", type=int, default=4000,
                    help="ILC trials timed per call (at least 4e5 calls in all)")
    ap.add_argument("--cc", default=None)
    ap.add_argument("--opt", default="-O2")
    ap.add_argument("--c-src", default=None, metavar="DIR",
                    help="time DIR/fsm_ctrl.c and DIR/fsm_ctrl.h instead of the shipped ones")
    ap.add_argument("--only", default=None, metavar="TEXT", help="only the sets whose name contains TEXT")
    a = ap.parse_args(argv)
    cc = a.cc or find_compiler()
    if cc is None:
        print("no C compiler found", file=sys.stderr)
        return 2
    ver = subprocess.run([cc, "--version"], capture_output=True, text=True).stdout.splitlines()[0]
    print(f"compiler: {ver}; flags: {' '.join(WARN_FLAGS)} {a.opt}; {a.steps} steps"
          + (f"; C from {a.c_src}" if a.c_src else "") + "\n")
    print("| set | sizeof(fsm_ctrl_t) B | sizeof(fsm_gains_t) B | mean ns/step | median ns "
          "| trial-end median ns | trial-end p99 ns | trial-end max ns | end/median "
          "| slowest position: median ns (t) |")
    print("| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |")
    for name, (params, trial) in SETS.items():
        if a.only and a.only not in name:
            continue
        with tempfile.TemporaryDirectory() as d:
            st, gs, mean, med, end_med, end_p99, end_max, pos_med, pos = bench(params, trial, cc, a.opt, a.steps,
                                                                     a.trials, Path(d), a.c_src)
        row = f"| {name} | {st} | {gs} | {mean:.1f} | {med:.1f} | "
        if pos >= 0:
            row += (f"{end_med:.0f} | {end_p99:.0f} | {end_max:.0f} | {end_med / med:.1f} "
                    f"| {pos_med:.0f} ({pos}) |")
        else:
            row += "- | - | - | - | - |"
        print(row, flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
