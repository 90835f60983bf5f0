"""The exact gradient of the analytic tuning objective (fsmtune.tune.analytic.LinearProblem) and
of the steady-state terms it is built on (fsmtune.sim.steady.steady_state_vjp)."""
from dataclasses import replace
import math

import numpy as np
import pytest

from fsmtune.plant import PAPER_PLANT
from fsmtune.sim.scenarios import Sine, paper_table1
from fsmtune.sim.steady import h2_squared, steady_state_terms, steady_state_vjp
from fsmtune.tune.acceptance import _COST_VARIANTS, RMSE_RATIO_MAX, robustness_variants
from fsmtune.tune.analytic import LinearProblem
from fsmtune.tune.space import feedback_spaces
from fsmtune.tune.tuner import _lin_variants


def _problem(kind, ratio_max=RMSE_RATIO_MAX, rate_weight=1e-4):
    scs = paper_table1()
    ts, D = scs[0].ts_s, scs[0].delay_frames
    sp = feedback_spaces(kind, PAPER_PLANT, ts)[0]
    cv = [v for v in robustness_variants(PAPER_PLANT, scs) if v[0] in _COST_VARIANTS]
    return LinearProblem(PAPER_PLANT, sp, scs, ts_s=ts, delay_frames=D,
                         variants=_lin_variants(PAPER_PLANT, D), cost_variants=cv,
                         ratio_max=ratio_max, rate_weight=rate_weight)


def _points(pr, n, seed, want=None):
    """``n`` unit points where the objective is finite (and ``want(x)`` holds), away from the
    bounds so that a central difference stays inside."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(4000):
        x = rng.uniform(0.05, 0.95, pr.space.dim)
        if math.isfinite(pr.violation(x)) and math.isfinite(pr._cost2(x)[1]) and (want is None or want(x)):
            out.append(x)
            if len(out) == n:
                return out
    raise AssertionError(f"only {len(out)} usable points")


def _central(fun, x, h=1e-6):
    return np.array([(fun(x + h * e) - fun(x - h * e)) / (2 * h) for e in np.eye(len(x))])


@pytest.fixture(scope="module", params=["pid", "integrator"])
def problem(request):
    return _problem(request.param)


def test_smooth_gradient_matches_central_differences(problem):
    pr = problem
    for x in _points(pr, 6, seed=3):
        f, g = pr._cost_grad(x)
        # the value is the cost's, bit for bit
        assert f == pr._cost2(x)[1]
        num = _central(lambda y: pr._cost2(y)[1], x)
        assert np.all(np.abs(num) > 0)
        np.testing.assert_allclose(g, num, rtol=1e-5, atol=1e-6 * np.abs(num).max())


@pytest.mark.parametrize("kind", ["pid", "integrator"])
def test_rate_term_gradient_matches_central_differences(kind):
    # the default rate weight moves the gradient by ~1e-7 relative: weigh Δu² so that its path
    # (the command row, the previous-command state of the H2 term) shows
    pr = _problem(kind, rate_weight=1.0)
    for x in _points(pr, 4, seed=9):
        f, g = pr._cost_grad(x)
        num = _central(lambda y: pr._cost2(y)[1], x)
        np.testing.assert_allclose(g, num, rtol=1e-5, atol=1e-6 * np.abs(num).max())


@pytest.mark.parametrize("kind", ["pid", "integrator"])
def test_robust_penalty_gradient_matches_central_differences(kind):
    # a tight ratio makes the robust-ratio penalty active nearly everywhere
    pr = _problem(kind, ratio_max=1.0)

    def active(x):
        J, f = pr._cost2(x)
        return f - math.log(J) > 1e-3

    for x in _points(pr, 4, seed=5, want=active):
        f, g = pr._cost_grad(x)
        num = _central(lambda y: pr._cost2(y)[1], x)
        np.testing.assert_allclose(g, num, rtol=1e-5, atol=1e-6 * np.abs(num).max())


def test_objective_gradient_with_active_constraint(problem):
    # where the constraint penalty is active its forward differences (truncation ~1e-6·|∇g|²
    # in objective units) join the exact part
    pr = problem
    pts = _points(pr, 3, seed=7, want=lambda x: 1e-6 < pr.violation(x) < 1e-2)
    for x in pts:
        f, g = pr.objective_grad(x)
        assert f == pr.objective(x)
        num = _central(pr.objective, x, h=1e-7)
        np.testing.assert_allclose(g, num, rtol=1e-4, atol=1e-4 * np.abs(num).max())


def test_objective_gradient_unusable_point_is_flat():
    pr = _problem("pid")
    x = np.ones(pr.space.dim)  # the largest gains: the linear loop is unstable
    f, g = pr.objective_grad(x)
    assert f == pr.objective(x) and f > 40.0
    assert np.all(g == 0)


def _random_loop(rng, n=6):
    A = rng.normal(size=(n, n))
    A *= 0.9 / np.abs(np.linalg.eigvals(A)).max()
    B = rng.normal(size=(n, 3))
    C = rng.normal(size=(3, n))
    D = rng.normal(size=(3, 3))
    return A, B, C, D


def _scenarios():
    sc = paper_table1()[1]
    # a constant and two sines on one, noise on both
    return (replace(sc, beam=(Sine(0.7, 0.0), Sine(2.0, 35.0), Sine(1.5, 210.0))),
            replace(sc, beam=(Sine(3.0, 80.0),), noise_rms=0.4))


def test_steady_state_vjp_matches_central_differences():
    rng = np.random.default_rng(0)
    scs = _scenarios()
    for _ in range(5):
        mats = _random_loop(rng)
        terms, vjp = steady_state_vjp(*mats, scs)
        assert terms == steady_state_terms(*mats, scs)
        ge, gd = rng.normal(size=2), rng.normal(size=2)
        bars = vjp(ge, gd)
        for b, m in zip(bars, mats):
            assert b.shape == m.shape
        # the unused column of B and row of C, D get no gradient
        assert np.all(bars[1][:, 1:] == 0) and np.all(bars[2][1] == 0) and np.all(bars[3][1:2] == 0)

        def L(t, dirs):
            out = steady_state_terms(*(m + t * d for m, d in zip(mats, dirs)), scs)
            return sum(a * e + c * u for a, c, (e, u) in zip(ge, gd, out))

        dirs = [rng.normal(size=m.shape) for m in mats]
        h = 1e-6
        num = (L(h, dirs) - L(-h, dirs)) / (2 * h)
        an = sum(float(np.sum(b * d)) for b, d in zip(bars, dirs))
        assert an == pytest.approx(num, rel=1e-6)


def test_h2_squared_is_the_impulse_response_energy():
    rng = np.random.default_rng(1)
    A, B, C, D = _random_loop(rng, 5)
    b, c, d = B[:, 0], C[:2], D[:2, 0]
    h = [d]
    x = b.copy()
    for _ in range(3000):  # radius 0.9: 0.9^3000 is nothing
        h.append(c @ x)
        x = A @ x
    ref = np.sum(np.square(h), axis=0)
    np.testing.assert_allclose(h2_squared(A, b, c, d), ref, rtol=1e-11)
    assert h2_squared(A, b, c[0], d[0]) == pytest.approx(ref[0], rel=1e-11)


def test_h2_squared_at_the_stability_edge_is_inf():
    A = np.diag([1.0, 0.5])  # λ·λ = 1: the Lyapunov system is singular
    assert h2_squared(A, [1.0, 1.0], [1.0, 0.0], 0.0) == math.inf


def test_constraint_jacobian_matches_central_differences(problem):
    # the |S| rows are exact (the controller's tangents through the resolvent); a radius row is
    # a forward difference where it is active and zero at its slack
    pr = problem
    n_active = 0
    for x in _points(pr, 6, seed=3):
        m = pr.margins(x)
        jac = pr.margins_jac(x)
        assert jac.shape == (m.size, pr.space.dim)
        num = np.array([(pr.margins(x + 1e-7 * e) - pr.margins(x - 1e-7 * e)) / 2e-7
                        for e in np.eye(pr.space.dim)]).T
        n_s = pr.checks.sensitivity(pr.space.from_unit(x)).size
        assert np.abs(num[:n_s]).max() > 0.1
        np.testing.assert_allclose(jac[:n_s], num[:n_s], rtol=1e-5, atol=1e-6 * np.abs(num[:n_s]).max())
        slack = m[n_s:] >= 0.005
        assert np.all(jac[n_s:][slack] == 0)
        n_active += int(np.sum(~slack))
        np.testing.assert_allclose(jac[n_s:][~slack], num[n_s:][~slack], rtol=1e-4, atol=1e-5)
    assert n_active > 0


def test_constraint_jacobian_on_a_measured_frf_covers_the_data_rows():
    scs = paper_table1()
    ts, D = scs[0].ts_s, scs[0].delay_frames
    w = np.logspace(np.log10(2 * np.pi * 5), np.log10(2 * np.pi * 480), 60)
    s = 1j * w
    pl = PAPER_PLANT
    H = pl.k * pl.wn_rad_s ** 2 / (s ** 2 + 2 * pl.zeta * pl.wn_rad_s * s + pl.wn_rad_s ** 2)
    H = H * np.exp(-s * pl.delay_s) * (1 + 0.05 * np.sin(w / 300.0))
    mp = pl.with_measurement(w, H)
    sp = feedback_spaces("pid", pl, ts)[0]
    pr = LinearProblem(mp, sp, scs, ts_s=ts, delay_frames=D)
    x = _points(pr, 1, seed=4)[0]
    jac = pr.margins_jac(x)
    num = np.array([(pr.margins(x + 1e-7 * e) - pr.margins(x - 1e-7 * e)) / 2e-7
                    for e in np.eye(pr.space.dim)]).T
    n_grid = pr.checks.sensitivity(pr.space.from_unit(x)).size
    n_data = pr.checks.data_sensitivity(pr.space.from_unit(x)).size
    assert jac.shape[0] == n_grid + n_data + 1
    rows = slice(n_grid, n_grid + n_data)
    assert np.abs(num[rows]).max() > 0.1
    np.testing.assert_allclose(jac[rows], num[rows], rtol=1e-5, atol=1e-6 * np.abs(num[rows]).max())
