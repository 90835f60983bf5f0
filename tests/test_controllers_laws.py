"""Control laws: hand-computed steps (the order of operations the C port follows), the adaptive
gain variants, fal, the PID, and the linearisation against closed forms."""
import math

import numpy as np
import pytest

from fsmtune.controllers.base import NUMPY, ParamSet, linearize_law
from fsmtune.controllers.nlsef import fal
from fsmtune.controllers.td import fhan

TS = 1e-3


def test_fal_is_continuous_linear_inside_and_a_power_outside():
    a, d = 0.5, 0.01
    assert float(fal(NUMPY, 0.0, a, d)) == 0.0
    assert float(fal(NUMPY, 0.004, a, d)) == pytest.approx(0.004 / d ** (1 - a))
    assert float(fal(NUMPY, -4.0, a, d)) == pytest.approx(-(4.0 ** a))
    assert float(fal(NUMPY, d * (1 + 1e-12), a, d)) == pytest.approx(float(fal(NUMPY, d, a, d)), rel=1e-9)


def _hand_step(kind, g, x, r, y, delay_comp_nb=1):
    """The laws of docs/controllers.md written out independently, scalar by scalar (Euler ESO,
    plant model, Han form)."""
    v1, v2, z1, z2, z3, up = x[:6]
    e1 = z1 - y
    z1n = z1 + TS * (z2 - g["beta01"] * e1)
    z2n = z2 + TS * (z3 - g["beta02"] * e1 - g["a0"] * z1 - g["a1"] * z2 + g["b0"] * up)
    z3n = z3 + TS * (-g["beta03"] * e1)
    fh = float(fhan(NUMPY, v1 - r, v2, g["r"], g["h"]))
    v1n, v2n = v1 + TS * v2, v2 + TS * fh
    e, ed = v1n - z1n, v2n - z2n
    f0 = -g["a0"] * z1n - g["a1"] * z2n
    if kind == "adrc":
        def falh(xx, al, de):
            return xx / de ** (1 - al) if abs(xx) <= de else abs(xx) ** al * math.copysign(1, xx)
        u0 = g["beta1"] * falh(e, g["alpha1"], g["delta"]) + g["beta2"] * falh(ed, g["alpha2"], g["delta"])
        return (u0 + fh - f0 - z3n) / g["b0"], None
    s = g["c"] * e + ed
    dh = x[6]
    u = (g["c"] * ed + fh - f0 + g["lambda1"] * s + g["mu1"] * abs(s) ** (g["q1"] / g["p1"]) * np.sign(s)
         + dh * np.sign(s) - z3n) / g["b0"]
    return u, min(max(dh + TS * g["gamma1"] * abs(s), 0.0), g["d_max"])


@pytest.mark.parametrize("kind", ["adrc", "improved-adrc"])
def test_one_step_is_the_documented_order_of_operations(kind):
    ps = ParamSet(kind)
    law = ps.law
    g = law.derive(NUMPY, ps, {})
    rng = np.random.default_rng(5)
    for _ in range(20):
        x = [rng.normal() * 1e-2, rng.normal(), rng.normal() * 1e-2, rng.normal(), 1e3 * rng.normal(),
             1e-3 * rng.normal()] + ([abs(rng.normal()) * 10] if kind != "adrc" else [])
        r, y = rng.normal() * 1e-2, rng.normal() * 1e-2
        xn, u = law.step(NUMPY, ps, g, np.array(x), r, y)
        u_h, dh = _hand_step(kind, g, x, r, y)
        assert float(u) == pytest.approx(u_h, rel=1e-12, abs=1e-15)
        assert float(xn[5]) == float(u)  # the applied command is stored for the next ESO update
        if dh is not None:
            assert float(xn[6]) == pytest.approx(dh, rel=1e-12)


def test_adaptive_gain_bounded_and_eq20():
    """Under noise |s| never reaches 0: eq. 20 grows without bound, 'bounded' stops at d_max."""
    rng = np.random.default_rng(0)
    out = {}
    for variant in ("eq20", "bounded"):
        ps = ParamSet("improved-adrc", options={"adaptive": variant}, gains={"d_max": 50.0, "gamma1": 1e3})
        law = ps.law
        g = law.derive(NUMPY, ps, ps.gains)
        x = law.init_state(ps)
        dh = []
        for k in range(3000):
            x, _ = law.step(NUMPY, ps, g, x, 0.0, 1e-2 * rng.normal())
            dh.append(float(x[6]))
        out[variant] = np.array(dh)
    assert np.all(np.diff(out["eq20"]) >= 0) and out["eq20"][-1] > 2 * out["eq20"][len(out["eq20"]) // 2] > 0
    assert np.all((out["bounded"] >= 0) & (out["bounded"] <= 50.0)) and out["bounded"][-1] == 50.0
    assert ParamSet("improved-adrc", options={"adaptive": "eq20"}).law.caveats(
        ParamSet("improved-adrc", options={"adaptive": "eq20"}), {})[-1].startswith("adaptive='eq20'")
    with pytest.raises(ValueError, match="bounded"):
        ps = ParamSet("improved-adrc", options={"adaptive": "nope"})
        ps.law.derive(NUMPY, ps, {})


def test_pid_anti_windup_releases_saturation_quickly():
    """Back-calculation: after a long saturation the integrator is not wound up, so the output
    leaves the limit as soon as the error changes sign (within a few samples), unlike kaw = 0."""
    rel = {}
    for kaw in (0.0, 500.0):
        ps = ParamSet("pid", u_max=1.0, gains={"kp": 0.5, "ki": 200.0, "kaw": kaw, "kd": 0.0})
        law = ps.law
        g = law.derive(NUMPY, ps, ps.gains)
        x = law.init_state(ps)
        for k in range(2000):
            x, u = law.step(NUMPY, ps, g, x, 10.0, 0.0)
        assert float(u) == 1.0
        for k in range(5000):
            x, u = law.step(NUMPY, ps, g, x, -0.5, 0.0)
            if float(u) < 1.0:
                break
        rel[kaw] = k
    assert rel[500.0] < 5 and rel[0.0] > 100 * max(rel[500.0], 1)


def _freq(A, B, C, D, z):
    n = A.shape[0]
    return (C @ np.linalg.solve(z * np.eye(n) - A, B) + D).ravel()


ZS = np.exp(1j * np.array([1e-3, 0.01, 0.1, 0.5, 1.5, 3.0]))


def test_linearised_integrator_is_its_transfer_function():
    ps = ParamSet("integrator", gains={"g": 0.34, "g2": 0.05, "k": 1.59})
    A, B, C, D = linearize_law(ps)
    for z in ZS:
        q = 1.0 / (1.0 - 1.0 / z)
        want = 0.34 / 1.59 * q + 0.05 / 1.59 * q * q
        hr, hy = _freq(A, B, C, D, z)[:2]
        assert hr == pytest.approx(want, rel=1e-9) and hy == pytest.approx(-want, rel=1e-9)


def test_linearised_pid_is_its_transfer_function():
    kp, ki, kd, tf = 0.3, 150.0, 2e-4, 5e-4
    ps = ParamSet("pid", u_max=1.0, gains={"kp": kp, "ki": ki, "kd": kd, "tf_s": tf, "kaw": 300.0})
    A, B, C, D = linearize_law(ps)  # saturation treated as inactive
    for z in ZS:
        want = kp + ki * TS / (z - 1) + kd * (z - 1) / ((tf + TS) * z - tf)
        hr, hy = _freq(A, B, C, D, z)[:2]
        assert hr == pytest.approx(want, rel=1e-9) and hy == pytest.approx(-want, rel=1e-9)


@pytest.mark.parametrize("kind", ["improved-adrc", "adrc"])
@pytest.mark.parametrize("model", ["plant", "none"])
def test_linearised_eso_plus_pd_law_is_its_closed_form(kind, model):
    """y → u of the ESO + linear law, from matrices written by hand: with the updated estimate
    z_k = N·z_{k−1} + L·y_k, N = Ad − L·C + Bd·K, and u_k = K·z_k, U/Y = K·(I − N/z)⁻¹·L.
    The sliding-mode law's linear part is the PD law λ1·c·e + (c + λ1)·ė (sig and D̂ dropped);
    the NLSEF's is β1·δ^(α1−1)·e + β2·δ^(α2−1)·ė (fal's linear region)."""
    w0, b0, a0, a1 = 40.0, 2.0e7, 1.42e7, 6.03e3
    ps = ParamSet(kind, options={"eso_model": model}, gains={"w0": w0, "b0": b0})
    g = ps.law.derive(NUMPY, ps, ps.gains)
    if kind == "improved-adrc":
        kp, kd = g["lambda1"] * g["c"], g["c"] + g["lambda1"]
    else:
        kp = g["beta1"] * g["delta"] ** (g["alpha1"] - 1)
        kd = g["beta2"] * g["delta"] ** (g["alpha2"] - 1)
    m = 1.0 if model == "plant" else 0.0
    A = np.array([[0, 1, 0], [-a0 * m, -a1 * m, 1], [0, 0, 0]], float)
    Ad, Bd = np.eye(3) + TS * A, TS * np.array([0.0, b0, 0.0])
    L = TS * np.array([3 * w0, 3 * w0 ** 2, w0 ** 3])
    K = np.array([(-kp + a0 * m) / b0, (-kd + a1 * m) / b0, -1.0 / b0])
    N = Ad - np.outer(L, [1, 0, 0]) + np.outer(Bd, K)
    Al, Bl, Cl, Dl = linearize_law(ps)
    for z in ZS:
        want = K @ np.linalg.solve(np.eye(3) - N / z, L)
        assert _freq(Al, Bl, Cl, Dl, z)[1] == pytest.approx(want, rel=1e-7)
    # the fractional/switching terms are not in the linear part: μ1 does not change it
    if kind == "improved-adrc":
        A2 = linearize_law(ps.with_gains(mu1=0.0))[0]
        np.testing.assert_allclose(A2, Al)
