"""The loop on the measured FRF (docs/model.md#robustness-on-the-data), against the exact
sampled model: data made from a known plant must give that plant's figures."""
from __future__ import annotations

import numpy as np
import pytest

from fsmtune.controllers.base import ParamSet
from fsmtune.plant import PlantModel
from fsmtune.sim import analyse_loop
from fsmtune.sim.analysis import sensitivity_peak
from fsmtune.sim.data_loop import analyse_on_data, sampled_frf
from fsmtune.sim.discretise import plant_ss
from fsmtune.sim.lti import freq_response
from fsmtune.tune.constraints import LinearChecks

TS = 1e-3
MODEL = PlantModel(1.59, 3768.0, 0.8, 1e-4)
# the "mirror": the model's mode with 30 % of its gain moved to a light 800 Hz mode (aliasing
# to 200 Hz at 1 kHz), which the model does not have
TRUE = PlantModel.modal([(1.59 * 0.7, 3768.0, 0.8), (1.59 * 0.3, 2 * np.pi * 800, 0.02)], delay_s=1e-4)
PS = ParamSet("integrator", TS, 1, 10.0, {"g": 0.3, "k": 1.59}, {})


def _measure(plant, fmax_hz, n=4000):
    w = 2 * np.pi * np.geomspace(1.0, fmax_hz, n)
    return w, plant.freqresp(w)


def test_sampled_frf_of_data_is_the_true_plants_zoh():
    w_m, H_m = _measure(TRUE, 20000.0)
    w = np.linspace(10.0, np.pi / TS, 300)
    got = sampled_frf(w_m, H_m, MODEL, TS, w)
    A, B, C, D = plant_ss(TRUE, TS)
    want = freq_response(A, B[:, 0], C[0], D[0, 0], np.exp(1j * w * TS))
    # the error is the linear interpolation of the light 800 Hz resonance between data points
    assert np.max(np.abs(got - want)) < 5e-3 * np.max(np.abs(want))
    # and with data equal to the model, the correction vanishes: exactly the model's ZOH
    w_m, H_m = _measure(MODEL, 3000.0)
    A, B, C, D = plant_ss(MODEL, TS)
    np.testing.assert_allclose(sampled_frf(w_m, H_m, MODEL, TS, w),
                               freq_response(A, B[:, 0], C[0], D[0, 0], np.exp(1j * w * TS)), rtol=1e-12)


def test_data_ms_sees_the_mode_the_model_misses():
    ms_model = sensitivity_peak(MODEL, PS, 1, TS)
    ms_true = sensitivity_peak(TRUE, PS, 1, TS)
    assert ms_true > 1.3 * ms_model  # the unmodelled mode matters
    for fmax in (20000.0, 3000.0):  # whole aliasing range; a measurement to 3 kHz
        d = analyse_on_data(*_measure(TRUE, fmax), MODEL, PS, 1, TS, (5.0, 20.0))
        assert d.ms == pytest.approx(ms_true, rel=3e-3)
        a = analyse_loop(TRUE, PS, delay_frames=1, ts_s=TS)
        assert d.gain_margin == pytest.approx(a.gain_margin, rel=1e-2)
    measured = MODEL.with_measurement(*_measure(TRUE, 3000.0))
    # acceptance and the tuner's checks take the worse of model and data
    assert sensitivity_peak(measured, PS, 1, TS) == pytest.approx(ms_true, rel=3e-3)
    lc = LinearChecks(measured, PS, (), 1, TS)
    assert lc(np.zeros(0)).ms == pytest.approx(ms_true, rel=3e-3)
    assert LinearChecks(MODEL, PS, (), 1, TS)(np.zeros(0)).ms == pytest.approx(ms_model, rel=1e-9)
    block = analyse_loop(measured, PS, delay_frames=1, ts_s=TS).summary()
    assert block["sensitivity_peak"] == pytest.approx(ms_model, rel=1e-9)
    assert block["on_data"]["sensitivity_peak"] == pytest.approx(ms_true, rel=3e-3)


def test_phase_margin_on_data_matches_a_dense_evaluation_of_the_true_loop():
    d = analyse_on_data(*_measure(TRUE, 20000.0), MODEL, PS, 1, TS)
    # the true loop's L on a dense grid, from the exact ZOH of the true plant
    w = np.linspace(1.0, np.pi / TS, 400001)
    z = np.exp(1j * w * TS)
    A, B, C, D = plant_ss(TRUE, TS)
    P = freq_response(A, B[:, 0], C[0], D[0, 0], z)
    from fsmtune.controllers.base import linearize_law

    Ac, Bc, Cc, Dc = linearize_law(PS)
    L = -freq_response(Ac, Bc[:, 1], Cc[0], Dc[0, 1], z) * P / z
    m = np.abs(L)
    cross = np.nonzero((m[:-1] - 1.0) * (m[1:] - 1.0) < 0)[0]
    pm = min(180.0 - abs(np.degrees(np.angle(L[i]))) for i in cross)
    assert d.phase_margin_deg == pytest.approx(pm, abs=0.5)
