"""The exported C against the Python laws (docs/formats.md#firmware-c).

For every kind and the options the laws support, the set is exported, compiled with the system
compiler under the warning flags of docs/formats.md#firmware-c into a shared library, and driven through ctypes

* in fsmtune's own sampled loop (``run_numpy`` with the C as the controller, the ILC inside the
  C): the per-sample command must stay within float tolerance of the Python (double) run over
  the whole 4 s, and the scenario RMSE within 1 %;
* open loop against the Python law evaluated in float32 (the same operations on the same
  float32 constants): agreement to a few float ulps shows the C mirrors the law's order of
  operations, so the closed-loop difference is float rounding amplified by the loop, not a
  different algorithm.
"""
from __future__ import annotations

import math
import os
from dataclasses import replace

import numpy as np
import pytest

from fsmtune.controllers.base import NUMPY, NumpyOps, ParamSet
from fsmtune.controllers.ilc import ilc_arch, ilc_enabled, ilc_update
from fsmtune.controllers.presets import PRESETS
from fsmtune.export import export_c
from fsmtune.export.cbuild import CController, build_shared, compile_check, find_compiler, run_c_closed_loop
from fsmtune.export.header import effective_params
from fsmtune.plant import PAPER_PLANT
from fsmtune import sim as loop
from fsmtune.sim.scenarios import Scenario, Sine, paper_table1

CC = find_compiler()
pytestmark = pytest.mark.skipif(CC is None, reason="no C compiler on this machine ($CC, cc, gcc): "
                                "the exported C cannot be built and compared")

INF = math.inf
#: Closed-loop float tolerance on max|u_C - u_Python| relative to max|u| over the run. Float32
#: has a relative precision of 6e-8; the ADRC laws with the plant model cancel terms of ~1e9
#: (a0·z1 with a0 = 1.42e7) to form a command of ~1e8·u, and the loop (the integrator's type-2
#: loop most) carries the rounding on: measured 2e-7 .. 3e-5 (benchmarks/c_vs_python.py).
TOL = 1e-4
_HAND = dict(r=50.0, h=0.01, w0=20.0, b0=100.0, c=2.0, lambda1=7.0, mu1=0.5, q1=5.0, p1=7.0,
             gamma1=0.01, d_max=1.0)
_LIN = dict(eso_model="none", eso_disc="euler", adaptive="bounded")


def _sc(name="ccd-10hz", **kw):
    sc = {s.name: s for s in paper_table1()}[name]
    return replace(sc, **kw) if kw else sc


_TRACK = Scenario(name="track-2hz", topology="tracking", reference=(Sine(1.0, 2.0),),
                  duration_s=4.0, metric_start_s=3.0, delay_frames=0, noise_rms=0.001, seed=3)

#: id -> (ParamSet, scenario, tolerance on max|du| relative to max|u| in closed loop)
CASES = {
    "adrc": (ParamSet("adrc", 1e-3, 1, INF, {}, {}), _sc(), TOL),
    "improved-adrc": (PRESETS["paper:improved-adrc"], _sc(), TOL),
    "improved-adrc-eq20": (PRESETS["paper:improved-adrc"].with_options(adaptive="eq20")
                           .with_gains(gamma1=50.0), _sc("ccd-5hz"), TOL),
    "improved-adrc-linear-zoh": (ParamSet("improved-adrc", 1e-3, 1, INF, _HAND,
                                          {**_LIN, "eso_disc": "zoh"}), _sc(), TOL),
    "improved-adrc-zoh-delaycomp": (ParamSet("improved-adrc", 1e-3, 2, INF, _HAND,
                                             {**_LIN, "eso_disc": "zoh", "eso_delay_comp": True}),
                                    _sc(delay_frames=2), TOL),
    "improved-adrc-current-tracking": (ParamSet("improved-adrc", 1e-3, 0, 5.0,
                                                {**_HAND, "r": 200.0, "h": 0.002},
                                                {**_LIN, "eso_disc": "zoh"}), _TRACK, TOL),
    "improved-adrc-ilc-parallel-q": (ParamSet("improved-adrc-ilc", 1e-3, 1, INF,
                                              {**_HAND, "ilc_p": 0.1, "ilc_gamma": 0.0, "ilc_lead": 2,
                                               "ilc_q_halfwidth": 2},
                                              {**_LIN, "ilc": True, "ilc_arch": "parallel",
                                               "ilc_forget": "none"}), _sc(), TOL),
    "improved-adrc-ilc-paper-forget": (ParamSet("improved-adrc-ilc", 1e-3, 1, INF,
                                                {**_HAND, "ilc_p": 0.05, "ilc_gamma": 1e-4, "ilc_q_halfwidth": 3},
                                                {**_LIN, "ilc": True, "ilc_arch": "parallel",
                                                 "ilc_forget": "paper"}), _sc(), TOL),
    "improved-adrc-ilc-serial-const": (ParamSet("improved-adrc-ilc", 1e-3, 1, INF,
                                                {**_HAND, "ilc_p": 0.05,
                                                 "ilc_gamma": 0.0, "ilc_lead": 3,
                                                 "ilc_forget_phi": 0.01},
                                                {**_LIN, "ilc": True, "ilc_arch": "serial",
                                                 "ilc_forget": "const"}), _sc(), TOL),
    "pid": (ParamSet("pid", 1e-3, 1, 20.0, {"kd": 1e-4}, {}), _sc(), TOL),
    "pid-ilc-serial": (ParamSet("pid", 1e-3, 1, 20.0, {"ilc_p": 0.3, "ilc_gamma": 0.0},
                                {"ilc": True, "ilc_arch": "serial", "ilc_forget": "none"}), _sc(), TOL),
    "integrator": (ParamSet("integrator", 1e-3, 1, 3.0, {"g": 0.34, "g2": 0.05}, {}), _sc(), TOL),
    "integrator-ilc-serial": (ParamSet("integrator", 1e-3, 1, INF,
                                       {"g": 0.34, "g2": 0.05, "ilc_p": 0.3, "ilc_gamma": 0.0},
                                       {"ilc": True, "ilc_arch": "serial", "ilc_forget": "none"}),
                              _sc(), TOL),
}


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    """Export and build every case once: id -> (CController, ParamSet, ScenarioData, c_dir)."""
    out = {}
    for cid, (ps, sc, _) in CASES.items():
        d = tmp_path_factory.mktemp(cid)
        export_c(ps, d, ilc_trial_len=sc.trial_len if ilc_enabled(effective_params(ps)) else None)
        lib = build_shared(d)
        out[cid] = (CController(lib), ps, loop.scenario_data(PAPER_PLANT, sc, seed=1), d)
    return out


@pytest.fixture(scope="module")
def python_runs(built):
    return {cid: loop.run_numpy(PAPER_PLANT, ps, sd) for cid, (_, ps, sd, _) in built.items()}


def _rmse(sd, e):
    return float(np.sqrt(np.mean(e[sd.mask] ** 2)))


@pytest.mark.parametrize("cid", list(CASES))
def test_compiles_warning_free_at_O0_and_O2(built, cid):
    d = built[cid][3]
    for opt in ("-O0", "-O2"):
        assert compile_check(d, opt=opt).strip() == ""


@pytest.mark.parametrize("cid", list(CASES))
def test_c_matches_python_in_the_simulator_loop(built, python_runs, cid):
    ctrl, ps, sd, _ = built[cid]
    tol = CASES[cid][2]
    rp = python_runs[cid]
    assert not rp.diverged, f"{cid}: the Python reference run diverged; pick a stable case"
    rc = run_c_closed_loop(PAPER_PLANT, ctrl, sd)
    assert not rc.diverged
    up, uc = rp.out[2], rc.out[2]
    scale = float(np.max(np.abs(up)))
    assert scale > 0
    du = float(np.max(np.abs(up - uc)))
    assert du <= tol * scale, f"{cid}: max|du| = {du:.3g} > {tol:g} * max|u| = {tol * scale:.3g}"
    r_py, r_c = _rmse(sd, rp.out[0]), _rmse(sd, rc.out[0])
    assert abs(r_c - r_py) <= 0.01 * r_py, f"{cid}: RMSE C {r_c:.6g} vs Python {r_py:.6g}"


class _F32Ops(NumpyOps):
    """NUMPY whose circshift keeps the dtype (NUMPY's converts to float64)."""

    @staticmethod
    def circshift(v, k):
        return np.roll(np.asarray(v), -int(k))


F32 = _F32Ops()


def _python_f32_replay(ps, trial_len, r, y):
    """The Python law run on float32 numbers (constants rounded as the header rounds them),
    with the ILC handled as the C handles it (counter modulo the trial, update at its end)."""
    eff = effective_params(ps)
    law = eff.law
    g = law.derive(NUMPY, eff, dict(eff.gains))
    g32 = {k: np.float32(v) if isinstance(v, (int, float, np.floating)) and not isinstance(v, bool) else v
           for k, v in g.items()}
    x = [np.float32(v) for v in law.init_state(eff)]
    ilc = ilc_enabled(eff)
    arch = ilc_arch(eff) if ilc else None
    N = trial_len
    c = np.zeros(N, np.float32) if ilc else None
    e = np.zeros(N, np.float32) if ilc else None
    j = 1
    u = np.empty(len(r), np.float32)
    r = np.asarray(r, np.float32)
    y = np.asarray(y, np.float32)
    for k in range(len(r)):
        if ilc:
            t = k % N
            ck = c[(t + 1) % N]
            rr, uff = (r[k] + ck, np.float32(0.0)) if arch == "serial" else (r[k], ck)
        else:
            rr, uff = r[k], np.float32(0.0)
        # python-float limits and Ts act as float32 here (NumPy 2 scalar promotion)
        x, uk = law.step(NUMPY, eff, g32, x, rr, y[k], uff)
        x = [np.float32(v) for v in x]
        u[k] = uk
        if ilc:
            e[t] = r[k] - y[k]
            if t == N - 1:
                c = np.asarray(ilc_update(F32, eff, g32, c, np.zeros(N, np.float32), e, j), np.float32)
                j += 1
    return u


@pytest.mark.parametrize("cid", list(CASES))
def test_c_mirrors_the_law_operation_for_operation(built, python_runs, cid):
    """Open loop on the Python run's own inputs: C against the float32 evaluation of the law."""
    ctrl, ps, sd, _ = built[cid]
    rp = python_runs[cid]
    n = 1500 if not os.environ.get("FSMTUNE_FULL") else sd.n
    r_seen = sd.data[0, :n]
    y_seen = rp.out[3, :n]
    eff = effective_params(ps)
    N = sd.scenario.trial_len if ilc_enabled(eff) else 0
    ctrl.reset()
    u_c = ctrl.run(r_seen, y_seen)
    u_32 = _python_f32_replay(ps, N, r_seen, y_seen)
    scale = float(np.max(np.abs(u_32)))
    du = float(np.max(np.abs(u_c.astype(float) - u_32.astype(float))))
    assert du <= 1e-5 * scale, f"{cid}: C vs float32 Python {du:.3g} (scale {scale:.3g})"


def test_reset_restarts_the_controller_and_its_ilc(built):
    ctrl, ps, sd, _ = built["improved-adrc-ilc-parallel-q"]
    rng = np.random.default_rng(0)
    r = np.zeros(350)
    y = rng.normal(0.0, 1.0, 350)
    ctrl.reset()
    u1 = ctrl.run(r, y)
    u_more = ctrl.run(r, y)  # state carried on: trial counter and learned signal differ
    ctrl.reset()
    u2 = ctrl.run(r, y)
    assert np.array_equal(u1, u2)
    assert not np.array_equal(u1, u_more)


def test_ilc_learns_only_at_trial_boundaries(built):
    """Before the first trial ends the learned signal is zero: the ILC set's commands equal
    those of the same set without ILC; from the second trial on they differ."""
    ctrl, ps, sd, _ = built["improved-adrc-ilc-parallel-q"]
    N = sd.scenario.trial_len
    rng = np.random.default_rng(1)
    y = rng.normal(0.0, 1.0, 2 * N)
    r = np.zeros(2 * N)
    ctrl.reset()
    u_ilc = ctrl.run(r, y)
    u_plain = _python_f32_replay(ps.with_options(ilc=False), 0, r, y)
    assert np.allclose(u_ilc[:N - 1], u_plain[:N - 1], rtol=1e-5, atol=1e-7 * np.max(np.abs(u_plain)))
    assert not np.allclose(u_ilc[N:], u_plain[N:], rtol=1e-3)


@pytest.mark.parametrize("td", [{"r": 0.0}, {"h": 0.0}, {"r": 400.0, "h": 0.001}])
def test_td_guards_match_the_law(tmp_path, td):
    """The TD's guarded branches (r = 0 holds still, h = 0 the bang-bang limit) and the
    time-optimal h = Ts case, open loop on a reference step and sine against the float32 law."""
    ps = ParamSet("improved-adrc", 1e-3, 1, INF, {**_HAND, **td}, {**_LIN, "eso_disc": "zoh"})
    export_c(ps, tmp_path)
    ctrl = CController(build_shared(tmp_path))
    t = np.arange(1200) * 1e-3
    r = np.where(t > 0.1, 1.0, 0.0) + 0.3 * np.sin(2 * np.pi * 3 * t)
    y = 0.8 * np.roll(r, 5)
    u_c = ctrl.run(r, y)
    u_32 = _python_f32_replay(ps, 0, r, y)
    assert np.max(np.abs(u_c - u_32)) <= 1e-5 * np.max(np.abs(u_32))
