"""FRF from a time-domain log: period averaging for periodic excitation, H1/Welch otherwise,
checked against the exact discrete-time response of a simulated plant."""
import numpy as np
import pytest
from scipy.signal import chirp, cont2discrete, freqz, lfilter

from fsmtune.data.frf import load_frf_log
from fsmtune.data.frf_estimate import detect_period, estimate_frf
from fsmtune.data.timeseries import TimeSeries
from fsmtune.errors import InputError
from fsmtune.identify.plant_fit import fit_plant
from fsmtune.plant import PAPER_PLANT

FS = 20000.0
DELAY_SAMPLES = 20  # 1 ms


def _plant_filter():
    num, den, _ = cont2discrete(([PAPER_PLANT.b], [1, PAPER_PLANT.a1, PAPER_PLANT.a0]), 1 / FS, "zoh")
    return num.ravel(), den


def _simulate(u, noise=0.0, seed=0):
    num, den = _plant_filter()
    y = lfilter(num, den, u)
    y = np.concatenate([np.zeros(DELAY_SAMPLES), y[:-DELAY_SAMPLES]])
    return y + noise * np.random.default_rng(seed).standard_normal(y.size)


def _multisine(period=2048, n_periods=4, bins=300, seed=1):
    rng = np.random.default_rng(seed)
    n = np.arange(period)
    k = np.arange(1, bins + 1)
    u1 = np.cos(2 * np.pi * np.outer(n, k) / period + rng.uniform(0, 2 * np.pi, k.size)).sum(axis=1)
    return np.tile(u1 / u1.std(), n_periods)


def _truth(f_hz):
    num, den = _plant_filter()
    _, h = freqz(num, den, worN=2 * np.pi * f_hz / FS)
    return h * np.exp(-2j * np.pi * f_hz / FS * DELAY_SAMPLES)


def test_detect_period():
    u = _multisine(period=1000, n_periods=3)
    assert detect_period(u) == 1000
    assert detect_period(np.random.default_rng(0).standard_normal(5000)) is None


def test_period_averaging_is_exact_on_noise_free_steady_state():
    u = _multisine()
    frf = estimate_frf(TimeSeries(np.arange(u.size) / FS, u, _simulate(u)))
    assert frf.summary["method"] == "period averaging"
    assert frf.summary["period_samples"] == 2048 and frf.summary["periods_used"] == 3
    assert frf.n == 300
    np.testing.assert_allclose(frf.f_hz, np.arange(1, 301) * FS / 2048)
    # after the dropped transient period the response is periodic: exact to rounding
    np.testing.assert_allclose(frf.H, _truth(frf.f_hz), rtol=1e-6)
    assert np.all(frf.coherence > 0.999999)


def test_period_averaging_with_noise_then_fit():
    u = _multisine(n_periods=6)
    frf = estimate_frf(TimeSeries(np.arange(u.size) / FS, u, _simulate(u, noise=0.02)))
    err = np.abs(frf.H / _truth(frf.f_hz) - 1)
    assert np.median(err) < 0.03 and frf.coherence.min() < 1.0  # additive noise: worst at high f
    p = fit_plant(frf).plant
    # ZOH sampling adds half a sample (25 us) of delay and a slight sinc roll-off
    assert p.delay_s == pytest.approx(1e-3 + 0.5 / FS, abs=10e-6)
    assert p.k == pytest.approx(PAPER_PLANT.k, rel=0.01)
    assert p.wn_rad_s == pytest.approx(PAPER_PLANT.wn_rad_s, rel=0.01)
    assert p.zeta == pytest.approx(PAPER_PLANT.zeta, rel=0.03)


def test_sine_sweep_uses_h1_welch_with_coherence():
    t = np.arange(int(2.0 * FS)) / FS
    u = chirp(t, 5, t[-1], 3000, method="logarithmic")
    frf = estimate_frf(TimeSeries(t, u, _simulate(u, noise=0.01)))
    assert frf.summary["method"] == "H1 (Welch)"
    good = frf.coherence > 0.9
    assert good.sum() > 100
    err = np.abs(frf.H[good] / _truth(frf.f_hz[good]) - 1)
    assert np.median(err) < 0.03
    p = fit_plant(frf).plant
    assert p.k == pytest.approx(PAPER_PLANT.k, rel=0.02)
    assert p.wn_rad_s == pytest.approx(PAPER_PLANT.wn_rad_s, rel=0.02)


def test_non_uniform_sampling_is_resampled():
    u = _multisine(period=2048, n_periods=4, bins=100)
    y = _simulate(u)
    t = np.arange(u.size) / FS
    keep = np.ones(u.size, bool)
    keep[np.random.default_rng(5).choice(u.size - 2, 200, replace=False) + 1] = False  # drop samples
    frf = estimate_frf(TimeSeries(t[keep], u[keep], y[keep]))
    assert frf.summary["resampled"] is True
    assert frf.summary["method"] == "period averaging"
    err = np.abs(frf.H / _truth(frf.f_hz) - 1)
    assert np.median(err) < 0.02  # linear interpolation of the gaps costs a little accuracy


def test_time_series_csv_through_load_frf_log(tmp_path):
    u = _multisine(period=1024, n_periods=3, bins=150)
    y = _simulate(u)
    p = tmp_path / "log.csv"
    rows = "\n".join(f"{i / FS:.9g},{a:.9g},{b:.9g}" for i, (a, b) in enumerate(zip(u, y)))
    p.write_text("# multisine log\ntime_s,input (V),output (urad)\n" + rows + "\n")
    frf = load_frf_log(p)
    assert frf.summary["method"] == "period averaging" and frf.n == 150
    assert (frf.input_unit, frf.output_unit) == ("V", "urad")
    np.testing.assert_allclose(frf.H, _truth(frf.f_hz), rtol=1e-5)


def test_forced_periodic_on_a_sweep_is_an_input_error():
    t = np.arange(4000) / FS
    u = chirp(t, 5, t[-1], 3000)
    with pytest.raises(InputError, match="not periodic"):
        estimate_frf(TimeSeries(t, u, _simulate(u)), method="periodic")
