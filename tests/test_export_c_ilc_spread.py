"""The exported C spreads the ILC update (eq. 29) over the trial: same learned signal as ilc_update.

``fsm_ctrl.c`` computes the next trial's correction sample by sample as the errors arrive and
finishes at the trial end only the samples that need the trial's last error (those whose lead
and Q-filter window reach it, about 2m+2 of them). Which sample is computed when depends on N, the lead l and the Q half-width m, so the
configurations below cover the branches: windows that never wrap and windows that all wrap
(2m+2 >= N), outputs that wait for their old value to be applied (l > m + 1), lead 0, lead >= N
(taken modulo N), l + m close to N, no Q-filter, serial and parallel, the three forgetting modes.

* Open loop with a transparent law (a PID with zero gains, so the parallel command is exactly
  the applied learned value c_j[(t+1) mod N]; serial: kp = 1, the command is r + c - y): the C's
  commands over several trials against ilc_update run in double precision.
* The spreading itself, without timing: the learned signal in the C state changes in at most
  two samples per call, and in at most 2m+3 at the trial end, whatever N.
* In fsmtune's simulator loop with improved ADRC-ILC at short trials: C against Python.
"""
from __future__ import annotations

import ctypes
import math
import subprocess
from dataclasses import replace

import numpy as np
import pytest

from fsmtune.controllers.base import NUMPY, ParamSet
from fsmtune.controllers.ilc import ilc_update
from fsmtune.export import export_c
from fsmtune.export.cbuild import (WARN_FLAGS, CController, build_shared, compile_check, find_compiler,
                                   run_c_closed_loop)
from fsmtune.export.header import effective_params
from fsmtune.plant import PAPER_PLANT
from fsmtune import sim

pytestmark = pytest.mark.skipif(find_compiler() is None, reason="no C compiler ($CC, cc, gcc) to build the exported C")

FORGETS = ("paper", "const", "none")
#: (N, lead, Q half-width, arch); the forgetting mode cycles through FORGETS
CONFIGS = [
    (7, 1, 0, "parallel"), (7, 3, 1, "serial"), (7, 4, 1, "parallel"), (7, 6, 0, "parallel"),
    (7, 1, 3, "serial"), (7, 9, 2, "parallel"), (7, 2, 2, "parallel"),
    (12, 0, 3, "parallel"), (12, 1, 3, "serial"), (12, 4, 3, "parallel"), (12, 4, 0, "serial"),
    (12, 8, 3, "parallel"), (12, 2, 10, "parallel"), (12, 11, 1, "serial"),
    (100, 1, 5, "parallel"), (100, 2, 2, "serial"), (100, 4, 10, "parallel"), (100, 4, 0, "parallel"),
    (100, 88, 10, "serial"), (100, 3, 48, "parallel"),
]
CASES = {f"N{n}-l{l}-m{m}-{arch}-{FORGETS[i % 3]}": (n, l, m, arch, FORGETS[i % 3])
         for i, (n, l, m, arch) in enumerate(CONFIGS)}


def _transparent(n, lead, m, arch, forget):
    gains = {"kp": 1.0 if arch == "serial" else 0.0, "ki": 0.0, "kd": 0.0,
             "ilc_p": 0.3, "ilc_gamma": 2e-4, "ilc_lead": lead, "ilc_q_halfwidth": m,
             "ilc_trial_len": n, "ilc_forget_phi": 0.1}
    return ParamSet("pid", 1e-3, 1, math.inf, gains, {"ilc": True, "ilc_arch": arch, "ilc_forget": forget})


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    out = {}
    for cid, cfg in CASES.items():
        d = tmp_path_factory.mktemp(cid)
        ps = _transparent(*cfg)
        export_c(ps, d)
        out[cid] = (CController(build_shared(d)), ps, d)
    return out


def _expected(ps, n, trials, r, y):
    """The commands of the transparent law with eq. 29 as ilc_update computes it (double)."""
    eff = effective_params(ps)
    g = eff.law.derive(NUMPY, eff, dict(eff.gains))
    serial = eff.option("ilc_arch") == "serial"
    c, c1 = np.zeros(n), np.zeros(n)
    u = np.empty(n * trials)
    for j in range(1, trials + 1):
        e = np.empty(n)
        for t in range(n):
            k = (j - 1) * n + t
            ck = c[(t + 1) % n]
            u[k] = (r[k] + ck - y[k]) if serial else ck
            e[t] = r[k] - y[k]
        c = np.asarray(ilc_update(NUMPY, eff, g, c, c1, e, j), float)
    return u


def _signals(n, trials, seed):
    rng = np.random.default_rng(seed)
    k = np.arange(n * trials)
    r = np.sin(2 * np.pi * k / n) + 0.2 * rng.standard_normal(k.size)
    y = 0.5 * np.sin(2 * np.pi * (k - 2) / n) + 0.3 * rng.standard_normal(k.size)
    return r.astype(np.float32).astype(float), y.astype(np.float32).astype(float)


@pytest.mark.parametrize("cid", list(CASES))
def test_spread_update_learns_what_ilc_update_learns(built, cid):
    ctrl, ps, d = built[cid]
    n = CASES[cid][0]
    trials = 6 if n < 100 else 4
    r, y = _signals(n, trials, seed=n + 7 * CASES[cid][1])
    ctrl.reset()
    u_c = ctrl.run(r, y).astype(float)
    u_py = _expected(ps, n, trials, r, y)
    scale = float(np.max(np.abs(u_py[n:])))
    assert scale > 1e-2  # it learned something
    du = float(np.max(np.abs(u_c - u_py)))
    assert du <= 2e-6 * scale, f"{cid}: max|u_C - u_Python| = {du:.3g} (scale {scale:.3g})"
    assert compile_check(d, opt="-O0").strip() == ""


def test_reset_mid_trial_starts_trial_1_again(built):
    ctrl, ps, _ = built["N12-l4-m3-parallel-paper"]
    r, y = _signals(12, 5, seed=3)
    ctrl.reset()
    u_fresh = ctrl.run(r, y)
    ctrl.reset()
    ctrl.run(r[:29], y[:29])  # two trials and a part of the third: a half-done update
    ctrl.reset()
    assert np.array_equal(ctrl.run(r, y), u_fresh)


_PEEK_C = r"""
#include <stddef.h>
#include "fsm_ctrl.h"
size_t fsm_test_ilc_c_offset(void) { return offsetof(fsm_ctrl_t, ilc_c); }
"""


@pytest.mark.parametrize("cid", ["N100-l1-m5-parallel-none", "N100-l4-m10-parallel-const",
                                 "N100-l4-m0-parallel-none", "N12-l4-m3-parallel-paper"])
def test_the_trial_end_finishes_only_the_samples_that_need_its_error(built, cid):
    """White box: the learned signal is read from the state (its offset from a harness compiled
    here; CController's state buffer), call by call."""
    _, _, d = built[cid]
    n, _, m = CASES[cid][:3]
    (d / "peek.c").write_text(_PEEK_C)
    subprocess.run([find_compiler(), *WARN_FLAGS, "-O2", "-fPIC", "-shared", "fsm_ctrl.c", "fsm_harness.c",
                    "peek.c", "-o", "libpeek.so", "-lm"], cwd=d, check=True)
    ctrl = CController(d / "libpeek.so")
    ctrl.lib.fsm_test_ilc_c_offset.restype = ctypes.c_size_t
    off = int(ctrl.lib.fsm_test_ilc_c_offset())
    r, y = _signals(n, 3, seed=5)
    ctrl.reset()
    c_prev = np.frombuffer(ctrl._buf, np.float32, n, off).copy()
    changed = []
    for k in range(3 * n):
        ctrl.step(r[k], y[k])
        c = np.frombuffer(ctrl._buf, np.float32, n, off).copy()
        changed.append(int(np.count_nonzero(c != c_prev)))
        c_prev = c
    changed = np.array(changed).reshape(3, n)
    assert changed[:, :-1].max() <= 2, f"{cid}: a call inside the trial changed {changed[:, :-1].max()} samples"
    assert changed[:, -1].max() <= 2 * m + 3, f"{cid}: the trial end changed {changed[:, -1].max()} samples"
    assert changed.sum() > 2 * n  # and the learned signal did change, trial after trial


_HAND = dict(r=50.0, h=0.01, w0=20.0, b0=100.0, c=2.0, lambda1=7.0, mu1=0.5, q1=5.0, p1=7.0,
             gamma1=0.01, d_max=1.0)
_OPTS = {"eso_model": "none", "eso_disc": "euler", "adaptive": "bounded", "ilc": True}
#: id -> (N, lead, Q half-width, arch, forgetting[, Q cutoff Hz]); ILC gains small enough for a stable loop, and
#: large enough that the learned signal moves u by 3-5 % of max|u| (300x the tolerance)
LOOP_CASES = {
    "N7-l3-m3-parallel-const": (7, 3, 3, "parallel", "const"),
    "N12-l4-m1-serial-paper": (12, 4, 1, "serial", "paper"),
    "N12-l9-m2-parallel-none": (12, 9, 2, "parallel", "none"),
    "N100-l2-m10-parallel-paper": (100, 2, 10, "parallel", "paper"),
    # a windowed-sinc Q filter (the taps are all the C sees)
    "N200-l1-m27s45-parallel-none": (200, 1, 27, "parallel", "none", 45.0),
}


@pytest.mark.parametrize("cid", list(LOOP_CASES))
def test_c_matches_python_in_the_simulator_loop_at_short_trials(tmp_path, cid):
    n, lead, m, arch, forget, *fc = LOOP_CASES[cid]
    ps = ParamSet("improved-adrc-ilc", 1e-3, 1, math.inf,
                  {**_HAND, "ilc_p": 0.05, "ilc_gamma": 1e-5, "ilc_lead": lead, "ilc_q_halfwidth": m,
                   "ilc_forget_phi": 0.05, "ilc_trial_len": n, "ilc_q_cutoff_hz": (fc or [0.0])[0]},
                  {**_OPTS, "ilc_arch": arch, "ilc_forget": forget})
    sc = replace({s.name: s for s in sim.paper_table1()}["ccd-10hz"], ilc_trial_len=n, duration_s=2.0,
                 metric_start_s=1.0)  # the set's trial and the scenario's agree
    export_c(ps, tmp_path)
    ctrl = CController(build_shared(tmp_path))
    sd = sim.scenario_data(PAPER_PLANT, sc, seed=1)
    rp = sim.run_numpy(PAPER_PLANT, ps, sd)
    assert not rp.diverged
    rc = run_c_closed_loop(PAPER_PLANT, ctrl, sd)
    up, uc = rp.out[2], rc.out[2]
    scale = float(np.max(np.abs(up)))
    du = float(np.max(np.abs(up - uc)))
    assert du <= 1e-4 * scale, f"{cid}: max|du| = {du:.3g} > 1e-4 * max|u| = {1e-4 * scale:.3g}"
