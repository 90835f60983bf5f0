"""Loop metrics and model fits on logs made with known Bouc–Wen parameters, and on the real
piezo stack log of Aye & Ang (2018) (tests/data/piezo_p885_aye2018, MIT licence, SOURCE.txt)."""
import functools
import importlib.util
from pathlib import Path

import numpy as np
import pytest

from fsmtune.data.timeseries import TimeSeries, read_columns
from fsmtune.identify.hysteresis import (HysteresisFit, analyze_loops, fit_prandtl_ishlinskii,
                                         identify_hysteresis)
from fsmtune.identify.hysteresis_models import BoucWen, mean_slope

ROOT = Path(__file__).resolve().parents[1]
PIEZO = Path(__file__).parent / "data" / "piezo_p885_aye2018"

_spec = importlib.util.spec_from_file_location("mkhyst", ROOT / "scripts" / "make_example_hysteresis.py")
mk = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(mk)

# one RK4 step per sample is ample here: |du| <= 0.2 V against z_sat = 8.9 V
TRUE = BoucWen(d_p=2.0, alpha=0.4, beta=0.03, gamma=0.015, n=1.0, substeps=1)
AMPS = (10.0, 20.0, 30.0)
CYCLES = 3


def _log(freq, noise, fs=5000.0, seed=0, model=TRUE):
    t, u = mk.excitation(AMPS, freq, fs, CYCLES)
    v = model.simulate(u)
    y = v + noise * np.ptp(v) * np.random.default_rng(seed).standard_normal(t.size)
    return TimeSeries(t, u, y, input_unit="V", output_unit="urad")


@functools.lru_cache(maxsize=None)
def _true_widths(freq, model=TRUE):
    """Noise-free truth: the same excitation 4x denser, the last cycle of each block, branch
    gap by plain interpolation (no smoothing)."""
    t, u = mk.excitation(AMPS, freq, 4 * 5000.0, CYCLES)
    v = model.simulate(u)
    out = []
    for k in range(len(AMPS)):
        c = k * (CYCLES + 1) + CYCLES - 1            # last full cycle of block k
        i0, i2 = np.searchsorted(t, [c / freq, (c + 1) / freq])
        i2 = min(i2, t.size - 1)
        i1 = i0 + int(np.argmax(u[i0:i2 + 1]))
        g = np.linspace(max(u[i0], u[i2]), u[i1], 4001)
        ya = np.interp(g, u[i0:i1 + 1], v[i0:i1 + 1])
        yd = np.interp(g, u[i1:i2 + 1][::-1], v[i1:i2 + 1][::-1])
        pp = v[i0:i2 + 1].max() - v[i0:i2 + 1].min()
        out.append((float(np.max(yd - ya) / pp * 100), c / freq))
    return out


@pytest.mark.parametrize("freq", [5.0, 10.0])
@pytest.mark.parametrize("noise", [0.002, 0.005])
def test_width_within_1pp_of_noise_free_truth(freq, noise):
    ts = _log(freq, noise, seed=int(freq * 1000 * noise))
    loops, _ = analyze_loops(ts.time_s, ts.input, ts.output)
    truth = _true_widths(freq)
    assert len(loops) == len(AMPS)
    for l, (w, t0), a in zip(loops, truth, AMPS):
        assert l.amplitude == pytest.approx(a, rel=5e-3)
        assert l.t_start_s == pytest.approx(t0, abs=2e-4)   # the last full cycle was measured
        assert abs(l.width_pct - w) < 1.0, (freq, noise, a, l.width_pct, w)
    # the loop gets wider with amplitude for these parameters (truth: 9.7 / 15.6 / 17.9 %)
    assert [round(w) for w, _ in truth] == [10, 16, 18]


@pytest.mark.parametrize("freq", [5.0, 10.0])
def test_models_fit_known_bouc_wen_log(freq):
    ts = _log(freq, 0.005, seed=11)
    fit = identify_hysteresis(ts, model="bouc-wen")
    assert fit.bw_nrmse_pct < 2.0 and fit.pi_nrmse_pct < 2.0
    # noise of 0.5 % of p-p is the floor: Bouc-Wen has the true structure and reaches it
    assert fit.bw_nrmse_pct < 0.6
    bw = fit.bouc_wen
    assert bw.d_p == pytest.approx(TRUE.d_p, rel=0.02)
    assert bw.alpha == pytest.approx(TRUE.alpha, abs=0.02)
    assert bw.n == pytest.approx(1.0, abs=0.1)
    # the simulator form has unit mean slope
    u = ts.input
    assert mean_slope(u, fit.simulator().simulate(u)) == pytest.approx(1.0, rel=1e-3)
    assert mean_slope(u, fit.simulator("pi").simulate(u)) == pytest.approx(1.0, rel=1e-6)
    # JSON round trip keeps everything the simulator needs
    back = HysteresisFit.from_dict(fit.to_dict())
    assert back.simulator() == fit.simulator()
    assert back.to_dict() == fit.to_dict()


def test_pi_fit_recovers_a_pi_model():
    from fsmtune.identify.hysteresis_models import PrandtlIshlinskii

    t = np.linspace(0, 4, 4000)
    u = 2 * np.sin(2 * np.pi * t) * (1 + 0.5 * np.sin(0.5 * np.pi * t))
    R = 0.5 * np.ptp(u)
    r = R * np.arange(8) / 8
    w = np.array([1.0, 0.5, 0.0, 0.3, 0.2, 0.0, 0.1, 0.05])
    true = PrandtlIshlinskii(tuple(r), tuple(w))
    y = 3.0 + true.simulate(u)
    res = fit_prandtl_ishlinskii(u, y, 8)
    np.testing.assert_allclose(res.model.weights, w, atol=1e-8)
    assert res.offset == pytest.approx(3.0, abs=1e-8) and res.nrmse_pct < 1e-8


def _piezo(rows=None):
    return read_columns(PIEZO / "Model_Vi_Do.dat", 0.005, 1, 5, rows=rows, input_unit="V",
                        output_unit="um")


def test_piezo_width_matches_independent_measurement():
    ts = _piezo()
    loops, _ = analyze_loops(ts.time_s, ts.input, ts.output)
    assert len(loops) == 1 and loops[0].amplitude == pytest.approx(1.8, abs=0.01)
    assert loops[0].n_cycles >= 30
    # SOURCE.txt: 23.0 % of output range (mean of 30 cycles, as logged, raw points);
    # ours: last cycle, smoothed branches
    assert abs(loops[0].width_pct - 23.0) < 1.0
    assert loops[0].area == pytest.approx(26.9, rel=0.05)
    # removing the sensor's one-sample lag removes the rate-dependent part of the width
    lagged = ts.with_output_lag(1)
    l1, _ = analyze_loops(lagged.time_s, lagged.input, lagged.output)
    assert 18.0 < l1[0].width_pct < loops[0].width_pct - 2.0


@pytest.fixture(scope="module")
def piezo_fit():
    # the whole identification run (8027 samples, ~2 s); the sensor reads one sample late
    return identify_hysteresis(_piezo(), output_lag=1)


def test_piezo_models_train_and_validate(piezo_fit):
    fit = piezo_fit
    val = read_columns(PIEZO / "Test_Vi_Do_Di.dat", 0.005, 1, 5, rows=(0, 3700)).with_output_lag(1)
    for model, nrmse, rmse in (("bouc-wen", fit.bw_nrmse_pct, fit.bw_rmse),
                               ("pi", fit.pi_nrmse_pct, fit.pi_rmse)):
        assert nrmse < 2.0 and rmse < 0.7          # µm on the training run
        err = val.output - fit.predict(val.input, model)
        assert np.sqrt(np.mean(err ** 2)) < 1.5     # µm, includes the run-to-run DC drift
        assert np.std(err) < 1.0                    # µm, drift removed
    # the linear gain is the paper's (K = 12.53 um/V) within 5 %
    assert fit.bw_gain == pytest.approx(12.53, rel=0.05)


def test_negative_gain_actuator():
    ts = _log(10.0, 0.002, seed=5)
    neg = TimeSeries(ts.time_s, ts.input, 7.0 - ts.output)
    fit = identify_hysteresis(neg, model="pi")
    assert fit.bouc_wen.d_p == pytest.approx(-TRUE.d_p, rel=0.02)
    assert fit.bw_nrmse_pct < 0.5 and fit.pi_nrmse_pct < 2.0
    assert all(w <= 0 for w in fit.pi.weights)
    # the simulator form has positive unit mean slope whatever the sign: k carries the sign
    for m in ("bouc-wen", "pi"):
        assert mean_slope(neg.input, fit.simulator(m).simulate(neg.input)) == pytest.approx(1.0, rel=1e-3)
    loops, _ = analyze_loops(neg.time_s, neg.input, neg.output)
    pos, _ = analyze_loops(ts.time_s, ts.input, ts.output)
    for a, b in zip(loops, pos):
        assert a.width_pct == pytest.approx(b.width_pct, abs=1e-9)


def test_pi_feedforward_inverts_the_fitted_model(piezo_fit):
    fit = piezo_fit
    t = np.arange(3000) * 0.005
    y_d = -97.0 + 20 * np.sin(2 * np.pi * t) * np.minimum(1, t / 5)   # µm, growing loops
    u = fit.feedforward(y_d)
    back = fit.predict(u, "pi")
    assert np.max(np.abs(back - y_d)) <= 1e-9 * np.max(np.abs(y_d))
    assert 0.0 < u.min() and u.max() < 3.6                              # within the run's range


def test_non_uniform_sampling_and_amplitude_transitions():
    ts = _log(5.0, 0.002, seed=3)
    keep = np.sort(np.random.default_rng(1).choice(ts.n, ts.n * 2 // 3, replace=False))
    nu = TimeSeries(ts.time_s[keep], ts.input[keep], ts.output[keep])
    assert not nu.uniform
    loops, _ = analyze_loops(nu.time_s, nu.input, nu.output)
    truth = _true_widths(5.0)
    # the ramp cycles between blocks are not reported: exactly the three amplitudes
    assert [round(l.amplitude) for l in loops] == [10, 20, 30]
    for l, (w, _) in zip(loops, truth):
        assert abs(l.width_pct - w) < 1.0


def test_real_logs_have_no_glitch_samples(piezo_fit):
    # the glitch rule (docs/limits.md#glitch-samples) must not touch a measured log: every
    # sample of the piezo stack log is fitted
    assert piezo_fit.masked_rows == () and piezo_fit.n_samples == _piezo().n
    val = read_columns(PIEZO / "Test_Vi_Do_Di.dat", 0.005, 1, 5)
    from fsmtune.identify.hysteresis_fit import glitch_mask

    assert not glitch_mask(val.input).any() and not glitch_mask(val.output).any()
