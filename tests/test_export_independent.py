"""An exported improved ADRC-ILC set in a closed loop written here from docs/model.md alone.

No fsmtune simulator code: the plant ``ẍ + a1·ẋ + a0·x = b·u`` with the paper's identified
``k = 1.59``, ``wn = 3768 rad/s``, ``zeta = 0.80`` is discretised exactly (scipy ``expm`` of the
augmented matrix, zero-order hold on ``u``); the camera samples ``y = x + w + n`` at each instant
and the controller sees it one frame later; ``w = 50·sin(2π·10·t)`` µrad, 0.1 µrad rms noise
(this test's own random numbers), 4 s, RMSE of ``x + w`` over the last 1 s (the ccd-10hz scenario
of paper-table1). The controller is the exported C (``fsm_ctrl_step`` through ctypes), its ILC
inside. The RMSE must reproduce what fsmtune predicted in the params.json within 10 %.

Two sets: tests/data/export_ilc_tuned.json, made by ``fsmtune tune`` (the command is in
export_ilc_tuned.md; its ILC learns little: ``P = 0.001``, forgetting 0.2), and
tests/data/export_ilc_handset.json, hand-stabilised (tests/data/make_export_ilc_handset.py),
whose ILC does the work (trial RMSE 7.5 → 3.1 µrad), so the C's learning is exercised too.
"""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from scipy.linalg import expm

from fsmtune.export import export_c
from fsmtune.export.cbuild import CController, build_shared, find_compiler

DATA = Path(__file__).parent / "data" / "export_ilc_handset.json"
TUNED = Path(__file__).parent / "data" / "export_ilc_tuned.json"
DEFAULT = Path(__file__).parent / "data" / "export_ilc_default.json"


def _predicted_rmse(doc, name):
    pred = doc["predicted"]
    items = pred.get("scenarios", pred) if isinstance(pred, dict) else pred
    if isinstance(items, dict):
        return float(items[name]["rmse"])
    return float(next(s for s in items if s["name"] == name)["rmse"])


def _independent_ccd_run(step, *, f_hz=10.0, amp=50.0, noise_rms=0.1, ts=1e-3, duration=4.0, seed=12345):
    k, wn, zeta = 1.59, 3768.0, 0.80  # the paper's plant, docs/model.md#the-plant
    a0, a1, b = wn ** 2, 2 * zeta * wn, k * wn ** 2
    M = np.zeros((3, 3))
    M[0, 1] = 1.0
    M[1, 0], M[1, 1], M[1, 2] = -a0, -a1, b
    E = expm(M * ts)
    Ad, Bd = E[:2, :2], E[:2, 2]
    n = int(round(duration / ts))
    rng = np.random.default_rng(seed)
    x = np.zeros(2)
    y_prev = 0.0  # nothing has arrived from the camera before the first frame
    resid = np.empty(n)
    for i in range(n):
        t = i * ts
        w = amp * math.sin(2 * math.pi * f_hz * t)
        resid[i] = x[0] + w  # the spot position the camera sees, without noise
        y_now = resid[i] + noise_rms * rng.standard_normal()
        u = step(0.0, y_prev)  # ccd: reference 0, the measurement one frame late
        y_prev = y_now
        x = Ad @ x + Bd * u
    last = resid[n - int(round(1.0 / ts)):]
    return float(np.sqrt(np.mean(last ** 2))), resid


NO_CC = pytest.mark.skipif(find_compiler() is None, reason="no C compiler ($CC, cc, gcc) to build the exported C")


@NO_CC
def test_exported_tuned_ilc_set_reproduces_predicted_rmse_in_an_independent_loop(tmp_path):
    doc = json.loads(TUNED.read_text())
    assert doc["controller"] == "improved-adrc-ilc" and doc["solver"]["acceptance"]["accepted"]
    predicted = _predicted_rmse(doc, "ccd-10hz")
    export_c(TUNED, tmp_path, ilc_trial_len=100)  # the set says 0 (the scenario's): ccd-10hz's
    ctrl = CController(build_shared(tmp_path))
    rmse, _ = _independent_ccd_run(ctrl.step, seed=int(doc["predicted"].get("seed", 0)) + 1000)
    assert abs(rmse - predicted) <= 0.10 * predicted, f"independent {rmse:.4g} vs predicted {predicted:.4g}"
    assert rmse < 0.2 * 50 / math.sqrt(2)


@NO_CC
def test_exported_hand_ilc_set_reproduces_predicted_rmse_in_an_independent_loop(tmp_path):
    doc = json.loads(DATA.read_text())
    assert doc["controller"] == "improved-adrc-ilc"
    predicted = _predicted_rmse(doc, "ccd-10hz")
    export_c(DATA, tmp_path)  # trial length 100 from the file (the ccd-10hz trial)
    assert "#define FSM_ILC_TRIAL_LEN 100" in (tmp_path / "fsm_gains.h").read_text()
    ctrl = CController(build_shared(tmp_path))
    rmse, resid = _independent_ccd_run(ctrl.step)
    assert abs(rmse - predicted) <= 0.10 * predicted, f"independent {rmse:.4g} vs predicted {predicted:.4g}"
    # and the learning is doing something: the last trial beats the first, and the loop beats
    # no control (50/sqrt(2) = 35.4 µrad)
    trials = np.sqrt(np.mean(resid.reshape(-1, 100) ** 2, axis=1))
    assert trials[-1] < 0.5 * trials[0]
    assert rmse < 0.2 * 50 / math.sqrt(2)


@NO_CC
@pytest.mark.parametrize("f_hz", [5.0, 10.0, 15.0, 20.0])
def test_a_set_tuned_with_the_default_budget_exports_and_reproduces_every_scenario(tmp_path, f_hz):
    # the set carries the trial it was tuned and predicted with: no --ilc-trial-len
    doc = json.loads(DEFAULT.read_text())
    assert doc["gains"]["ilc_trial_len"] == 200 and doc["solver"]["acceptance"]["accepted"]
    export_c(DEFAULT, tmp_path)
    assert "#define FSM_ILC_TRIAL_LEN 200" in (tmp_path / "fsm_gains.h").read_text()
    predicted = _predicted_rmse(doc, f"ccd-{f_hz:g}hz")
    ctrl = CController(build_shared(tmp_path))
    rmse, _ = _independent_ccd_run(ctrl.step, f_hz=f_hz, seed=4242)
    assert abs(rmse - predicted) <= 0.10 * predicted, f"independent {rmse:.4g} vs predicted {predicted:.4g}"
