"""Linear analysis of the sampled loop against closed forms and against the simulator."""
import dataclasses

import numpy as np
import pytest
from scipy import signal

from fsmtune.controllers import base
from fsmtune.controllers.base import ParamSet
from fsmtune.plant import PAPER_PLANT, PlantModel
from fsmtune.sim.analysis import (analyse_loop, closed_loop_ss, ilc_impulse, ilc_norm,
                                   sensitivity_peak)
from fsmtune.sim import build_closed_loop, run_numpy, scenario_data
from fsmtune.sim.scenarios import Scenario, Sine, paper_table1

K = PAPER_PLANT.k


def integ(g, g2=0.05, arch=None, p=0.3, q=0):
    gains = {"g": g, "g2": g2, "k": K}
    opts = {}
    if arch:
        gains.update(ilc_p=p, ilc_lead=2, ilc_gamma=0.0, ilc_q_halfwidth=q)
        opts = {"ilc": True, "ilc_arch": arch, "ilc_forget": "none"}
    return ParamSet("integrator", gains=gains, options=opts)


def _s_closed_form(g, g2, ts=1e-3, delay=1, w=None):
    """|S| of the double integrator on the ZOH paper plant from polynomials (independent)."""
    p = PAPER_PLANT
    num, den, _ = signal.cont2discrete(([p.b], [1, p.a1, p.a0]), ts, method="zoh")
    z = np.exp(1j * w * ts)
    P = np.polyval(np.ravel(num), z) / np.polyval(den, z)
    C = (g / K) * z / (z - 1) + (g2 / K) * z ** 2 / (z - 1) ** 2
    L = C * P * z ** (-delay)
    return np.abs(1 / (1 + L))


@pytest.mark.parametrize("g,ms_ref", [(0.9, 27.7), (0.34, 1.97)])
def test_ms_of_control_md(g, ms_ref):
    a = analyse_loop(PAPER_PLANT, integ(g), paper_table1())
    assert a.stable and a.ms == pytest.approx(ms_ref, rel=0.01)
    w = np.linspace(1.0, np.pi / 1e-3, 20000)
    assert a.ms == pytest.approx(np.max(_s_closed_form(g, 0.05, w=w)), rel=1e-3)
    for f, s in a.rejection.items():
        assert s == pytest.approx(_s_closed_form(g, 0.05, w=np.array([2 * np.pi * f]))[0], rel=1e-9)
    assert sensitivity_peak(PAPER_PLANT, integ(g)) == pytest.approx(a.ms, rel=1e-12)


def test_predicted_rejection_matches_simulation():
    # noise-free, a single sine: the simulated steady-state amplitude is 50·|S(e^{jωTs})|
    sc = Scenario(name="s", topology="ccd", beam=(Sine(50.0, 15.0),), duration_s=2.0,
                  metric_start_s=1.0, delay_frames=1)
    ps = integ(0.34)
    ev = build_closed_loop(PAPER_PLANT, ps, [sc]).evaluate()
    pred = analyse_loop(PAPER_PLANT, ps, [sc]).rejection[15.0] * 50 / np.sqrt(2)
    assert ev["rmse"][0] == pytest.approx(pred, rel=1e-3)


def test_unstable_loop_reports_inf():
    a = analyse_loop(PAPER_PLANT, integ(3.0))
    assert not a.stable and a.ms == np.inf
    # and margins say so: gain margin below 1
    assert a.gain_margin < 1


def test_linear_part_with_free_gains_equals_the_constant_one():
    # the tuner's path (gains as symbols of the linear-part Function) and the analysis' path
    # (gains as constants) are one function evaluated two ways
    ps = integ(0.34)
    lin = base.linear_part_function(ps.with_gains(g=0.1), free=("g",))
    got = base.linear_part_matrices(lin, ps.law.state_size(ps), [0.34])
    want = base.linearize_law(ps)
    for a, b in zip(got, want):
        np.testing.assert_allclose(a, b, rtol=1e-14, atol=0)
    assert want[1].shape[1] == 3  # inputs [r, y, u_ff]


def test_closed_loop_ss_impulse_matches_simulator():
    # the lifted G is the simulator's own response: unit correction at one call, noise-free loop
    for arch in ("serial", "parallel"):
        ps = integ(0.34, arch=arch)
        A, B, C, D = closed_loop_ss(PAPER_PLANT, ps)
        n = 60
        x = np.zeros(A.shape[0])
        y_lin = []
        for k in range(n):
            c = 1.0 if k == 5 else 0.0
            y_lin.append(C[1] @ x + D[1, 2] * c)
            x = A @ x + B[:, 2] * c
        # same through the nonlinear-capable step with numpy: drive c via a one-trial "ILC" of
        # length n whose correction is zero except at index 6 (applied at call 5)
        from fsmtune.sim import loop as L

        sc = Scenario(name="i", topology="ccd", duration_s=n * 1e-3, ilc_trial_len=n)
        sd = scenario_data(PAPER_PLANT, sc)
        law = ps.law
        g = law.derive(base.NUMPY, ps, dict(ps.gains))
        z = list(L.init_state(law, ps, sd.disc, 1))
        y_sim = []
        for k in range(n):
            z, o = L.step(base.NUMPY, law, ps, g, sd.disc, "ccd", 1, z, sd.data[:, k],
                          1.0 if k == 5 else 0.0, arch)
            y_sim.append(o[3])
        assert np.allclose(y_lin, y_sim, atol=1e-12)


def test_lifted_norm_predicts_trial_growth():
    # docs/model.md#reference-results, item 4, with no Q-filter: the per-trial growth of the slowest mode measured in
    # a long noise-driven run equals the lifted norm (serial 1.044, parallel 1.122 — both at
    # the Nyquist bin); with a 3-tap zero-phase Q the serial norm drops below 1.
    sc = dataclasses.replace(paper_table1()[3], duration_s=8.0, metric_start_s=7.0)
    for arch, p in (("serial", 0.3), ("parallel", 0.3 / K)):
        ps = integ(0.34, arch=arch, p=p)
        norm = ilc_norm(PAPER_PLANT, ps, sc)
        e = build_closed_loop(PAPER_PLANT, ps, [sc]).evaluate()["e"][0]
        tr = np.sqrt(np.mean(e.reshape(-1, 50) ** 2, axis=1))
        growth = (tr[-1] / tr[-41]) ** (1 / 40)
        assert norm > 1 and growth == pytest.approx(norm, rel=0.01), (arch, norm, growth)
    assert ilc_norm(PAPER_PLANT, integ(0.34, arch="serial", q=1), sc) < 0.75
    assert ilc_norm(PAPER_PLANT, integ(0.34, arch="parallel", p=0.3 / K), sc) > \
        ilc_norm(PAPER_PLANT, integ(0.34, arch="serial"), sc)


def test_plant_delay_enters_sensitivity():
    # a plant delay of exactly one period is the same loop as one more camera frame
    p1 = PlantModel(PAPER_PLANT.k, PAPER_PLANT.wn_rad_s, PAPER_PLANT.zeta, delay_s=1e-3)
    a = analyse_loop(p1, integ(0.34), delay_frames=1)
    b = analyse_loop(PAPER_PLANT, integ(0.34), delay_frames=2)
    assert a.ms == pytest.approx(b.ms, rel=1e-9)


def _ms_python_control(controller_tf, delay_frames=1, ts=1e-3):
    """Ms of the sampled loop built from transfer functions alone (python-control): exact ZOH
    of the plant, ``delay_frames`` of measurement delay, the controller's transfer function."""
    import control

    p = PAPER_PLANT
    P = control.c2d(control.tf([p.b], [1.0, p.a1, p.a0]), ts, method="zoh")
    z = control.tf([1.0, 0.0], [1.0], ts)
    L = controller_tf(z) * P * (1 / z) ** delay_frames
    S = control.feedback(1, L)
    assert np.all(np.abs(control.poles(S)) < 1.0)
    w = np.linspace(1e-3, np.pi / ts, 200001)
    return float(np.max(np.abs(S(np.exp(1j * w * ts)))))


@pytest.mark.parametrize("kind, gains, want", [
    ("integrator", {"g": 0.5, "g2": 0.0}, 2.2117),
    ("integrator", {"g": 0.34, "g2": 0.0}, 1.6362),
    ("pid", {"kp": 0.3, "ki": 0.0, "kd": 0.0}, 1.8880),
])
def test_a_state_that_nothing_feeds_is_not_an_instability(kind, gains, want):
    # g2 = 0 (ki = 0) leaves a controller state at z = 1 that no input reaches: the loop is the
    # single integrator (P-only controller) and must be analysed as one
    k = PAPER_PLANT.k
    ps = ParamSet(kind, gains={**gains, "k": k} if kind == "integrator" else gains)
    if kind == "integrator":
        ref = _ms_python_control(lambda z: gains["g"] / k * z / (z - 1))
    else:
        ref = _ms_python_control(lambda z: gains["kp"] + 0 * z)
    assert ref == pytest.approx(want, abs=6e-5)
    a = analyse_loop(PAPER_PLANT, ps)
    assert a.stable and a.ms == pytest.approx(ref, rel=1e-6)
    assert sensitivity_peak(PAPER_PLANT, ps) == pytest.approx(ref, rel=1e-6)
    from fsmtune.tune.constraints import LinearChecks

    assert LinearChecks(PAPER_PLANT, ps)(np.zeros(0)).ms == pytest.approx(ref, rel=1e-6)


def test_an_unfed_state_does_not_hide_a_real_instability():
    # the same unfed z = 1 state beside a loop gain that destabilises the loop
    ps = ParamSet("integrator", gains={"g": 3.0, "g2": 0.0, "k": PAPER_PLANT.k})
    a = analyse_loop(PAPER_PLANT, ps)
    assert not a.stable and a.ms == np.inf
