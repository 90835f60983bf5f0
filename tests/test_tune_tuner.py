"""``tune`` and ``fsmtune tune`` on reduced problems (short horizons, two scenarios)."""
import json
import math
from dataclasses import replace

import numpy as np
import pytest

from fsmtune.cli import main
from fsmtune.controllers.base import ParamSet
from fsmtune.errors import AcceptanceError
from fsmtune.plant import PAPER_PLANT
from fsmtune.sim.analysis import sensitivity_peak
from fsmtune.sim.scenarios import paper_table1
from fsmtune.sim.simulate import simulate
from fsmtune.tune.tuner import VARIANT_NAMES, TuneResult, acceptance, tune

K = PAPER_PLANT.k


def _short(n_s=1.2, start=0.8):
    """5 Hz and 20 Hz of paper-table1, shortened (the tuner's logic, not its full cost)."""
    sc = paper_table1()
    return tuple(replace(s, duration_s=n_s, metric_start_s=start) for s in (sc[0], sc[3]))


@pytest.fixture(scope="module")
def integ_result():
    return tune(PAPER_PLANT, "integrator", _short(), seed=3, budget="fast")


def test_integrator_tune_is_robust_and_beats_its_defaults(integ_result):
    r = integ_result
    assert r.accepted and not r.reasons
    # the constraint holds on the report's own analysis
    assert sensitivity_peak(PAPER_PLANT, r.params) <= 2.0
    assert r.robustness["sensitivity_peak"] == pytest.approx(sensitivity_peak(PAPER_PLANT, r.params))
    # better than the untuned defaults (g = 0.34, g2 = 0.05, Ms 1.97) on the mean square
    pred = np.array([s.rmse for s in r.predicted.scenarios])
    base = np.array([s.rmse for s in r.baseline.scenarios])
    assert np.mean(pred ** 2) < np.mean(base ** 2)
    # every robustness variant reported, none diverged, each within 3x nominal
    names = [v["name"] for v in r.robustness["variants"]]
    assert names == list(VARIANT_NAMES)
    for v in r.robustness["variants"]:
        assert not v["diverged"]
        for sc, ratio in v["rmse_ratio"].items():
            assert ratio <= 3.0


def test_predicted_is_the_exact_simulation(integ_result):
    r = integ_result
    sim = simulate(PAPER_PLANT, r.params, _short(), seed=3, engine="numpy")
    for a, b in zip(sim.scenarios, r.predicted.scenarios):
        assert a.rmse == pytest.approx(b.rmse, rel=1e-9)


def test_result_round_trips_through_params_json(integ_result):
    d = integ_result.to_dict()
    assert d["schema"] == "fsmtune.params/1" and d["controller"] == "integrator"
    for key in ("predicted", "baseline", "robustness", "solver"):
        assert key in d
    for key in ("status", "iterations", "wall_s", "cost_before", "cost_after", "starts"):
        assert key in d["solver"]
    assert d["solver"]["cost_after"] <= d["solver"]["cost_before"]
    back = TuneResult.from_dict(json.loads(json.dumps(d)))
    assert back.params.gains["g"] == integ_result.params.gains["g"]
    assert back.predicted == integ_result.predicted and back.accepted


def test_seed_makes_the_tune_reproducible(integ_result):
    again = tune(PAPER_PLANT, "integrator", _short(), seed=3, budget="fast")
    assert dict(again.params.gains) == dict(integ_result.params.gains)
    assert again.predicted == integ_result.predicted
    strip = lambda d: {k: v for k, v in d.items() if "wall" not in k}
    assert [strip(s) for s in again.solver["starts"]] == [strip(s) for s in integ_result.solver["starts"]]


def test_acceptance_rejects_a_fragile_set():
    # docs/model.md#reference-results, item 3: RMSE-only integrator g = 0.9 has Ms = 27.7; one more frame destabilises it
    ps = ParamSet("integrator", gains={"g": 0.9, "g2": 0.05, "k": K})
    acc = acceptance(PAPER_PLANT, ps, _short(), seed=0)
    assert not acc.accepted
    assert any("Ms" in r for r in acc.reasons)
    assert any(r.startswith("delay +1 frame") for r in acc.reasons)


def test_rejected_tune_is_exit_3_with_reasons_and_no_file(tmp_path, capsys, monkeypatch):
    import importlib

    acceptance_mod = importlib.import_module("fsmtune.tune.acceptance")

    # no variant may exceed half the nominal RMSE: every set fails the robustness test (the
    # problems read the ratio from the acceptance module when they are built)
    monkeypatch.setattr(acceptance_mod, "RMSE_RATIO_MAX", 0.5)
    out = tmp_path / "p.json"
    scen = tmp_path / "s.json"
    scen.write_text(json.dumps({"scenario": [
        {"name": "ccd-20hz", "topology": "ccd", "beam": [{"amplitude": 50.0, "freq_hz": 20.0}],
         "duration_s": 0.6, "metric_start_s": 0.3, "noise_rms": 0.1}]}))
    code = main(["tune", "--plant", "paper", "--controller", "integrator", "--scenarios", str(scen),
                 "--budget", "fast", "--out", str(out), "--json"])
    cap = capsys.readouterr()
    assert code == 3 and not out.exists()
    d = json.loads(cap.out)
    acc = d["solver"]["acceptance"]
    # either the exact check rejects the set, or the cost's ratio penalty already rules out every start
    assert acc["accepted"] is False
    assert any("x nominal" in r for r in acc["reasons"]) or "no candidate" in acc["reasons"][0]
    assert "not accepted" in cap.err or "no candidate" in cap.err


def test_bad_input_is_exit_2(tmp_path, capsys):
    assert main(["tune", "--plant", str(tmp_path / "missing.json"), "--controller", "integrator"]) == 2
    assert "missing.json" in capsys.readouterr().err
    assert main(["tune", "--plant", "paper", "--ts", "-1"]) == 2


#: improved-adrc tuned on paper-table1 (plant-model ZOH observer; Ms 1.98, robust)
ROBUST_ADRC = ParamSet(
    "improved-adrc", 1e-3, 1, math.inf,
    {"r": 50.0, "h": 0.01, "w0": 1176.27, "b0": 2.52816e7, "a0": PAPER_PLANT.a0, "a1": PAPER_PLANT.a1,
     "c": 996.28, "lambda1": 7777.4, "mu1": 0.0289, "q1": 5.0, "p1": 7.0, "gamma1": 1.587, "d_max": 0.0292},
    {"eso_model": "plant", "eso_disc": "zoh", "eso_delay_comp": False, "adaptive": "bounded"})


@pytest.mark.long
def test_ilc_learning_on_a_robust_loop_converges(full_size):
    """A real (reduced) tune of the learning of the default kind on a given robust feedback
    loop: monotone convergence (lifted norm < 1), errors falling trial by trial, and well below
    the feedback loop alone on every scenario. (Reduced: 7 trials at 5 Hz are too few for the
    extra-frame variant to converge as far, so the variants run at full size only.)"""
    scs = paper_table1() if full_size else _short(1.4, 1.0)
    r = tune(PAPER_PLANT, "improved-adrc-ilc", scs, seed=1, budget="default" if full_size else "fast",
             feedback=ROBUST_ADRC, robust=full_size, on_reject="return")
    assert r.accepted, r.reasons
    assert r.params.option("ilc") is True
    fb = simulate(PAPER_PLANT, ROBUST_ADRC, scs, seed=1)
    for s, f in zip(r.predicted.scenarios, fb.scenarios):
        assert s.ilc_convergence_norm < 1.0
        tr = np.array(s.trial_rmse)
        assert tr[-1] < 0.5 * tr[0]
        assert s.rmse < 0.5 * f.rmse
    assert r.solver["candidates"]["learning"]


@pytest.mark.long
def test_the_ilc_kind_learns_on_the_improved_adrc_set_of_the_same_run(full_size):
    """improved-adrc and the ILC kind's feedback part are one problem, and the learning goes on
    the chosen feedback set: learning on a given improved-adrc result is the same computation
    as the ILC kind's own tune, so a run tunes the feedback once (reduced: short scenarios)."""
    scs = paper_table1() if full_size else _short(1.4, 1.0)
    kw = dict(seed=1, budget="default" if full_size else "fast", robust=full_size, on_reject="return")
    fb = tune(PAPER_PLANT, "improved-adrc", scs, **kw)
    own = tune(PAPER_PLANT, "improved-adrc-ilc", scs, **kw)
    reused = tune(PAPER_PLANT, "improved-adrc-ilc", scs, feedback=fb.params, **kw)
    assert own.params.gains == reused.params.gains and own.params.options == reused.params.options
    assert [s.rmse for s in own.predicted.scenarios] == [s.rmse for s in reused.predicted.scenarios]
    for name in fb.params.gains:  # the feedback gains are the improved-adrc set's
        assert own.params.gains[name] == fb.params.gains[name]


def test_a_sign_inverted_mirror_gets_the_negated_set_and_the_same_loop():
    # u -> -u with y -> -y is the same loop: the tuner must find it (bit for bit: every step of
    # the search is symmetric), the gains acting through the plant negated
    import dataclasses

    neg = dataclasses.replace(PAPER_PLANT, k=-PAPER_PLANT.k)
    a = tune(PAPER_PLANT, "pid", seed=1, on_reject="return")
    b = tune(neg, "pid", seed=1, on_reject="return")
    assert a.accepted and b.accepted
    assert [s.rmse for s in b.predicted.scenarios] == [s.rmse for s in a.predicted.scenarios]
    for name in ("kp", "ki", "kd"):
        assert b.params.gains[name] == -a.params.gains[name]
    assert [s.rmse for s in b.baseline.scenarios] == [s.rmse for s in a.baseline.scenarios]


def test_population_starts_of_a_simulated_kind_are_distinct_polished_starts():
    # budget pop_starts: besides the DE's best point, distinct points of its final population
    # are polished as starts "population 1", ... (each at least 0.02 from the others)
    from fsmtune.tune.tuner import BUDGETS

    bud = {**BUDGETS["fast"], "pop_starts": 2, "jit": False}
    r = tune(PAPER_PLANT, "adrc", _short(0.5, 0.3), seed=2, budget=bud, robust=False,
             on_reject="return")
    d = r.to_dict()["solver"]
    space = d["space"]
    names = [s["name"] for s in d["starts"] if s["space"] == space]
    pops = [n for n in names if n.startswith("population")]
    assert "global" in names and 1 <= len(pops) <= 2
    polished = [s for s in d["starts"] if s["name"] in pops and s["space"] == space]
    assert all(s["iterations"] > 0 or "not" in s["status"] for s in polished)


def test_early_exit_acceptance_stops_after_the_variants_that_break_loops_first(
        integ_result, monkeypatch):
    # with no variant allowed above half the nominal RMSE every variant fails: the pick's
    # early exit simulates k x1.3 and delay +1 frame only, the whole test all five, in order
    import importlib

    acc_mod = importlib.import_module("fsmtune.tune.acceptance")
    monkeypatch.setattr(acc_mod, "RMSE_RATIO_MAX", 0.5)
    full = acceptance(PAPER_PLANT, integ_result.params, _short(), seed=3)
    early = acceptance(PAPER_PLANT, integ_result.params, _short(), seed=3, early_exit=True)
    assert [n for n, _ in full.variants] == list(VARIANT_NAMES)
    assert [n for n, _ in early.variants] == [n for n in VARIANT_NAMES
                                              if n in ("k x1.3", "delay +1 frame")]
    assert not early.accepted and not full.accepted
    assert set(early.reasons) < set(full.reasons)


def test_a_limit_cycling_analytic_end_falls_back_to_the_next_one():
    """With hysteresis, a linear kind's search runs on the analytic cost and only its best end
    is polished on the simulated one (docs/tuning.md#analytic-stage). On the demo's loop a DE
    of 8 generations and one population start makes that best end one that limit-cycles with
    the hysteresis (simulated objective BAD): the next end is polished instead, and the set
    is accepted (with the best end alone: no candidate could be simulated)."""
    from pathlib import Path

    from fsmtune.identify.hysteresis import load_hysteresis
    from fsmtune.plant import load_plant
    from fsmtune.tune.optimize import BAD

    data = Path(__file__).parent / "data"
    res = tune(load_plant(data / "demo_plant_loop.json"), "pid", paper_table1(),
               load_hysteresis(data / "demo_hysteresis.json"), seed=0,
               budget={"analytic_maxiter": 8, "analytic_pop_starts": 1}, on_reject="return")
    starts = {s["name"]: s for s in res.to_dict()["solver"]["starts"]}
    assert starts["analytic global"]["objective_after"] >= BAD
    # which end is next (a population start or the bandwidth start) hangs on the DE's stream
    fallback = [s for n, s in starts.items()
                if n.startswith("analytic ") and n != "analytic global"]
    assert len(fallback) == 1 and fallback[0]["objective_after"] < BAD
    assert res.accepted
    rmse = [s["rmse"] for s in res.to_dict()["predicted"]["scenarios"]]
    assert max(rmse) < 8.0  # the paper's gains: 13.8 µrad at 20 Hz
