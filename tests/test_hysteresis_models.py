"""Bouc–Wen and Prandtl–Ishlinskii model objects against closed forms and invariants."""
import math

import numpy as np
import pytest

from fsmtune.controllers.base import NUMPY, casadi_ops
from fsmtune.identify.hysteresis_models import (BoucWen, PrandtlIshlinskii, bw_z_batch,
                                                mean_slope, play)


def _random_pi(rng, m=10):
    r = np.r_[0.0, np.sort(rng.uniform(0.05, 2.0, m - 1))]
    w = rng.uniform(0.05, 1.0, m)
    return PrandtlIshlinskii(tuple(r), tuple(w))


def _rich_input(n=4000):
    t = np.linspace(0, 8, n)
    return 1.8 * np.sin(2 * np.pi * t) * np.exp(-0.15 * t) + 0.4 * np.sin(7.3 * t)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_pi_inverse_composed_with_pi_is_identity(seed):
    rng = np.random.default_rng(seed)
    m = _random_pi(rng)
    inv = m.inverse()
    assert inv.thresholds[0] == 0.0 and inv.weights[0] == pytest.approx(1 / m.weights[0])
    u = _rich_input()
    # virgin state (all play outputs 0 at u = 0) and a state left by an earlier history
    for history in (np.zeros(1), np.array([0.0, 1.5, -0.7, 0.4, u[0]])):
        p0 = play(history, m.r, np.zeros(len(m.r)))[-1]
        v = m.simulate(u, p0)
        u_back = inv.simulate(v, m.inverse_state(p0))
        assert np.max(np.abs(u_back - u)) <= 1e-9 * np.max(np.abs(u))
        # and the other way round: PI(PI^-1(v)) = v
        q0 = m.inverse_state(p0)
        v_back = m.simulate(inv.simulate(v, q0), p0)
        assert np.max(np.abs(v_back - v)) <= 1e-9 * np.max(np.abs(v))


def test_pi_inverse_of_negative_gain_model():
    m = _random_pi(np.random.default_rng(4)).scaled(-2.0)
    u = _rich_input()
    p0 = play(np.array([0.0, 0.9, -0.3]), m.r, np.zeros(len(m.r)))[-1]
    u_back = m.inverse().simulate(m.simulate(u, p0), m.inverse_state(p0))
    assert np.max(np.abs(u_back - u)) <= 1e-9 * np.max(np.abs(u))


def test_pi_inverse_of_linear_model_is_reciprocal_gain():
    m = PrandtlIshlinskii((0.0,), (2.5,))
    assert m.inverse().weights == (0.4,)


def test_play_operator_backlash_closed_form():
    # from rest at 0: F_r follows u - r once u exceeds r, holds on reversal until u drops 2r
    u = np.array([0.0, 1.0, 2.0, 1.5, 0.5, -1.0])
    np.testing.assert_allclose(play(u, np.array([0.5]), np.zeros(1))[:, 0],
                               [0.0, 0.5, 1.5, 1.5, 1.0, -0.5])


def test_bouc_wen_n1_matches_exponential_closed_form():
    # n = 1, rising input from z = 0: dz/du = alpha - (B + G) z  ->  z = zs (1 - exp(-(B+G) u))
    alpha, B, G = 0.4, 0.8, 0.3
    u = np.linspace(0, 3, 301)
    z = bw_z_batch(u, alpha, B, G, 1.0, substeps=2)[:, 0]
    zs = alpha / (B + G)
    np.testing.assert_allclose(z, zs * (1 - np.exp(-(B + G) * u)), atol=1e-9)
    # falling from the top: z > 0, du < 0: dz/du = alpha + (B - G) z  (until z crosses 0)
    z_top = z[-1]
    u2 = np.linspace(3, 2.5, 201)
    z2 = bw_z_batch(u2, alpha, B, G, 1.0, substeps=2, z0=z_top)[:, 0]
    k = B - G
    exact = (z_top + alpha / k) * np.exp(k * (u2 - 3)) - alpha / k
    assert np.all(exact > 0)
    np.testing.assert_allclose(z2, exact, atol=1e-9)


@pytest.mark.parametrize("eps", [None, 0.05])
def test_bouc_wen_step_at_n1_is_the_general_form(eps):
    # at n = 1 the integrator drops sgn(z)·|z|^n for z (no power, no sign in the graph); an
    # array n takes the general form: both give the same function, exact and smoothed
    import casadi as ca

    from fsmtune.identify.hysteresis_models import bw_rk4

    z, du, sB = ca.SX.sym("z"), ca.SX.sym("du"), ca.SX.sym("sB")
    ops = casadi_ops(eps=eps)
    fast = ca.Function("f", [z, du, sB], [bw_rk4(ops, z, du, 0.4, sB, 0.3, 1.0, 2)])
    general = ca.Function("g", [z, du, sB], [bw_rk4(ops, z, du, 0.4, sB, 0.3,
                                                     np.array([1.0]), 2)])
    assert fast.n_instructions() < general.n_instructions()
    for zv, duv in [(0.0, 0.7), (0.8, -0.3), (-1.3, 0.4), (2.5, 1.2), (-0.01, -0.02)]:
        sBv = math.copysign(0.5, duv)
        assert float(fast(zv, duv, sBv)) == pytest.approx(float(general(zv, duv, sBv)),
                                                          rel=1e-13, abs=1e-15)
    zs = np.linspace(-2, 2, 41)
    np.testing.assert_allclose(bw_rk4(NUMPY, zs, 0.3, 0.4, 0.5, 0.3, 1.0, 2),
                               bw_rk4(NUMPY, zs, 0.3, 0.4, 0.5, 0.3, np.ones(41), 2),
                               rtol=1e-13, atol=1e-15)


def _bw():
    return BoucWen(d_p=12.0, alpha=0.35, beta=0.05, gamma=-0.02, n=2.5, substeps=4)


def test_bouc_wen_step_protocol_matches_simulate_numpy_and_casadi():
    import casadi as ca

    m = _bw()
    u = np.r_[0.0, _rich_input(800)]
    state = m.init_state()
    assert state.shape == (2,) and np.all(state == 0)
    v = []
    for uk in u[1:]:
        s, vk = m.step(NUMPY, state, uk)
        state = np.array(s, dtype=float)
        v.append(vk)
    ref = m.simulate(u)[1:]
    assert np.max(np.abs(np.array(v) - ref)) < 1e-4 * np.ptp(ref)
    # the same step as a CasADi graph gives the same numbers
    x = ca.SX.sym("x", 2)
    un = ca.SX.sym("u")
    s, vk = m.step(casadi_ops(), x, un)
    f = ca.Function("f", [x, un], [ca.vertcat(*s), vk])
    st = np.array([0.3, 4.0])
    s_np, v_np = m.step(NUMPY, st, 1.1)
    s_ca, v_ca = f(st, 1.1)
    np.testing.assert_allclose(np.array(s_ca).ravel(), s_np, rtol=1e-12)
    assert float(v_ca) == pytest.approx(v_np, rel=1e-12)


def test_pi_step_protocol_matches_simulate_numpy_and_casadi():
    import casadi as ca

    m = _random_pi(np.random.default_rng(3), 6)
    u = np.r_[0.0, _rich_input(500)]
    state = m.init_state()
    v = []
    for uk in u[1:]:
        s, vk = m.step(NUMPY, state, uk)
        state = np.array(s, dtype=float)
        v.append(vk)
    np.testing.assert_allclose(v, m.simulate(u, np.zeros(6))[1:], rtol=1e-12, atol=1e-12)
    x = ca.SX.sym("x", 7)
    un = ca.SX.sym("u")
    s, vk = m.step(casadi_ops(), x, un)
    f = ca.Function("f", [x, un], [ca.vertcat(*s), vk])
    st = np.r_[0.2, np.linspace(-0.5, 0.5, 6)]
    s_np, v_np = m.step(NUMPY, st, 0.9)
    np.testing.assert_allclose(np.array(f(st, 0.9)[0]).ravel(), s_np, rtol=1e-12)
    assert float(f(st, 0.9)[1]) == pytest.approx(v_np, rel=1e-12)


def test_scaling_and_normalisation():
    m = _bw()
    u = _rich_input(2000)
    for c in (0.1, -3.0):
        np.testing.assert_allclose(m.scaled(c).simulate(u), c * m.simulate(u), rtol=1e-9,
                                   atol=1e-9 * np.ptp(m.simulate(u)))
    g = mean_slope(u, m.simulate(u))
    assert mean_slope(u, m.normalized(g).simulate(u)) == pytest.approx(1.0, rel=1e-9)
    p = _random_pi(np.random.default_rng(5))
    gp = mean_slope(u, p.simulate(u))
    assert mean_slope(u, p.normalized(gp).simulate(u)) == pytest.approx(1.0, rel=1e-12)


def test_round_trip_dicts():
    m = _bw()
    assert BoucWen.from_dict({**m.to_dict(), "substeps": 4}) == m
    p = _random_pi(np.random.default_rng(7))
    assert PrandtlIshlinskii.from_dict(p.to_dict()) == p
    with pytest.raises(ValueError, match="strictly increasing"):
        PrandtlIshlinskii((0.0, 1.0, 1.0), (1.0, 1.0, 1.0))
    assert math.isfinite(m.z_sat) and m.max_step > 0


def test_input_jump_beyond_the_model_is_refused_not_overflowed():
    # a glitch-sized input jump would need ~1e20 RK4 steps: refused, as a ValueError
    with pytest.raises(ValueError, match="RK4 steps"):
        _bw().simulate(np.array([0.0, 1e20]))
