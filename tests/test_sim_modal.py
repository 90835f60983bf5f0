"""The modal plant in the sampled loop (docs/model.md#modal-plant), against independent truths:
python-control's ZOH discretisation of the continuous modal model, a fine-grid ZOH simulation
of the delayed continuous model (scipy), and the single-mode plant it must reduce to."""
from __future__ import annotations

import numpy as np
import pytest

from fsmtune.controllers.base import ParamSet
from fsmtune.plant import PlantModel
from fsmtune.sim import analyse_loop, plant_ss, simulate

control = pytest.importorskip("control")
signal = pytest.importorskip("scipy.signal")

TS = 1e-3
MODES = [(-0.2, 2 * np.pi * 640, 0.03), (-0.7, 2 * np.pi * 810, 0.02), (-1.3, 2 * np.pi * 1000, 0.05),
         (-0.5, 2 * np.pi * 120, 0.6)]


def _continuous_ss(plant):
    """The continuous modal model as python-control's parallel connection of one transfer
    function per mode and the feed-through (no polynomial product: that is ill-conditioned
    at these frequencies)."""
    sys = control.ss([], [], [], [[plant.feedthrough]])
    for k, wn, z in plant.all_modes:
        sys = control.parallel(sys, control.ss(control.tf([k * wn * wn], [1.0, 2 * z * wn, wn * wn])))
    return sys


@pytest.mark.parametrize("ft", [0.0, 0.15])
def test_modal_plant_ss_matches_python_control_zoh(ft):
    plant = PlantModel.modal(MODES, feedthrough=ft)
    ref = control.c2d(_continuous_ss(plant), TS, method="zoh")
    mine = control.ss(*plant_ss(plant, TS), TS)
    t = np.arange(300) * TS
    u = np.sin(2 * np.pi * 37 * t) + (t > 0.05)
    y_ref = control.forced_response(ref, t, u).outputs
    y_mine = control.forced_response(mine, t, u).outputs
    # the sample at t_k sees the input held just before t_k: the feed-through acts through
    # u_{k-1}, python-control's D through u_k
    u_prev = np.concatenate([[0.0], u[:-1]])
    np.testing.assert_allclose(y_mine, y_ref - ft * u + ft * u_prev, rtol=0,
                               atol=1e-9 * np.max(np.abs(y_ref)))


def test_modal_plant_with_fractional_delay_matches_fine_zoh_simulation():
    delay = 2.37e-3
    plant = PlantModel.modal(MODES, delay_s=delay, feedthrough=0.1)
    A, B, C, D = plant_ss(plant, TS)
    v = np.random.default_rng(3).normal(size=60)
    x = np.zeros(A.shape[0])
    y_d = []
    for vk in v:
        y_d.append((C @ x)[0])
        x = A @ x + B[:, 0] * vk
    # reference: the delayed held input on a grid of 400 points per period (exact ZOH there)
    cs = _continuous_ss(plant)
    sub = 400
    u_fine = np.repeat(v, sub)
    shift = int(round(delay / (TS / sub)))
    u_del = np.concatenate([np.zeros(shift), u_fine[:-shift]])
    Ad, Bd, Cd, Dd, _ = signal.cont2discrete((cs.A, cs.B, cs.C, cs.D), TS / sub, method="zoh")
    _, y_fine, _ = signal.dlsim((Ad, Bd, Cd, Dd, TS / sub), u_del)
    np.testing.assert_allclose(np.array(y_d), y_fine[::sub, 0], rtol=0,
                               atol=1e-7 * np.max(np.abs(y_fine)))


def test_two_identical_halves_are_the_single_mode_plant():
    single = PlantModel(1.59, 3768.0, 0.8, 2.5e-4)
    halves = PlantModel.modal([(0.795, 3768.0, 0.8), (0.795, 3768.0, 0.8)], delay_s=2.5e-4)
    ps = ParamSet("pid", TS, 1, 10.0, {"kp": 0.3, "ki": 40.0}, {})
    a = simulate(single, ps, "paper-table1", seed=1, engine="numpy", analysis=False)
    b = simulate(halves, ps, "paper-table1", seed=1, engine="numpy", analysis=False)
    for sa, sb in zip(a.to_dict()["scenarios"], b.to_dict()["scenarios"]):
        assert sb["rmse"] == pytest.approx(sa["rmse"], rel=1e-9)


def test_modal_loop_numpy_equals_casadi_and_ms_matches_python_control():
    plant = PlantModel.modal([(1.2, 2 * np.pi * 400, 0.7), (0.4, 2 * np.pi * 850, 0.05)],
                             delay_s=3e-4, feedthrough=0.02)
    kp = 0.3
    ps = ParamSet("pid", TS, 1, 10.0, {"kp": kp, "ki": 0.0, "kd": 0.0}, {})
    a = simulate(plant, ps, "paper-table1", seed=2, engine="numpy")
    b = simulate(plant, ps, "paper-table1", seed=2, engine="casadi")
    for sa, sb in zip(a.to_dict()["scenarios"], b.to_dict()["scenarios"]):
        assert sb["rmse"] == pytest.approx(sa["rmse"], rel=1e-9)
    # Ms from python-control: the modal plant's ZOH (checked above), one frame of camera
    # delay, the P controller
    P = control.c2d(_continuous_ss(plant), TS, method="zoh")
    z = control.tf([1.0, 0.0], [1.0], TS)
    # the plant's own 0.3 ms as the modified-z split is not in python-control: check the
    # undelayed plant, whose feed-through then acts one sample late (the held input)
    P = (P - plant.feedthrough) + plant.feedthrough / z
    S = control.feedback(1, kp * P / z)
    w = np.linspace(1e-3, np.pi / TS, 200001)
    ref = float(np.max(np.abs(S(np.exp(1j * w * TS)))))
    la = analyse_loop(PlantModel.modal(plant.modes, feedthrough=plant.feedthrough), ps)
    assert la.stable and la.ms == pytest.approx(ref, rel=1e-5)


def test_modal_plant_json_round_trip_and_scaled_variants():
    plant = PlantModel.modal(MODES, delay_s=1e-4, feedthrough=0.05, output_unit="urad")
    back = PlantModel.from_dict(plant.to_dict())
    assert back == plant
    v = plant.scaled(k=0.7, wn=1.2, delay_add_s=1e-3)
    assert v.k == pytest.approx(0.7 * plant.k)
    assert [m[1] for m in v.modes] == pytest.approx([1.2 * m[1] for m in plant.modes])
    w = np.array([10.0, 3000.0])
    undelayed = PlantModel.modal(plant.modes, feedthrough=plant.feedthrough)
    np.testing.assert_allclose(v.freqresp(w), 0.7 * undelayed.freqresp(w / 1.2) * np.exp(-1j * w * 1.1e-3),
                               rtol=1e-12)
    # the design parameters: the low-frequency gain and the largest mode
    assert plant.k == pytest.approx(sum(m[0] for m in MODES) + 0.05)
    assert plant.wn_rad_s == pytest.approx(2 * np.pi * 1000)


def test_the_limiting_mode_is_the_one_that_folds_onto_the_sensitivity_peak():
    from fsmtune.sim.scenarios import get_scenarios
    from fsmtune.tune.acceptance import limiting_mode

    # 30 % of the gain in a light 800 Hz mode: at 1 kHz it folds to 200 Hz, where the
    # integrator loop's |S| peaks (stable at g = 0.3, unstable at 0.9)
    plant = PlantModel.modal([(1.59 * 0.7, 3768.0, 0.8), (1.59 * 0.3, 2 * np.pi * 800, 0.02),
                              (0.01, 2 * np.pi * 50, 0.7)], delay_s=1e-4)
    scs = get_scenarios("paper-table1")
    for g in (0.3, 0.9):
        text = limiting_mode(plant, ParamSet("integrator", TS, 1, 10.0, {"g": g, "k": 1.6}, {}), scs)
        assert "mode at 800 Hz" in text
    assert limiting_mode(PlantModel(1.59, 3768.0, 0.8), ParamSet("integrator", TS, 1, 10.0,
                                                                 {"g": 0.3, "k": 1.6}, {}), scs) is None
