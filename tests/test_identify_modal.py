"""Modal identification with the automatic number of modes (docs/model.md#plant-identification):
synthetic multi-mode plants recovered with the right order, no over-fitting, flagged modes
dropped, the covariance in plant.json, and the real CubeSpec channel."""
import json
import math

import numpy as np
import pytest

from fsmtune.data.frf import example_frf_path, read_frf, synthetic_frf
from fsmtune.identify.plant_fit import PlantFit, fit_plant
from fsmtune.plant import PlantModel

TWO_PI = 2 * math.pi


def modal(modes_hz, delay_s=0.0, d=0.0):
    return PlantModel.modal([(k, TWO_PI * f, z) for k, f, z in modes_hz], delay_s, d)


def assert_modes(fit, truth, rtol_wn=0.01, rtol_k=0.03, rtol_z=0.08):
    got = sorted(fit.plant.all_modes, key=lambda m: m[1])
    want = sorted(truth.all_modes, key=lambda m: m[1])
    assert len(got) == len(want), (got, want)
    for g, t in zip(got, want):
        assert g[1] == pytest.approx(t[1], rel=rtol_wn), (g, t)
        assert g[0] == pytest.approx(t[0], rel=rtol_k), (g, t)
        assert g[2] == pytest.approx(t[2], rel=rtol_z), (g, t)


def test_three_modes_with_delay_recovered_and_order_chosen():
    truth = modal([(1.0, 300, 0.05), (-0.3, 900, 0.02), (0.2, 1800, 0.03)], 0.3e-3)
    fit = fit_plant(synthetic_frf(truth, np.geomspace(20, 3000, 400), 0.01, 31), n_modes="auto")
    assert fit.metrics["n_modes"] == 3, fit.metrics["order"]
    assert_modes(fit, truth)
    assert fit.plant.delay_s == pytest.approx(0.3e-3, abs=5e-6)
    assert fit.plant.k == pytest.approx(truth.k, rel=0.02)
    assert fit.plant.wn_rad_s == pytest.approx(TWO_PI * 300, rel=0.01)  # dominant: largest |k|


@pytest.mark.parametrize("seed", [1, 2, 3, 4, 5])
def test_five_modes_recovered_with_the_right_order(seed):
    # the single-mode fit's delay (~470 us) is far from the truth: the vector-fitting start
    # has its own delay search
    truth = modal([(1.0, 250, 0.04), (-0.2, 600, 0.02), (0.15, 1100, 0.03), (-0.1, 1700, 0.015),
                   (0.08, 2500, 0.02)], 0.15e-3)
    fit = fit_plant(synthetic_frf(truth, np.geomspace(20, 3500, 600), 0.01, seed))
    assert fit.metrics["n_modes"] == 5, fit.metrics["order"]
    assert_modes(fit, truth, rtol_z=0.05)
    assert fit.plant.delay_s == pytest.approx(0.15e-3, abs=2e-6)
    assert fit.metrics["rms_log_error"] < 0.0105  # the noise: 0.01


def test_two_mode_log_is_not_over_fitted():
    truth = modal([(1.0, 400, 0.1), (0.1, 1500, 0.03)], 0.2e-3)
    for seed in (1, 2, 3):
        fit = fit_plant(synthetic_frf(truth, np.geomspace(30, 3000, 300), 0.02, seed), n_modes="auto")
        assert fit.metrics["n_modes"] == 2, (seed, fit.metrics["order"])


def test_single_mode_log_keeps_the_single_mode_result():
    truth = PlantModel(1.59, TWO_PI * 600, 0.3, 1e-3)
    frf = synthetic_frf(truth, np.geomspace(60, 3000, 200), 0.02, 5)
    auto, one = fit_plant(frf, n_modes="auto"), fit_plant(frf, n_modes=1)
    assert auto.plant == one.plant and not auto.plant.is_modal
    assert auto.ci95 == one.ci95


def test_paper_log_stops_at_one_mode_with_todays_numbers():
    frf = read_frf(example_frf_path("paper"))
    auto, one = fit_plant(frf), fit_plant(frf, n_modes=1)  # auto is the default
    assert auto.options["n_modes"] == "auto"
    assert auto.metrics["order"]["history"][-1]["stop"] == "residual at the noise level"
    assert auto.plant == one.plant and not auto.plant.is_modal and auto.ci95 == one.ci95
    # the single-mode fit's numbers, as before the modal fit existed
    assert one.plant.k == pytest.approx(1.5916423458522344, rel=1e-9)
    assert one.plant.wn_rad_s == pytest.approx(3770.511864168591, rel=1e-9)
    assert one.plant.zeta == pytest.approx(0.8012111422300444, rel=1e-9)
    assert one.plant.delay_s == pytest.approx(0.0010000705109597398, rel=1e-9)


def test_cubespec_whole_band_meets_the_target():
    """The real channel, 0.8-3000 Hz, 7 resonances and an anti-resonance: complex log rms
    <= 0.15 (its noise level is ~0.12), every mode with a standard error."""
    frf = read_frf(example_frf_path("cubespec"))
    fit = fit_plant(frf)
    assert fit.metrics["rms_log_error"] <= 0.15, fit.metrics["order"]["history"]
    assert 8 <= fit.metrics["n_modes"] <= 18
    # accepted, with the 1 kHz resonance as the design mode: not one of a pair of modes that
    # nearly cancel (their gains are large only against each other, their damping undetermined)
    assert fit.accepted, fit.acceptance_issues
    assert 950 < fit.plant.wn_rad_s / (2 * np.pi) < 1050 and 0.01 < fit.plant.zeta < 0.05
    for m in fit.plant.all_modes:
        assert 1e-4 < m[2] < 20 and frf.w_rad_s[0] / 20 < m[1] < frf.w_rad_s[-1] * 20
    se = fit.standard_errors
    for i in range(1, fit.metrics["n_modes"] + 1):
        assert se[f"wn_rad_s[{i}]"] > 0 and se[f"k[{i}]"] > 0
    low = fit_plant(frf, fmax_hz=1100)
    assert low.metrics["rms_log_error"] < 0.15 and 3 <= low.metrics["n_modes"] <= 8


@pytest.mark.parametrize("seed,eps", [(5, 1e-9), (11, 1e-9), (118, 1e-7)])
def test_cubespec_fit_holds_on_a_rounding_level_perturbation(seed, eps):
    """The channel times ``1 + eps·n``: the same target. Seed 5 once ended at 7 modes and
    0.486 (the final refinement walked into cancelling pairs and dropping them cascaded),
    seed 11 at 11 modes and 0.162 (one order's starts all ended worse than the order before,
    and the scan grew the worse fit until its patience ran out), seed 118 at 11 modes and
    0.183 (the scan stalled near 0.19, and its best fit, of a flagged order, was no
    candidate)."""
    import dataclasses

    frf = read_frf(example_frf_path("cubespec"))
    noise = 1 + eps * np.random.default_rng(seed).standard_normal(frf.n)
    fit = fit_plant(dataclasses.replace(frf, H=frf.H * noise))
    assert fit.metrics["rms_log_error"] <= 0.15, fit.metrics["order"]["history"]
    assert fit.metrics["n_modes"] >= 12


def test_cancelling_and_bound_modes_are_dropped():
    # below the first resonance extra modes have nothing to fit: they cancel or sit on a bound
    frf = read_frf(example_frf_path("cubespec"))
    fit = fit_plant(frf, fmax_hz=500, n_modes=3)
    assert fit.metrics["n_modes"] < 3
    assert fit.metrics["order"]["dropped"]
    for m in fit.plant.all_modes:
        assert 1e-4 < m[2] < 20


def test_covariance_round_trips_through_the_plant_document():
    truth = modal([(1.0, 300, 0.1), (0.05, 1500, 0.03)], 0.2e-3)
    fit = fit_plant(synthetic_frf(truth, np.geomspace(20, 3000, 300), 0.01, 8), n_modes=2)
    assert_modes(fit, truth, rtol_k=0.05)
    cov = fit.covariance
    names = cov["names"]
    assert names[0] == "delay_s" and "k[1]" in names and "zeta[2]" in names
    m = np.asarray(cov["matrix"])
    assert m.shape == (len(names), len(names)) and np.allclose(m, m.T)
    assert np.all(np.linalg.eigvalsh(m) > 0)
    se = fit.standard_errors
    assert 0 < se["wn_rad_s[1]"] < 0.01 * TWO_PI * 300 and 0 < se["feedthrough" if "feedthrough" in se else "k[2]"]
    back = PlantFit.from_dict(json.loads(json.dumps(fit.to_dict(), allow_nan=False)))
    assert back.covariance["names"] == names
    np.testing.assert_allclose(back.covariance["matrix"], m, rtol=0, atol=0)
    assert back.plant == fit.plant
    np.testing.assert_allclose(back.freqresp(TWO_PI * np.array([100.0, 900.0])),
                               fit.freqresp(TWO_PI * np.array([100.0, 900.0])))


# ---------------------------------------------------------------- the refinement's numerics

def _problem(fit_delay, feedthrough, seed=0):
    from fsmtune.identify.plant_fit_modal import ModalProblem

    rng = np.random.default_rng(seed)
    w = np.geomspace(20.0, 2e4, 300)
    truth = modal([(1.0, 300, 0.05), (-0.3, 900, 0.02), (0.2, 1800, 0.03)], 0.2e-3, 0.05)
    H = truth.freqresp(w) * np.exp(0.05 * rng.standard_normal(w.size)
                                    + 0.05j * rng.standard_normal(w.size))
    prob = ModalProblem(w, H, rng.uniform(0.5, 2.0, w.size), fit_delay, feedthrough)
    x = prob.pack(0.25e-3, [(0.9, TWO_PI * 310, 0.06), (-0.25, TWO_PI * 880, 0.03),
                            (0.15, TWO_PI * 1850, 0.02)], 0.03)
    return prob, x


@pytest.mark.parametrize("fit_delay,feedthrough", [(True, True), (False, False), (True, False)])
def test_modal_jacobian_and_normal_equations_match_their_definitions(fit_delay, feedthrough):
    """The analytic Jacobian against central differences of the residual, and the normal
    equations (formed from the grouped complex rows, a subset of parameters free) against
    the products of the real-stacked matrices."""
    prob, x = _problem(fit_delay, feedthrough)
    r = prob.residual(x)
    J = prob.jac(x)
    assert J.shape == (r.size, x.size)
    for j in range(x.size):
        h = 1e-6 * max(1.0, abs(x[j]))
        xp, xm = x.copy(), x.copy()
        xp[j] += h
        xm[j] -= h
        fd = (prob.residual(xp) - prob.residual(xm)) / (2 * h)
        np.testing.assert_allclose(J[:, j], fd, rtol=0, atol=1e-6 * np.abs(J[:, j]).max())
    pt = prob.point(x)
    assert pt.cost == pytest.approx(float(r @ r), rel=1e-12)
    A, g = prob.normal(pt)
    np.testing.assert_allclose(A, J.T @ J, rtol=1e-11, atol=1e-11 * np.abs(A).max())
    np.testing.assert_allclose(g, J.T @ r, rtol=1e-11, atol=1e-11 * np.abs(g).max())
    free = np.ones(x.size, dtype=bool)
    free[[1, x.size - 2]] = False
    A2, g2 = prob.normal(pt, free)
    np.testing.assert_allclose(A2, J[:, free].T @ J[:, free], rtol=1e-11,
                               atol=1e-11 * np.abs(A2).max())
    np.testing.assert_allclose(g2, J[:, free].T @ r, rtol=1e-11, atol=1e-11 * np.abs(g2).max())


def test_vector_fit_finds_the_poles_of_an_exact_rational_response():
    from fsmtune.identify.plant_fit_vf import start, vector_fit_poles

    truth = modal([(1.0, 300, 0.05), (-0.3, 900, 0.02), (0.2, 1800, 0.03)])
    w = np.geomspace(20.0, 3000.0, 400) * TWO_PI
    F = truth.freqresp(w)
    q = 1.0 / np.abs(F)
    poles = vector_fit_poles(w, F, q, 3)
    want = [TWO_PI * f * (-z + 1j * math.sqrt(1 - z * z)) for f, z in ((300, 0.05), (900, 0.02),
                                                                        (1800, 0.03))]
    np.testing.assert_allclose(np.sort_complex(poles), np.sort_complex(want), rtol=1e-8)
    modes, d = start(w, F, q, 0.0, 3, w[0] / 20, w[-1] * 20)
    got = sorted(modes, key=lambda m: m[1])
    for (k, wn, z), (kt, wt, zt) in zip(got, sorted(truth.all_modes, key=lambda m: m[1])):
        assert (k, wn, z) == pytest.approx((kt, wt, zt), rel=1e-7)
    assert abs(d) < 1e-8


def test_threaded_scan_gives_the_serial_result_and_a_cancelled_problem_stops(monkeypatch):
    """The scan's starts and the second checks run in threads: the fit is the same bits as
    with one thread; a problem copy has its own cancel flag."""
    import fsmtune.identify.plant_fit_modal as pm

    truth = modal([(1.0, 300, 0.05), (-0.3, 900, 0.02), (0.2, 1800, 0.03)], 0.1e-3)
    frf = synthetic_frf(truth, np.geomspace(20, 3000, 300), 0.01, 3)
    two = fit_plant(frf)
    monkeypatch.setattr(pm, "_SCAN_THREADS", 1)
    one = fit_plant(frf)
    assert len(two.plant.all_modes) >= 3
    assert two.plant.all_modes == one.plant.all_modes and two.plant == one.plant
    prob, x = _problem(True, True)
    other = prob.copy()
    other.cancelled = True
    assert prob.point(x).cost > 0
    with pytest.raises(pm._Cancelled):
        other.point(x)


def test_levenberg_marquardt_stop_callback_ends_the_iteration():
    from fsmtune.identify.plant_fit_modal import _STOP_EVERY, levenberg_marquardt

    prob, _ = _problem(True, True)
    x = prob.pack(0.0, [(0.5, TWO_PI * 200, 0.3), (-0.1, TWO_PI * 1200, 0.1),
                        (0.1, TWO_PI * 2500, 0.1)], 0.0)  # far: many steps to go
    lo, hi = prob.bounds(x, 2e-3)
    seen = []

    def stop(xx):
        seen.append(xx.copy())
        return True

    x1, cost1, conv1, it1 = levenberg_marquardt(prob, x, lo, hi, max_iter=100, ftol=0.0,
                                                stop=stop)
    assert it1 == _STOP_EVERY and not conv1 and len(seen) == 1
    np.testing.assert_array_equal(seen[0], x1)
    x2, cost2, conv2, it2 = levenberg_marquardt(prob, x, lo, hi, max_iter=_STOP_EVERY, ftol=0.0)
    np.testing.assert_array_equal(x1, x2)  # the same steps up to the stop
    assert cost1 == cost2 < float(prob.residual(x) @ prob.residual(x))


def test_levenberg_marquardt_continued_takes_the_steps_of_one_run():
    """The scan's race runs every start a few steps and continues the leaders: a continued
    run must end where one uninterrupted run ends."""
    from fsmtune.identify.plant_fit_modal import _LM

    prob, _ = _problem(True, True)
    x = prob.pack(0.0, [(0.5, TWO_PI * 200, 0.3), (-0.1, TWO_PI * 1200, 0.1),
                        (0.1, TWO_PI * 2500, 0.1)], 0.0)
    lo, hi = prob.bounds(x, 2e-3)
    one = _LM(prob, x, lo, hi).run(25, 1e-7)
    part = _LM(prob, x, lo, hi).run(3, 1e-7)
    assert part.it == 3 and part.cost > one.cost
    part.run(25, 1e-7)
    assert part.it == one.it > 3
    np.testing.assert_array_equal(part.x, one.x)
    assert part.cost == one.cost and part.converged == one.converged
