"""The per-unit pipeline (``fsmtune.pipeline.run_unit``): files, values, failure discipline.

Reduced size throughout: two short scenarios, the cheap kinds (integrator delivered, pid as
baseline) and a tiny tuner budget, so the whole pipeline (identify → hysteresis → tune → export →
report) runs in seconds; the ILC kind's path is exercised by the notebooks and the demo.
"""
import json
import math
import pickle

import numpy as np
import pytest

from fsmtune.pipeline import (RunOptions, example_inputs, run_unit, split_delay, summary_row)
from fsmtune.plant import PAPER_PLANT

SHORT_TOML = """
[[scenario]]
name = "ccd-10hz"
topology = "ccd"
beam = [{amplitude = 50.0, freq_hz = 10.0}]
duration_s = 0.4
metric_start_s = 0.25
noise_rms = 0.1

[[scenario]]
name = "ccd-20hz"
topology = "ccd"
beam = [{amplitude = 50.0, freq_hz = 20.0}]
duration_s = 0.4
metric_start_s = 0.25
noise_rms = 0.1
seed = 1
"""

def _tiny_budget():
    """The tuner's ``fast`` budget with the population and generation counts cut further (only
    the entries the tuner has are overridden, so this follows its budget format)."""
    from fsmtune.tune.tuner import BUDGETS

    fast = dict(BUDGETS["fast"])
    cut = {"popsize": 2, "maxiter_global": 1, "ilc_popsize": 2, "ilc_maxiter": 1}
    return {**fast, **{k: v for k, v in cut.items() if k in fast}}


TINY_BUDGET = _tiny_budget()


def short_scenarios(tmp_path):
    p = tmp_path / "short.toml"
    p.write_text(SHORT_TOML)
    return p


def tiny_options(tmp_path, **kw):
    base = dict(kind="integrator", baselines=("pid",), scenarios=str(short_scenarios(tmp_path)),
                budget=TINY_BUDGET)
    base.update(kw)
    return RunOptions(**base)


@pytest.fixture(scope="module")
def demo_like(tmp_path_factory):
    """``fsmtune demo`` in reduced size (the bundled FRF + hysteresis logs through
    ``run_unit``), shared by the checks below."""
    from fsmtune.demo import run_demo

    tmp = tmp_path_factory.mktemp("unit")
    out = tmp / "out"
    res = run_demo(out, tiny_options(tmp))
    assert res["schema"] == "fsmtune.demo/1" and res["input"] == example_inputs()[0].name
    assert res["files"]["plant"] == str(out / "plant.json")
    assert res["files"]["report"] == str(out / "report.html")
    assert (out / "fit.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    return out, res["summary"], tmp


def test_files_of_a_successful_unit(demo_like):
    out, s, _ = demo_like
    assert s["status"] == "ok" and s["exit_code"] == 0, s["reason"]
    expected = {"plant.json", "plant-loop.json", "hysteresis.json", "params.json",
                "params-pid.json", "fsm_gains.h", "fsm_ctrl.h", "fsm_ctrl.c", "report.html",
                "summary.json", "figures/bode.png", "figures/hysteresis.png",
                "figures/responses.png", "figures/sensitivity.png"}
    assert expected <= set(s["files"])
    for name in s["files"]:
        assert (out / name).is_file(), name
    # nothing left behind by the atomic writes
    assert not [p for p in out.rglob("*.tmp")]
    assert json.loads((out / "summary.json").read_text()) == json.loads(json.dumps(s))


def test_identified_values_are_the_examples_truth(demo_like):
    out, s, _ = demo_like
    plant = json.loads((out / "plant.json").read_text())
    assert plant["schema"] == "fsmtune.plant/1"
    truth = PAPER_PLANT  # the example is the paper's plant + 1 ms delay
    assert plant["k"] == pytest.approx(truth.k, rel=0.01)
    assert plant["wn_rad_s"] == pytest.approx(truth.wn_rad_s, rel=0.01)
    assert plant["zeta"] == pytest.approx(truth.zeta, rel=0.01)
    assert plant["delay_s"] == pytest.approx(1e-3, rel=0.01)
    # the 1 ms is one camera frame: the loop is tuned with delay_frames = 1 and the rest
    loop = json.loads((out / "plant-loop.json").read_text())
    assert s["delay_frames"] == 1
    # the identified 1.00007 ms is one frame within its interval: no plant delay is left
    lo, hi = plant["ci95"]["delay_s"]
    assert lo <= 1e-3 <= hi
    assert loop["delay_s"] == 0.0
    hyst = json.loads((out / "hysteresis.json").read_text())
    assert hyst["schema"] == "fsmtune.hysteresis/1"
    assert s["hysteresis"]["max_width_pct"] == pytest.approx(hyst["metrics"]["max_width_pct"])


def test_params_reproduce_the_reported_figures(demo_like):
    """Re-simulating the written files (an independent call of the simulator) gives the RMSE the
    summary reports: the report shows what the files do."""
    from fsmtune.controllers.presets import load_params
    from fsmtune.identify.hysteresis import load_hysteresis
    from fsmtune.plant import load_plant
    from fsmtune.sim.simulate import simulate

    out, s, tmp = demo_like
    ps = load_params(out / "params.json")
    assert ps.controller == "integrator" and ps.delay_frames == 1
    res = simulate(load_plant(out / "plant-loop.json"), ps, str(tmp / "short.toml"),
                   load_hysteresis(out / "hysteresis.json"), seed=0)
    for sc in res.scenarios:
        assert sc.rmse == pytest.approx(s["scenarios"][sc.name]["rmse"], rel=1e-9)
    assert s["ms"] <= 2.0 + 1e-6  # the tuner's constraint holds on the delivered set
    assert load_params(out / "params-pid.json").controller == "pid"


def test_c_header_is_the_delivered_set(demo_like):
    out, _, _ = demo_like
    h = (out / "fsm_gains.h").read_text()
    assert "FSM_TS_S" in h and "static const fsm_gains_t FSM_GAINS" in h
    g = json.loads((out / "params.json").read_text())["gains"]
    assert f"{g['g']:.6g}"[:5] in h.replace("f", "")  # the tuned integrator gain is in it


def test_report_is_self_contained_and_complete(demo_like):
    out, s, _ = demo_like
    html = (out / "report.html").read_text()
    for heading in ("Plant identification", "Hysteresis", "Comparison of the controllers",
                    "Time responses per scenario", "Sensitivity", "Solver statistics",
                    "Reproduce"):
        assert heading in html, heading
    assert "http://" not in html and "https://" not in html
    assert html.count("data:image/png;base64,") == len([f for f in s["files"] if f.endswith(".png")])
    assert "fsmtune run " in html and "fsmtune tune --plant" in html
    rmse = s["scenarios"]["ccd-10hz"]["rmse"]
    assert f"{rmse:.3g}" in html


def test_rejected_fit_writes_only_report_summary_and_figures(tmp_path):
    """An FRF that no second-order model fits: exit 3, the reason in summary and report, no
    plant/params/C file."""
    from fsmtune.data.frf import FRF

    rng = np.random.default_rng(3)
    f = np.geomspace(5, 5000, 60)
    H = np.exp(rng.normal(0, 1.5, f.size) + 1j * rng.uniform(-np.pi, np.pi, f.size))
    frf_path = tmp_path / "noise.csv"
    FRF(2 * np.pi * f, H).write_csv(frf_path)
    out = tmp_path / "out"
    s = run_unit(frf_path, out, None, tiny_options(tmp_path))
    assert s["status"] == "rejected" and s["exit_code"] == 3
    assert "not accepted" in s["reason"]
    written = sorted(str(p.relative_to(out)) for p in out.rglob("*") if p.is_file())
    assert [w for w in written if not w.startswith("figures/")] == ["report.html", "summary.json"]
    assert "figures/bode.png" in written  # the report shows the failed fit
    html = (out / "report.html").read_text()
    assert "NOT OK" in html and "not accepted" in html


def test_bad_input_is_exit_2_naming_file_and_row(tmp_path):
    frf_path = tmp_path / "bad.csv"
    lines = ["freq_hz,mag_db,phase_deg"] + [f"{10 * (i + 1)},0,-{i}" for i in range(12)]
    lines[5] = "50,abc,-4"
    frf_path.write_text("\n".join(lines) + "\n")
    out = tmp_path / "out"
    s = run_unit(frf_path, out, None, tiny_options(tmp_path))
    assert s["status"] == "error" and s["exit_code"] == 2
    assert "bad.csv" in s["reason"] and "row 6" in s["reason"]
    assert not (out / "plant.json").exists()


def test_split_delay():
    p = PAPER_PLANT.scaled(delay_add_s=2.5e-3)
    q, D = split_delay(p, 1e-3)
    assert D == 2 and q.delay_s == pytest.approx(0.5e-3)
    q, D = split_delay(PAPER_PLANT.scaled(delay_add_s=0.9999999e-3), 1e-3)
    assert D == 1 and q.delay_s == 0.0
    q, D = split_delay(PAPER_PLANT.scaled(delay_add_s=0.3e-3), 1e-3)
    assert D == 0 and q.delay_s == pytest.approx(0.3e-3)
    assert (q.k, q.wn_rad_s, q.zeta) == (PAPER_PLANT.k, PAPER_PLANT.wn_rad_s, PAPER_PLANT.zeta)
    # a remainder within the delay's resolution is whole frames
    q, D = split_delay(PAPER_PLANT.scaled(delay_add_s=1.0004e-3), 1e-3, tol_s=0.5e-6)
    assert D == 1 and q.delay_s == 0.0
    q, D = split_delay(PAPER_PLANT.scaled(delay_add_s=1.9996e-3), 1e-3, tol_s=0.5e-6)
    assert D == 2 and q.delay_s == 0.0
    q, D = split_delay(PAPER_PLANT.scaled(delay_add_s=1.0004e-3), 1e-3, tol_s=0.1e-6)
    assert D == 1 and q.delay_s == pytest.approx(0.4e-6)


def test_plant_loop_file_keeps_the_whole_modal_plant(tmp_path):
    # the reproduce commands tune and simulate on plant-loop.json: reloaded, it must be the loop's
    # plant, every mode and the feed-through, not the dominant mode alone
    from fsmtune.pipeline.results import LoopSetup
    from fsmtune.plant import PlantModel, load_plant

    p = PlantModel.modal([(-1.2, 2 * math.pi * 640, 0.02), (-1.4, 2 * math.pi * 1000, 0.03)],
                         delay_s=1.14e-3, feedthrough=-0.1)
    q, D = split_delay(p, 1e-3)
    assert D == 1 and q.modes == p.modes and q.feedthrough == p.feedthrough
    setup = LoopSetup(plant=q, delay_frames=D, note="test", scenarios=())
    (tmp_path / "plant-loop.json").write_bytes(setup.files()["plant-loop.json"])
    back = load_plant(tmp_path / "plant-loop.json")
    assert back == q
    w = np.array([10.0, 2 * math.pi * 640, 2 * math.pi * 1000])
    assert np.allclose(back.freqresp(w), q.freqresp(w), rtol=1e-12, atol=0)


def test_task_and_options_are_picklable():
    """What a process pool or Dask sends to a worker: the function and its arguments."""
    opts = RunOptions(kind="pid", baselines=(), budget=TINY_BUDGET, scenarios="paper-table1")
    assert pickle.loads(pickle.dumps(run_unit)) is run_unit
    back = pickle.loads(pickle.dumps(opts))
    assert back == opts and hash(back) == hash(opts)
    assert dict(back.budget) == TINY_BUDGET
    with pytest.raises(ValueError, match="unknown controller kind"):
        RunOptions(kind="lqr")


def test_summary_row_flattens_the_summary():
    s = {"unit": "u1", "status": "ok", "exit_code": 0, "reason": None, "wall_s": 1.5,
         "controller": "pid", "plant": {"k": 2.0, "wn_rad_s": 2 * math.pi * 600, "zeta": 0.7,
                                        "delay_s": 1e-3, "rms_log_error": 0.05},
         "hysteresis": None, "ms": 1.9,
         "scenarios": {"a": {"rmse": 1.0, "max_abs": 2.0, "diverged": False,
                             "ilc_convergence_norm": 0.5},
                       "b": {"rmse": 3.0, "max_abs": 4.0, "diverged": False,
                             "ilc_convergence_norm": 0.7}},
         "baselines": {"integrator": {"a": 2.0, "b": 4.0}, "adrc": {"error": "x"}}}
    r = summary_row(s)
    assert r["fn_hz"] == pytest.approx(600.0) and r["delay_us"] == pytest.approx(1000.0)
    assert r["rmse_a"] == 1.0 and r["max_b"] == 4.0 and r["ilc_norm_max"] == 0.7
    assert r["rmse_mean_integrator"] == 3.0 and r["rmse_mean_adrc"] == "error"


def test_firmware_trial_length_holds_every_scenario():
    """The exported ILC trial (when the set says "the scenario's") is the least common multiple
    of the scenarios' trials: 200 samples for paper-table1 (200, 100, 200, 50)."""
    from fsmtune.controllers.presets import PRESETS
    from fsmtune.pipeline.firmware import _ilc_trial_len
    from fsmtune.sim.scenarios import get_scenarios

    scs = get_scenarios("paper-table1")
    assert [sc.trial_len for sc in scs] == [200, 100, 200, 50]
    n = _ilc_trial_len(PRESETS["paper:improved-adrc-ilc"], scs)
    assert n == 200 and all(n % sc.trial_len == 0 for sc in scs)
    assert _ilc_trial_len(PRESETS["paper:improved-adrc"], scs) is None
    fixed = PRESETS["paper:improved-adrc-ilc"].with_gains(ilc_trial_len=100.0)
    assert _ilc_trial_len(fixed, scs) is None  # the set's own trial is kept


def test_human_summary_of_a_unit(demo_like, capsys):
    from fsmtune.cli.run import _print_unit

    _, s, _ = demo_like
    _print_unit(s)
    err = capsys.readouterr().err
    assert err.startswith("fsmtune run: paper_plant_frf: k = 1.59")
    assert "ccd-10hz: rmse" in err and "report.html" in err


def test_tuner_failures(tmp_path, monkeypatch):
    """The delivered kind's tuner giving up is exit 3 with its reason; a baseline kind's is a row
    of the comparison, not the end of the run."""
    import fsmtune.pipeline.tune_task as pl
    from fsmtune.errors import AcceptanceError

    real = pl._tune

    def fake(plant, kind, *a, **kw):
        if kind == "pid":
            raise AcceptanceError(f"tuning {kind}: no candidate could be simulated", {"why": "test"})
        return real(plant, kind, *a, **kw)

    monkeypatch.setattr(pl, "_tune", fake)
    frf, _ = example_inputs()
    s = run_unit(frf, tmp_path / "a", None, tiny_options(tmp_path, kind="pid", baselines=()))
    assert s["status"] == "rejected" and s["exit_code"] == 3
    assert s["reason"] == "tuning pid: no candidate could be simulated"
    assert not (tmp_path / "a" / "params.json").exists()
    s = run_unit(frf, tmp_path / "b", None, tiny_options(tmp_path))  # integrator + pid baseline
    assert s["status"] == "ok", s["reason"]
    assert s["baselines"]["pid"] == {"error": "tuning pid: no candidate could be simulated"}
    assert not (tmp_path / "b" / "params-pid.json").exists()
    assert "tuning pid: no candidate could be simulated" in (tmp_path / "b" / "report.html").read_text()


def test_c_files_are_what_the_reproduce_command_writes(demo_like, tmp_path):
    """`fsmtune export params.json --c-dir D` (the report's command) writes the same bytes."""
    from fsmtune.cli import main

    out, _, _ = demo_like
    assert main(["export", str(out / "params.json"), "--c-dir", str(tmp_path), "--prefix", "fsm"]) == 0
    for name in ("fsm_gains.h", "fsm_ctrl.h", "fsm_ctrl.c"):
        assert (tmp_path / name).read_bytes() == (out / name).read_bytes(), name


def test_the_exported_c_reproduces_the_prediction_in_the_units_loop(demo_like):
    # the C compiled and run as the controller of the unit's own loop (plant, delay, camera
    # frames, noise and seed of the prediction): the figures of params.json, to float32
    from fsmtune.export.cbuild import find_compiler

    out, s, _ = demo_like
    fc = s["firmware_check"]
    if find_compiler() is None:
        assert "skipped" in fc
        return
    params = json.loads((out / "params.json").read_text())
    pred = {sc["name"]: sc["rmse"] for sc in params["predicted"]["scenarios"]}
    assert set(fc["scenarios"]) == set(pred)
    for name, v in fc["scenarios"].items():
        assert v["predicted_rmse"] == pytest.approx(pred[name], rel=1e-12)
        assert v["c_rmse"] == pytest.approx(pred[name], rel=0.02)
    assert fc["max_rel_diff"] < 0.02
    assert "Firmware check" in (out / "report.html").read_text()
