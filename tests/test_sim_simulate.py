"""simulate(): the simulation JSON of docs/formats.md, the reference figures of docs/model.md, and numpy == CasADi for every
controller kind over whole closed-loop runs."""
import dataclasses
import json
import math

import numpy as np
import pytest

from fsmtune.controllers.base import KINDS, ParamSet, get_law
from fsmtune.plant import PAPER_PLANT
from fsmtune.sim import build_closed_loop, run_numpy, scenario_data
from fsmtune.sim.scenarios import paper_sim, paper_table1
from fsmtune.sim.simulate import SimResult, simulate

K = PAPER_PLANT.k
SHORT_SIM = dataclasses.replace(paper_sim()[0], duration_s=2.0, metric_start_s=1.0)
SHORT_CCD = dataclasses.replace(paper_table1()[1], duration_s=1.0, metric_start_s=0.5)


def _param_sets():
    sets = []
    for kind in sorted(KINDS):
        law = get_law(kind)
        gains = dict(getattr(law, "defaults", {}))
        if kind == "integrator":
            gains["k"] = K
        if kind.endswith("-ilc"):
            from fsmtune.controllers.presets import load_params

            for arch in ("parallel", "serial"):
                ps = load_params("paper:improved-adrc-ilc")
                sets.append((f"{kind}-{arch}", ps.with_gains(ilc_p=1e-3, ilc_gamma=0.0)
                             .with_options(ilc_arch=arch), (SHORT_CCD,)))
            continue
        sets.append((kind, ParamSet(kind, gains=gains), (SHORT_SIM, SHORT_CCD)))
    sets.append(("integrator-serial-ilc",
                 ParamSet("integrator", gains={"g": 0.34, "g2": 0.05, "k": K, "ilc_p": 0.3,
                                               "ilc_lead": 2, "ilc_gamma": 0.0},
                          options={"ilc": True, "ilc_arch": "serial", "ilc_forget": "paper"}),
                 (SHORT_CCD,)))
    return sets


@pytest.mark.parametrize("name,ps,scs", _param_sets(), ids=lambda v: v if isinstance(v, str) else "")
def test_numpy_and_casadi_agree_every_kind(name, ps, scs):
    cl = build_closed_loop(PAPER_PLANT, ps, scs, outputs="all")
    res = cl.function(np.zeros(0))
    for i, sc in enumerate(scs):
        run = run_numpy(PAPER_PLANT, ps, scenario_data(PAPER_PLANT, sc))
        assert not run.diverged, (name, sc.name)
        ca_out = np.asarray(res[2 * len(scs) + i])
        scale = np.maximum(1e-12, np.max(np.abs(run.out), axis=1, keepdims=True))
        assert np.max(np.abs(ca_out - run.out) / scale) < 1e-9, (name, sc.name)


def test_paper_sim_reproduces_control_md():
    # docs/model.md#reference-results, item 1: peak 0.025 µm, RMSE 0.020 µm (within 20 %)
    r = simulate("paper", "paper:improved-adrc", "paper-sim")
    s = r["paper-sim"]
    assert not s.diverged
    assert s.max_abs == pytest.approx(0.025, rel=0.2) and s.rmse == pytest.approx(0.020, rel=0.2)


def test_paper_table1_fails_to_reject():
    # docs/model.md#reference-results, item 2: 48 / 45 / 41 / 38 µrad, no better than no control (35.4)
    r = simulate("paper", "paper:improved-adrc", "paper-table1")
    got = np.array([s.rmse for s in r.scenarios])
    assert np.all(np.abs(got / np.array([48, 45, 41, 38]) - 1) < 0.05), got
    assert np.all(got > 35.4)


def test_json_per_spec_and_roundtrip():
    ps = ParamSet("integrator", gains={"g": 0.34, "g2": 0.05, "k": K, "ilc_p": 0.3, "ilc_lead": 2,
                                       "ilc_gamma": 0.0},
                  options={"ilc": True, "ilc_arch": "serial", "ilc_forget": "none"})
    r = simulate(PAPER_PLANT, ps, "paper-table1")
    d = json.loads(json.dumps(r.to_dict(), allow_nan=False))
    assert d["schema"] == "fsmtune.simulation/1"
    assert [s["name"] for s in d["scenarios"]] == ["ccd-5hz", "ccd-10hz", "ccd-15hz", "ccd-20hz"]
    for s, n_trials in zip(d["scenarios"], (20, 40, 20, 80)):
        assert set(s) == {"name", "rmse", "max_abs", "diverged", "trial_rmse", "ilc_convergence_norm"}
        assert len(s["trial_rmse"]) == n_trials and s["trial_rmse"][-1] < 0.2 < s["trial_rmse"][0]
        assert s["ilc_convergence_norm"] == pytest.approx(1.0445, abs=1e-3)
    assert SimResult.from_dict(d) == r
    # without ILC the ILC keys are absent
    r0 = simulate(PAPER_PLANT, ps.with_options(ilc=False), "paper-table1")
    assert set(r0.to_dict()["scenarios"][0]) == {"name", "rmse", "max_abs", "diverged"}


def test_engines_agree_and_trials_option():
    ps = ParamSet("integrator", gains={"g": 0.9, "g2": 0.05, "k": K})
    a = simulate(PAPER_PLANT, ps, engine="numpy")
    b = simulate(PAPER_PLANT, ps, engine="casadi")
    for x, y in zip(a.scenarios, b.scenarios):
        assert x.rmse == pytest.approx(y.rmse, rel=1e-10) and x.max_abs == pytest.approx(y.max_abs, rel=1e-10)
    ilc = ps.with_gains(g=0.34, ilc_p=0.3, ilc_lead=2, ilc_gamma=0.0).with_options(
        ilc=True, ilc_arch="serial", ilc_forget="none")
    r = simulate(PAPER_PLANT, ilc, paper_table1()[3:], trials=10)
    assert len(r.scenarios[0].trial_rmse) == 10
    assert r.scenarios[0].rmse == pytest.approx(r.scenarios[0].trial_rmse[-1], rel=1e-9)
    with pytest.raises(ValueError):
        simulate(PAPER_PLANT, ps, trials=3)


def test_diverged_is_a_result():
    ps = ParamSet("integrator", gains={"g": 3.0, "g2": 0.05, "k": K})
    for engine in ("numpy", "casadi"):
        r = simulate(PAPER_PLANT, ps, paper_table1()[:1], engine=engine)
        s = r.scenarios[0]
        assert s.diverged and math.isinf(s.rmse)
        d = json.loads(json.dumps(r.to_dict(), allow_nan=False))
        assert d["scenarios"][0]["diverged"] is True and d["scenarios"][0]["rmse"] is None
