"""Extended state observer (eq. 9, 13): stability properties, zoh pole placement, delay
compensation, and the Euler plant-model caveat (docs/controllers.md#eso-caveat)."""
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.linalg import expm

from fsmtune.controllers.base import NUMPY, ParamSet, casadi_ops, caveats
from fsmtune.controllers.eso import (eso_continuous_matrices, eso_derive, eso_error_matrix,
                                     eso_form, eso_predict, eso_spectral_radius, eso_update)
from fsmtune.controllers.presets import PRESETS

PAPER = {"a0": 1.42e7, "a1": 6.03e3, "b0": 2.26e7}


def _gains(w0, **kw):
    return {"w0": w0, **PAPER, **kw}


@settings(max_examples=200, deadline=None)
@given(w0=st.floats(1e-3, 1e6), a0=st.floats(0.0, 1e8), a1=st.floats(0.0, 1e5),
       model=st.sampled_from(["plant", "none"]))
def test_continuous_error_dynamics_are_hurwitz_for_any_w0(w0, a0, a1, model):
    ps = ParamSet("improved-adrc", options={"eso_model": model})
    g = eso_derive(NUMPY, ps, _gains(w0, a0=a0, a1=a1))
    A, _ = eso_continuous_matrices(a0, a1, model)
    Ae = A - np.outer([g["beta01"], g["beta02"], g["beta03"]], [1.0, 0.0, 0.0])
    # characteristic polynomial s^3 + c2 s^2 + c1 s + c0 of the error matrix, from its entries
    # (−trace, sum of principal 2×2 minors, −det); Routh–Hurwitz: all > 0 and c2·c1 > c0
    minors = sum(np.linalg.det(Ae[np.ix_(ij, ij)]) for ij in ([0, 1], [0, 2], [1, 2]))
    c = np.array([1.0, -np.trace(Ae), minors, -np.linalg.det(Ae)])
    if model == "none":  # bandwidth parametrisation: (s + w0)^3 exactly
        np.testing.assert_allclose(c, [1.0, 3 * w0, 3 * w0 ** 2, w0 ** 3], rtol=1e-6)
    c2, c1, c0 = 3 * w0 + a1 * (model == "plant"), 3 * w0 ** 2 + (3 * w0 * a1 + a0) * (model == "plant"), w0 ** 3
    np.testing.assert_allclose(c[1:], [c2, c1, c0], rtol=1e-6)
    assert c2 > 0 and c1 > 0 and c0 > 0 and c2 * c1 > c0
    assert np.all(np.linalg.eigvals(Ae).real < 0) or w0 < 1e-2  # (tiny w0: roots near 0)


@settings(max_examples=150, deadline=None)
@given(w0_ts=st.floats(1e-3, 20.0), ts=st.sampled_from([1e-5, 1e-4, 1e-3]),
       model=st.sampled_from(["plant", "none"]), form=st.sampled_from(["han", "current"]))
def test_zoh_observer_is_schur_with_poles_exactly_at_exp_minus_w0_ts(w0_ts, ts, model, form):
    ps = ParamSet("improved-adrc", ts_s=ts, options={"eso_model": model, "eso_disc": "zoh",
                                                     "eso_form": form})
    g = eso_derive(NUMPY, ps, _gains(w0_ts / ts))
    p = math.exp(-w0_ts)
    c = np.poly(eso_error_matrix(g, form))
    np.testing.assert_allclose(c, [1.0, -3 * p, 3 * p * p, -p ** 3], atol=1e-7)
    assert eso_spectral_radius(g, form) < 1.0
    assert g["eso_pole"] == pytest.approx(p, rel=1e-15)


def test_zoh_derive_with_symbolic_w0_and_b0_matches_numpy():
    import casadi as ca

    ps = ParamSet("improved-adrc", options={"eso_disc": "zoh"})
    w0, b0 = ca.SX.sym("w0"), ca.SX.sym("b0")
    gs = eso_derive(casadi_ops(), ps, {**PAPER, "w0": w0, "b0": b0})
    keys = [k for k in gs if k.startswith(("eso_", "beta"))]
    f = ca.Function("f", [w0, b0], [ca.vertcat(*[ca.SX(gs[k]) for k in keys])])
    got = np.array(f(700.0, 1.9e7)).ravel()
    want = eso_derive(NUMPY, ps, {**PAPER, "w0": 700.0, "b0": 1.9e7})
    np.testing.assert_allclose(got, [want[k] for k in keys], rtol=1e-12, atol=1e-12)


def test_euler_discretisation_is_eq13():
    ps = ParamSet("improved-adrc")
    g = eso_derive(NUMPY, ps, _gains(10.0))
    z, y, u, ts = [0.3, -2.0, 5.0], 0.1, 1e-4, 1e-3
    e1 = z[0] - y
    want = [z[0] + ts * (z[1] - 30.0 * e1),
            z[1] + ts * (z[2] - 300.0 * e1 - PAPER["a0"] * z[0] - PAPER["a1"] * z[1] + PAPER["b0"] * u),
            z[2] + ts * (-1000.0 * e1)]
    np.testing.assert_allclose(eso_update(g, z, y, u), want, rtol=1e-13)


def _plant_zoh(ts, a0=PAPER["a0"], a1=PAPER["a1"], b=PAPER["b0"]):
    M = np.zeros((3, 3))
    M[0, 1], M[1, 0], M[1, 1], M[1, 2] = 1.0, -a0, -a1, b
    E = expm(M * ts)
    return E[:2, :2], E[:2, 2]


@pytest.mark.parametrize("delay", [1, 2, 4])
@pytest.mark.parametrize("model", ["plant", "none"])
def test_delay_compensated_observer_recovers_the_current_state(delay, model):
    """The exact augmented model driven by random inputs and a constant input disturbance,
    measured ``delay`` frames late: update + prediction give the *current* state exactly."""
    ts = 1e-3
    ps = ParamSet("improved-adrc", delay_frames=delay,
                  options={"eso_model": model, "eso_disc": "zoh", "eso_delay_comp": True})
    a0, a1 = (PAPER["a0"], PAPER["a1"]) if model == "plant" else (0.0, 0.0)
    g = eso_derive(NUMPY, ps, _gains(300.0))
    assert eso_form(ps) == "han"
    Ad, Bd = _plant_zoh(ts, a0, a1, PAPER["b0"])
    f = 4.0e5  # constant extended state (acceleration units)
    Adf, Bdf = _plant_zoh(ts, a0, a1, 1.0)
    rng = np.random.default_rng(3)
    x = np.zeros(2)
    xs, us = [], []
    z = [0.0, 0.0, 0.0]
    ubuf = [0.0] * delay
    for k in range(400):
        xs.append(x.copy())
        y = xs[k - delay][0] if k >= delay else 0.0
        z = eso_update(g, z, y, ubuf[0], "han")
        zh = z
        for i in range(1, delay):
            zh = eso_predict(g, zh, ubuf[i])
        u = 1e-2 * rng.normal()
        ubuf = ubuf[1:] + [u]
        x = Ad @ x + Bd * u + Bdf * f
    err = np.abs(np.array(zh[:2]) - xs[-1]) / (1e-12 + np.abs(xs[-1]))
    assert np.all(err < 1e-6) and abs(zh[2] - f) < 1e-6 * f


def _closed_loop(ps, n, r_amp=1.0):
    """The paper plant (exact ZOH), tracking r = r_amp·sin(2π·0.5·t), measurement ``ps.delay_frames``
    late; returns the ESO states and the errors."""
    law = ps.law
    g = law.derive(NUMPY, ps, ps.gains)
    Ad, Bd = _plant_zoh(ps.ts_s)
    x, xc = np.zeros(2), law.init_state(ps)
    ys = [0.0] * (ps.delay_frames + 1)
    zs, es = [], []
    for k in range(n):
        r = r_amp * math.sin(2 * math.pi * 0.5 * k * ps.ts_s)
        xc, u = law.step(NUMPY, ps, g, xc, r, ys[-1 - ps.delay_frames])
        xc = [float(v) for v in xc]
        x = Ad @ x + Bd * float(u)
        ys.append(x[0])
        zs.append(xc[2:5])
        es.append(r - x[0])
    return np.array(zs), np.array(es)


def test_euler_plant_model_eso_diverges_once_u_saturates_and_the_kind_says_so():
    ps = PRESETS["paper:improved-adrc"]
    rho = eso_spectral_radius(ps.law.derive(NUMPY, ps, ps.gains))
    assert rho > 1.0  # from the observer's own matrix: a1·Ts = 6.03 is outside Euler's region
    assert any("unstable on its own" in m for m in caveats(ps))
    # unsaturated: bounded, tracks (the law cancels f0 inside the observer)
    with np.errstate(all="ignore"):
        zs, es = _closed_loop(ps, 600)
        assert np.all(np.isfinite(zs)) and np.max(np.abs(es[300:])) < 0.2
        # the same loop with |u| <= 0.3 (the command needs ~0.63): the observer runs away
        zs_sat, _ = _closed_loop(ps.__class__(ps.controller, ps.ts_s, ps.delay_frames, 0.3,
                                              ps.gains, ps.options), 600)
    assert not np.all(np.isfinite(zs_sat)) or np.max(np.abs(zs_sat)) > 1e12
    # the observer that is stable on its own survives the same saturation (bounded estimates)
    ok = ParamSet("improved-adrc", 1e-3, 1, 0.3, {**ps.gains, "b0": 300.0, "w0": 30.0},
                  {"eso_model": "none", "eso_disc": "zoh"})
    assert caveats(ok) == []
    zs_ok, _ = _closed_loop(ok, 600)
    assert np.all(np.isfinite(zs_ok)) and np.max(np.abs(zs_ok[:, :2])) < 10.0
