"""ILC (eq. 29): the update, its timing convention, the lifted matrices and the convergence norm
checked against a direct simulation of the trials on a toy loop."""
import math

import numpy as np
import pytest

from fsmtune.controllers.base import NUMPY, ParamSet, casadi_ops
from fsmtune.controllers.ilc import (ilc_convergence_norm, ilc_convergence_spectrum, ilc_derive, ilc_index, ilc_update,
                                     impulse_matrix, learning_matrix, q_matrix, q_taps)


def _ps(forget="none", **gains):
    g = {"ilc_p": 1.0, "ilc_gamma": 0.0, "ilc_lead": 0.0, **gains}
    return ParamSet("integrator", options={"ilc": True, "ilc_forget": forget, "ilc_arch": "serial"},
                    gains=g)


def _derived(ps):
    return ps.law.derive(NUMPY, ps, ps.gains)


def test_q_taps_are_a_zero_phase_unit_dc_low_pass():
    assert list(q_taps(0)) == [1.0]
    q = q_taps(3)
    assert q[0] + 2 * q[1:].sum() == pytest.approx(1.0) and np.all(np.diff(q) < 0)
    g = _derived(_ps(ilc_q_halfwidth=3.0))
    Q = q_matrix(g, 16)
    assert np.allclose(Q, Q.T) and np.allclose(Q.sum(axis=1), 1.0)
    eig = np.fft.fft(Q[:, 0])
    assert np.max(np.abs(eig.imag)) < 1e-12 and abs(eig[8]) < 0.2  # real (zero phase), low pass


def test_windowed_sinc_q_passes_the_band_below_its_cutoff_and_closes_above():
    # the residual 1 - Q at a disturbance bounds what the learning can remove: the windowed sinc
    # keeps it small where the Hann window of the same stopband droops
    def one_minus_q(t, f, ts=1e-3):
        k = np.arange(1, len(t))
        return 1.0 - (t[0] + 2.0 * np.sum(t[1:] * np.cos(2 * np.pi * f * ts * k)))

    s, h = q_taps(27, 45.0, 1e-3), q_taps(10)
    assert s[0] + 2 * s[1:].sum() == pytest.approx(1.0)
    assert abs(one_minus_q(s, 15.0)) < 0.005 and abs(one_minus_q(s, 20.0)) < 0.03
    assert one_minus_q(h, 20.0) > 0.1
    for f in (100.0, 200.0, 400.0):
        assert abs(1.0 - one_minus_q(s, f)) < 0.005  # closed: Q(f) ~ 0
    assert np.array_equal(q_taps(5, 0.0, 1e-3), q_taps(5))  # no cutoff: the Hann window
    with pytest.raises(ValueError, match="Nyquist"):
        q_taps(5, 500.0, 1e-3)
    with pytest.raises(ValueError, match="needs the period"):
        q_taps(5, 40.0)
    with pytest.raises(ValueError, match="Nyquist"):
        q_taps(0, 800.0, 1e-3)  # checked without a filter too
    # the taps a set derives, and those its lifted Q applies
    g = _derived(ParamSet("integrator", ts_s=1e-3, options={"ilc": True, "ilc_forget": "none"},
                          gains={"ilc_q_halfwidth": 27.0, "ilc_q_cutoff_hz": 45.0}))
    assert [g[f"ilc_q_{i}"] for i in range(28)] == list(s)
    Q = q_matrix(g, 200)
    assert np.allclose(Q.sum(axis=1), 1.0) and np.allclose(Q, Q.T)


def test_lead_defaults_to_delay_frames_plus_one():
    ps = ParamSet("improved-adrc-ilc", delay_frames=3)
    assert ps.law.derive(NUMPY, ps, {})["ilc_lead"] == 4.0


@pytest.mark.parametrize("forget,j", [("none", 3), ("paper", 1), ("paper", 2), ("const", 5)])
def test_update_matches_the_lifted_form_and_the_timing_convention(forget, j):
    """``ilc_update`` is eq. 29 elementwise, and the applied signal a[t] = c[(t+1) mod N] obeys
    a_{j+1} = Q·((1 − φ)·a_j + φ·a_1 + L·e_j) with the lifted L and Q."""
    n, ts = 12, 1e-3
    ps = _ps(forget, ilc_p=0.7, ilc_gamma=2e-4, ilc_lead=2.0, ilc_q_halfwidth=2.0, ilc_forget_phi=0.1)
    g = _derived(ps)
    rng = np.random.default_rng(0)
    c, c1, e = rng.normal(size=n), rng.normal(size=n), rng.normal(size=n)
    phi = {"none": 0.0, "paper": 1.0 / j ** 3, "const": 0.1}[forget]
    raw = np.array([(1 - phi) * c[t] + phi * c1[t] + 0.7 * e[(t + 2) % n]
                    + 2e-4 / ts * (e[(t + 2) % n] - e[(t + 1) % n]) for t in range(n)])
    q = q_taps(2)
    want = np.array([sum(q[abs(k)] * raw[(t + k) % n] for k in range(-2, 3)) for t in range(n)])
    got = ilc_update(NUMPY, ps, g, c, c1, e, j)
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)
    S = np.roll(np.eye(n), 1, axis=1)  # (S·c)[t] = c[t+1]
    assert all((S @ c)[t] == c[ilc_index(t, n)] for t in range(n))
    a_next = q_matrix(g, n) @ ((1 - phi) * (S @ c) + phi * (S @ c1) + learning_matrix(ps, g, n) @ e)
    np.testing.assert_allclose(S @ got, a_next, rtol=1e-12, atol=1e-12)


def test_update_numpy_and_casadi_agree():
    import casadi as ca

    n = 10
    ps = _ps("paper", ilc_p=0.5, ilc_gamma=1e-4, ilc_lead=3.0, ilc_q_halfwidth=1.0)
    g = _derived(ps)
    cj, c1, e = (ca.SX.sym(s, n) for s in ("cj", "c1", "e"))
    p = ca.SX.sym("p")
    gs = {**g, "ilc_p": p}
    f = ca.Function("f", [cj, c1, e, p], [ilc_update(casadi_ops(), ps, gs, cj, c1, e, 2)])
    rng = np.random.default_rng(1)
    vals = [rng.normal(size=n) for _ in range(3)]
    got = np.array(f(*vals, 0.5)).ravel()
    np.testing.assert_allclose(got, ilc_update(NUMPY, ps, g, *vals, 2), rtol=1e-13, atol=1e-13)


@pytest.mark.parametrize("forget", ["paper", "const", "none"])
@pytest.mark.parametrize("q", [0.0, 2.0])
def test_the_graphs_update_function_is_the_inline_update_bit_for_bit(forget, q):
    # the unrolled ILC graph calls one Function per trial instead of building the update
    # inline: the same operations, so the same numbers, with symbolic or numeric gains
    import casadi as ca

    from fsmtune.sim.graph import _update_function

    n = 12
    ps = _ps(forget, ilc_p=0.5, ilc_gamma=1e-4, ilc_lead=3.0, ilc_q_halfwidth=q, ilc_forget_phi=0.01)
    mx = casadi_ops()
    p = ca.MX.sym("p")
    g = {**_derived(ps), "ilc_p": p}
    from fsmtune.controllers.ilc import ilc_gains

    g = ilc_gains(mx, ps, g)
    cj, c1, e = (ca.MX.sym(s, n) for s in ("cj", "c1", "e"))
    upd = _update_function(mx, ps, g, n)
    assert upd.__name__ == "call"  # the Function, not the inline fallback
    rng = np.random.default_rng(3)
    vals = [rng.normal(size=n) for _ in range(3)]
    for j in (1, 2, 5):
        f_fn = ca.Function("a", [cj, c1, e, p], [upd(cj, c1, e, j)])
        f_in = ca.Function("b", [cj, c1, e, p], [ilc_update(mx, ps, g, cj, c1, e, j)])
        a, b = np.array(f_fn(*vals, 0.37)), np.array(f_in(*vals, 0.37))
        assert np.array_equal(a, b)


class ToyLoop:
    """A stable closed loop  x[t+1] = p·x[t] + b·(a[t] + r[t])  measured as  y[t] = x[t]
    (serial-like: the learned signal enters with the reference); e = r − y. The response of y to
    a unit a[t] starts at t+1: g[n] = b·p^(n−1) for n >= 1."""

    def __init__(self, p=0.6, b=0.4, n=20):
        self.p, self.b, self.n = p, b, n

    def impulse(self):
        g = np.zeros(self.n)
        for k in range(1, 60 * self.n):
            g[k % self.n] += self.b * self.p ** (k - 1)
        return g

    def trials(self, ps, n_trials):
        g = _derived(ps)
        n = self.n
        t = np.arange(n)
        r = np.sin(2 * np.pi * t / n) + 0.5 * np.cos(6 * np.pi * t / n)
        c = np.zeros(n)
        c1 = c.copy()
        x = 0.0
        rms = []
        for j in range(1, n_trials + 1):
            e = np.zeros(n)
            for k in range(n):  # one controller call per sample, back-to-back trials
                a = c[ilc_index(k, n)]
                e[k] = r[k] - x
                x = self.p * x + self.b * (a + r[k])
            rms.append(math.sqrt(np.mean(e ** 2)))
            c = ilc_update(NUMPY, ps, g, c, c1, e, j)
        return np.array(rms)


@pytest.mark.parametrize("gains,converges", [
    ({"ilc_p": 1.0, "ilc_lead": 0.0}, True),     # L·G ≈ 1 at low frequency: ‖I − LG‖ = 0.75
    ({"ilc_p": 0.5, "ilc_lead": 0.0}, True),     # 0.875
    ({"ilc_p": 6.0, "ilc_lead": 0.0}, False),    # too much gain
    ({"ilc_p": 1.0, "ilc_lead": 6.0}, False),    # wrong lead: phase error beyond 90°
])
def test_convergence_norm_predicts_the_trials(gains, converges):
    toy = ToyLoop()
    ps = _ps("none", **gains)
    norm = ilc_convergence_norm(ps, _derived(ps), toy.impulse())
    rms = toy.trials(ps, 80)
    if converges:
        assert norm < 1.0
        assert rms[-1] < 1e-4 * rms[0]
        # monotone in the 2-norm once the start-up transient of the loop is gone
        assert np.all(np.diff(rms[3:]) <= 1e-12 + 1e-9 * rms[3:-1])
    else:
        assert norm > 1.2
        assert rms[-1] > 100 * rms[0]


def test_impulse_matrix_is_the_periodic_convolution():
    rng = np.random.default_rng(2)
    g, a = rng.normal(size=8), rng.normal(size=8)
    G = impulse_matrix(g)
    want = [sum(g[(t - tau) % 8] * a[tau] for tau in range(8)) for t in range(8)]
    np.testing.assert_allclose(G @ a, want)
    # the 2-norm of the circulant equals the largest |DFT| (what ilc_convergence_norm uses)
    ps = _ps("none", ilc_p=0.3, ilc_lead=2.0)
    gd = _derived(ps)
    M = q_matrix(gd, 8) @ (np.eye(8) - learning_matrix(ps, gd, 8) @ G)
    assert ilc_convergence_norm(ps, gd, g) == pytest.approx(np.linalg.norm(M, 2), rel=1e-12)
    f, lam = ilc_convergence_spectrum(ps, gd, g)
    assert f[1] == pytest.approx(1.0 / (8 * 1e-3)) and lam.max() == pytest.approx(np.linalg.norm(M, 2))
    # each DFT bin is an eigenvector of the trial map with eigenvalue λ_m
    m = 3
    v = np.exp(2j * np.pi * m * np.arange(8) / 8)
    assert np.abs(M @ v) == pytest.approx(lam[m] * np.abs(v))


def test_integrator_feed_forward_is_not_integrated():
    """Parallel ILC adds u_ff at the plant input: a constant u_ff with zero error gives a constant
    command u_ff (not a ramp), so the learned signal sees the process sensitivity."""
    ps = ParamSet("integrator", gains={"g": 0.34, "g2": 0.05, "k": 1.59})
    g = _derived(ps)
    x = ps.law.init_state(ps)
    for _ in range(5):
        x, u = ps.law.step(NUMPY, ps, g, x, 0.0, 0.0, 0.25)
        assert float(u) == 0.25


def test_structural_ilc_gains_must_be_integers():
    with pytest.raises(ValueError, match="ilc_lead"):  # refused when the set is made
        _ps("none", ilc_lead=1.5)
    ps = _ps("none")
    with pytest.raises(ValueError, match="ilc_lead"):  # and by the law, for gains given to it
        ilc_derive(NUMPY, ps, {**ps.gains, "ilc_lead": 1.5})
