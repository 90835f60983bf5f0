"""Plant fit: parameters recovered from FRFs made with known parameters (a grid of plants),
intervals that cover the truth, band/delay/weighting/mode options, PlantFit round trip."""
import itertools
import json
import math
import zlib
import time

import numpy as np
import pytest

from conftest import FULL
from fsmtune.data.frf import FRF, example_frf_path, read_frf, synthetic_frf
from fsmtune.identify.plant_fit import PlantFit, fit_plant
from fsmtune.plant import PlantModel, load_plant

ZETAS = (0.02, 0.05, 0.1, 0.3, 0.7, 1.0)
FN_HZ = (100.0, 300.0, 600.0, 1000.0, 2000.0)
DELAYS = (0.0, 0.5e-3, 1e-3, 2e-3)
NOISES = (0.01, 0.03)
GRIDS = ("log", "lin")
FULL_GRID = list(itertools.product(ZETAS, FN_HZ, DELAYS, NOISES, GRIDS))
#: the corners and middle of the grid, always run
REDUCED_GRID = list(itertools.product((0.02, 0.3, 1.0), (100.0, 2000.0), (0.0, 2e-3), (0.03,), GRIDS)) \
    + [(0.05, 600.0, 1e-3, 0.01, "log"), (0.7, 1000.0, 0.5e-3, 0.01, "lin")]


def grid_frequencies(fn_hz, grid, n=200):
    """The synthetic measurement band: fn/10 .. 5·fn, n points, log or linear spacing."""
    lo, hi = fn_hz / 10, 5 * fn_hz
    return np.geomspace(lo, hi, n) if grid == "log" else np.linspace(lo, hi, n)


def check_recovery(zeta, fn, tau, noise, grid, seed):
    truth = PlantModel(1.59, 2 * np.pi * fn, zeta, tau)
    frf = synthetic_frf(truth, grid_frequencies(fn, grid), noise, seed)
    p = fit_plant(frf).plant
    errs = {"k": abs(p.k / truth.k - 1), "wn": abs(p.wn_rad_s / truth.wn_rad_s - 1),
            "zeta_rel": abs(p.zeta / zeta - 1), "zeta_abs": abs(p.zeta - zeta),
            "delay_s": abs(p.delay_s - tau)}
    ok = (errs["k"] < 0.01 and errs["wn"] < 0.01 and (errs["zeta_rel"] < 0.03 or errs["zeta_abs"] < 0.005)
          and errs["delay_s"] < 10e-6)
    return ok, errs


@pytest.mark.parametrize("zeta,fn,tau,noise,grid", REDUCED_GRID)
def test_parameter_recovery_reduced_grid(zeta, fn, tau, noise, grid):
    ok, errs = check_recovery(zeta, fn, tau, noise, grid, seed=zlib.crc32(repr((zeta, fn, tau, grid)).encode()))
    assert ok, errs


@pytest.mark.long
def test_parameter_recovery_full_grid():
    """The grid: zeta 0.02..1, wn 2π·100..2π·2000, delay 0..2 ms, 1–3 % noise, log/lin.
    Reduced to a seeded sample of 16 cases unless FSMTUNE_FULL=1 (then all 480)."""
    cases = FULL_GRID
    if not FULL:
        rng = np.random.default_rng(2)
        cases = [FULL_GRID[i] for i in rng.choice(len(FULL_GRID), 16, replace=False)]
    failures = []
    for i, c in enumerate(cases):
        ok, errs = check_recovery(*c, seed=1000 + i)
        if not ok:
            failures.append((c, errs))
    # The tolerances sit at ~2.4 standard errors in the hardest corner (zeta = 1, linear grid,
    # 3 % noise: sd(k) = 0.42 %, unbiased), so over 480 noisy cases a rare miss is statistics,
    # not the fit: allow at most 1 % of cases, each within 1.5x of the tolerance.
    assert len(failures) <= len(cases) // 100, failures
    for c, e in failures:
        assert e["k"] < 0.015 and e["wn"] < 0.015 and e["delay_s"] < 15e-6, (c, e)
        assert e["zeta_rel"] < 0.045 or e["zeta_abs"] < 0.0075, (c, e)


# ---------------------------------------------------------------- well-damped plants with delay
# The single-mode fit's hard corner: a well-damped mode (zeta 0.7..1.2) with a delay, measured
# from far below its resonance up to 4..8x wn; the Levy scan alone then lands in the basin of a
# third of the delay and zeta ~1.5. Tolerances: k, wn 1.5 %; zeta 4 %; delay 15 us.
DAMPED_ZETAS = (0.05, 0.3, 0.7, 0.85, 1.0, 1.2)
DAMPED_FN = (100.0, 600.0, 2000.0)
DAMPED_TOPS = (4.0, 5.0, 8.0)            # upper end of the band / fn
DAMPED_LOWS = ("fn/10", "1Hz")          # lower end of the band
DAMPED_GRID = list(itertools.product(DAMPED_ZETAS, DAMPED_FN, DELAYS, DAMPED_TOPS, DAMPED_LOWS,
                                     NOISES, GRIDS))
DAMPED_SEEDS = 20


def damped_case(zeta, fn, tau, top, low, noise, grid, seed, tmp):
    """Fit one noisy log written to CSV (even seeds as mag_db, odd as linear mag) and read back;
    returns ``(ok, errors)``."""
    truth = PlantModel(1.59, 2 * np.pi * fn, zeta, tau)
    lo = fn / 10 if low == "fn/10" else 1.0
    f = np.geomspace(lo, top * fn, 200) if grid == "log" else np.linspace(lo, top * fn, 200)
    frf = synthetic_frf(truth, f, noise, seed)
    path = tmp / "frf.csv"
    if seed % 2 == 0:
        frf.write_csv(path)
    else:
        rows = [f"{a:.9g},{m:.9g},{p:.9g}" for a, m, p in
                zip(frf.f_hz, np.abs(frf.H), np.degrees(np.angle(frf.H)))]
        path.write_text("freq_hz,mag,phase_deg\n" + "\n".join(rows) + "\n")
    p = fit_plant(read_frf(path), n_modes=1).plant
    errs = {"k": abs(p.k / truth.k - 1), "wn": abs(p.wn_rad_s / truth.wn_rad_s - 1),
            "zeta_rel": abs(p.zeta / zeta - 1), "delay_s": abs(p.delay_s - tau)}
    ok = errs["k"] < 0.015 and errs["wn"] < 0.015 and errs["zeta_rel"] < 0.04 and errs["delay_s"] < 15e-6
    return ok, errs


def damped_seed(case, i):
    return zlib.crc32(repr((case, i)).encode())


def test_well_damped_delayed_plants_sampled(tmp_path):
    """A seeded sample of the grid, the blind spot's corner (zeta 0.85..1.2, delay >= 0.5 ms,
    3 % noise, from 1 Hz) weighted in; every one must pass."""
    rng = np.random.default_rng(12)
    corner = [c for c in DAMPED_GRID if c[0] >= 0.85 and c[2] >= 0.5e-3 and c[4] == "1Hz"
              and c[5] == 0.03]
    cases = [corner[i] for i in rng.choice(len(corner), 12, replace=False)]
    cases += [DAMPED_GRID[i] for i in rng.choice(len(DAMPED_GRID), 8, replace=False)]
    failures = []
    for c in cases:
        for i in range(2):
            ok, errs = damped_case(*c, damped_seed(c, i), tmp_path)
            if not ok:
                failures.append((c, i, errs))
    assert not failures, failures


@pytest.mark.parametrize("case,i", [
    ((0.3, 2000.0, 0.0005, 4.0, "1Hz", 0.03, "log"), 2),
    ((0.05, 2000.0, 0.0005, 4.0, "1Hz", 0.03, "log"), 0),
    ((0.05, 2000.0, 0.002, 4.0, "1Hz", 0.03, "log"), 2),
    ((0.85, 2000.0, 0.0005, 4.0, "1Hz", 0.03, "log"), 10),
])
def test_a_mode_far_above_the_centre_of_a_wide_log_band(case, i, tmp_path):
    """A 2 kHz mode in a 1 Hz - 8 kHz log at 3 % noise: the basin scan's linear fits start from
    a mode at the band's geometric mean (~90 Hz) and need about six iterations to reach it; with
    four the right delay's basin was missed and the fit ended at rms ~0.85 (these four noise
    seeds of the grid failed)."""
    ok, errs = damped_case(*case, damped_seed(case, i), tmp_path)
    assert ok, errs


@pytest.mark.long
@pytest.mark.skipif(not FULL, reason="the whole grid (34560 fits) runs with FSMTUNE_FULL=1")
def test_well_damped_delayed_plants_full_grid(tmp_path):
    """The whole grid, DAMPED_SEEDS noise seeds per case: at least 99.5 % within tolerances."""
    n = 0
    failures = []
    for c in DAMPED_GRID:
        for i in range(DAMPED_SEEDS):
            ok, errs = damped_case(*c, damped_seed(c, i), tmp_path)
            n += 1
            if not ok:
                failures.append((c, i, errs))
    assert len(failures) <= 0.005 * n, (len(failures), n, failures[:20])


def test_noise_free_recovery_is_exact():
    truth = PlantModel(-0.7, 2 * np.pi * 450, 0.12, 1.3e-3)
    fit = fit_plant(synthetic_frf(truth, np.geomspace(20, 3000, 120)))
    p = fit.plant
    assert p.k == pytest.approx(truth.k, rel=1e-7)          # negative gain kept
    assert p.wn_rad_s == pytest.approx(truth.wn_rad_s, rel=1e-7)
    assert p.zeta == pytest.approx(truth.zeta, rel=1e-6)
    assert p.delay_s == pytest.approx(truth.delay_s, abs=1e-10)
    assert fit.metrics["rms_log_error"] < 1e-6


def test_intervals_cover_the_truth_about_95_percent():
    truth = PlantModel(1.59, 2 * np.pi * 600, 0.4, 1e-3)
    f = np.geomspace(30, 3000, 80)
    hits = {n: 0 for n in ("k", "wn_rad_s", "zeta", "delay_s")}
    n_runs = 40
    for seed in range(n_runs):
        fit = fit_plant(synthetic_frf(truth, f, 0.02, seed))
        for n in hits:
            lo, hi = fit.ci95[n]
            hits[n] += lo <= getattr(truth, n) <= hi
    for n, h in hits.items():
        assert 0.8 <= h / n_runs <= 1.0, (n, h)   # binomial(40, 0.95): P(< 32) ≈ 1e-3


def test_paper_example_fits_within_its_intervals():
    fit = fit_plant(read_frf(example_frf_path("paper")))
    truth = {"k": 1.59155, "wn_rad_s": 3768.29, "zeta": 0.800098, "delay_s": 1e-3}  # file header
    for n, v in truth.items():
        lo, hi = fit.ci95[n]
        assert lo <= v <= hi, (n, v, fit.ci95[n])
    assert fit.accepted and fit.metrics["weighting"] == "coherence"
    assert fit.plant.a0 == pytest.approx(1.42e7, rel=0.01)
    assert fit.plant.a1 == pytest.approx(6.03e3, rel=0.02)
    assert fit.plant.b == pytest.approx(2.26e7, rel=0.01)
    assert (fit.plant.input_unit, fit.plant.output_unit) == ("V", "urad")


def test_fit_time_under_100_ms():
    frf = read_frf(example_frf_path("paper"))
    fit_plant(frf)  # warm-up (scipy imports)
    times = []
    for _ in range(5):
        t = time.perf_counter()
        fit_plant(frf)
        times.append(time.perf_counter() - t)
    # the requirement is 100 ms; the best of 5 runs discounts other jobs on the 2 cores
    assert min(times) < 0.1, times


def test_no_delay_option_and_band():
    truth = PlantModel(2.0, 2 * np.pi * 400, 0.5, 0.0)
    frf = synthetic_frf(truth, np.geomspace(10, 4000, 150), 0.01, 4)
    fit = fit_plant(frf, fit_delay=False)
    assert fit.plant.delay_s == 0.0 and fit.ci95["delay_s"] == (0.0, 0.0)
    assert "fixed" in fit.ci95_note
    assert fit.plant.wn_rad_s == pytest.approx(truth.wn_rad_s, rel=0.01)
    band = fit_plant(frf, fmin_hz=50, fmax_hz=1000)
    lo, hi = band.metrics["freq_range_hz"]
    assert 50 <= lo and hi <= 1000
    assert band.metrics["n_points"] == int(np.sum((frf.f_hz >= 50) & (frf.f_hz <= 1000)))
    # a delayed plant fitted by one mode without delay is clearly worse than with it (with
    # modes chosen automatically, extra modes would mimic the delay's phase)
    delayed = synthetic_frf(truth.scaled(delay_add_s=0.5e-3), frf.f_hz, 0.01, 5)
    assert fit_plant(delayed, fit_delay=False, n_modes=1).metrics["rms_log_error"] > \
        10 * fit_plant(delayed, n_modes=1).metrics["rms_log_error"]


def test_flat_response_is_not_accepted():
    # a constant gain has no resonance: wn and zeta are not determined, whatever the rms error
    fit = fit_plant(FRF(2 * np.pi * np.geomspace(1, 100, 20), np.ones(20)))
    assert fit.metrics["rms_log_error"] < 0.01
    assert not fit.accepted and "not determined" in " ".join(fit.acceptance_issues)


def test_bad_options_raise_value_error():
    frf = synthetic_frf(PlantModel(1, 1000, 0.5), np.geomspace(10, 1000, 30))
    for bad in (0, 21, "many", 2.5, True):
        with pytest.raises(ValueError, match="n_modes"):
            fit_plant(frf, n_modes=bad)
    with pytest.raises(ValueError, match="weighting"):
        fit_plant(frf, weighting="bogus")
    with pytest.raises(ValueError, match="no coherence"):
        fit_plant(frf, weighting="coherence")
    with pytest.raises(ValueError, match="points in the band"):
        fit_plant(frf, fmin_hz=900, fmax_hz=1000)


def test_coherence_weighting_discounts_bad_points():
    truth = PlantModel(1.0, 2 * np.pi * 500, 0.3, 0.4e-3)
    f = np.geomspace(20, 2500, 160)
    base = synthetic_frf(truth, f, 0.01, 7)
    H = base.H.copy()
    coh = np.full(f.size, 0.999)
    bad = np.arange(5, f.size, 9)                  # every 9th point badly corrupted ...
    H[bad] *= 2.0 * np.exp(0.8j)
    coh[bad] = 0.05                                # ... and flagged by a low coherence
    frf = FRF(base.w_rad_s, H, coh)
    weighted = fit_plant(frf).plant
    plain = fit_plant(frf, weighting="none").plant
    assert weighted.wn_rad_s == pytest.approx(truth.wn_rad_s, rel=0.01)
    assert weighted.k == pytest.approx(truth.k, rel=0.01)
    assert abs(plain.k / truth.k - 1) > 3 * abs(weighted.k / truth.k - 1)


def test_two_modes_recovered_and_single_mode_stays_default():
    m1 = PlantModel(1.0, 2 * np.pi * 300, 0.1, 0.2e-3)
    fit0 = PlantFit(m1, {}, {}, extra_modes=({"k": 0.05, "wn_rad_s": 2 * np.pi * 1500, "zeta": 0.03},))
    frf = synthetic_frf(fit0, np.geomspace(20, 3000, 300), 0.01, 8)
    one = fit_plant(frf, n_modes=1)
    assert one.extra_modes == () and one.metrics["n_modes"] == 1 and not one.plant.is_modal
    two = fit_plant(frf, n_modes=2)
    assert len(two.extra_modes) == 1 and len(two.plant.modes) == 2
    # the dominant mode (largest |k|) gives wn, zeta; k is the low-frequency gain of both
    assert two.plant.wn_rad_s == pytest.approx(m1.wn_rad_s, rel=0.01)
    assert two.plant.zeta == pytest.approx(0.1, rel=0.03)
    assert two.plant.k == pytest.approx(1.05, rel=0.01)
    assert two.plant.modes[0][0] == pytest.approx(1.0, rel=0.01)
    assert two.plant.delay_s == pytest.approx(0.2e-3, abs=10e-6)
    e = two.extra_modes[0]
    assert e["wn_rad_s"] == pytest.approx(2 * np.pi * 1500, rel=0.01)
    assert e["k"] == pytest.approx(0.05, rel=0.05)
    assert two.metrics["rms_log_error"] < 0.5 * one.metrics["rms_log_error"]


def test_plant_fit_json_round_trip_and_load_plant(tmp_path):
    fit = fit_plant(read_frf(example_frf_path("paper")))
    d = fit.to_dict()
    for key in ("schema", "version", "k", "wn_rad_s", "zeta", "delay_s", "a0", "a1", "b", "ci95",
                "fit", "units", "source"):
        assert key in d
    assert d["schema"] == "fsmtune.plant/1"
    assert set(d["ci95"]) == {"k", "wn_rad_s", "zeta", "delay_s"}
    assert set(d["fit"]) >= {"rms_log_error", "n_points", "freq_range_hz"}
    assert d["source"]["file"] == "paper_plant_frf.csv" and len(d["source"]["sha256"]) == 64
    text = json.dumps(d, allow_nan=False)
    back = PlantFit.from_dict(json.loads(text))
    assert back.plant == fit.plant
    assert json.loads(json.dumps(back.to_dict())) == json.loads(text)
    p = tmp_path / "plant.json"
    p.write_text(text)
    assert load_plant(p) == fit.plant
    with pytest.raises(Exception):
        fit.plant = None  # frozen


def test_fit_report_is_readable():
    fit = fit_plant(read_frf(example_frf_path("paper")))
    rep = fit.fit_report()
    assert "[[Variables]]" in rep and "95%" in rep and "accepted" in rep
    assert f"{fit.plant.k:.6g}" in rep and "paper_plant_frf.csv" in rep


def test_real_fsm_channel_what_fits_and_what_does_not():
    """CubeSpec G11 (real, several resonances). One mode over the whole band does not fit; below
    the first resonance one mode fits (static gain, delay); three modes fit up to 1.1 kHz."""
    frf = read_frf(example_frf_path("cubespec"))
    whole = fit_plant(frf, n_modes=1)
    assert not whole.accepted and whole.metrics["rms_log_error"] > 1.0
    assert any("rms log error" in i for i in whole.acceptance_issues)
    # below the first resonance the static gain and the delay are determined, the damping not:
    # the fit says so instead of passing a made-up zeta downstream
    low = fit_plant(frf, fmax_hz=500, n_modes=1)
    assert low.plant.k == pytest.approx(-2.7, rel=0.05)          # um/V, sign inversion
    assert low.ci95["k"][1] - low.ci95["k"][0] < 0.05
    assert 50e-6 < low.plant.delay_s < 250e-6
    assert not low.accepted and low.ci95["zeta"] is None
    assert any("zeta" in i for i in low.acceptance_issues)
    three = fit_plant(frf, fmax_hz=1100, n_modes=3)
    assert three.accepted
    found = sorted(m[1] for m in three.plant.all_modes)
    np.testing.assert_allclose(np.array(found) / (2 * math.pi), [638, 811, 1000], rtol=0.02)
