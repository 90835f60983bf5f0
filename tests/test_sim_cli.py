"""``fsmtune simulate`` per docs/cli.md#simulate: JSON to stdout, summary to stderr, exit codes, plots."""
import json

import pytest

from fsmtune.cli import main


def _run(capsys, *argv):
    rc = main(["simulate", *argv])
    out, err = capsys.readouterr()
    return rc, out, err


def test_json_on_paper_sim(capsys):
    rc, out, err = _run(capsys, "--plant", "paper", "--params", "paper:improved-adrc",
                        "--scenarios", "paper-sim", "--json")
    assert rc == 0
    d = json.loads(out)
    assert d["schema"] == "fsmtune.simulation/1"
    (s,) = d["scenarios"]
    assert s["name"] == "paper-sim" and not s["diverged"] and s["max_abs"] == pytest.approx(0.025, rel=0.2)
    assert "paper-sim" in err and "Traceback" not in err


def test_scenario_file_params_file_and_plots(capsys, tmp_path):
    sc = tmp_path / "sc.toml"
    sc.write_text('[[scenario]]\nname = "ccd-25hz"\ntopology = "ccd"\n'
                  'beam = [{amplitude = 50.0, freq_hz = 25.0}]\nduration_s = 1.0\n'
                  'metric_start_s = 0.5\nnoise_rms = 0.1\n')
    params = tmp_path / "p.json"
    params.write_text(json.dumps({
        "schema": "fsmtune.params/1", "controller": "integrator", "ts_s": 1e-3, "delay_frames": 1,
        "u_max": None, "gains": {"g": 0.34, "g2": 0.05, "leak": 1.0, "k": 1.5915, "ilc_p": 0.3,
                                 "ilc_lead": 2, "ilc_gamma": 0.0},
        "options": {"ilc": True, "ilc_arch": "serial", "ilc_forget": "none"}}))
    plots = tmp_path / "plots"
    rc, out, err = _run(capsys, "--plant", "paper", "--params", str(params), "--scenarios", str(sc),
                        "--plot", str(plots), "--json")
    assert rc == 0, err
    (s,) = json.loads(out)["scenarios"]
    assert s["name"] == "ccd-25hz" and len(s["trial_rmse"]) == 25 and "ilc_convergence_norm" in s
    assert sorted(p.name for p in plots.iterdir()) == ["ccd-25hz-ilc.png", "ccd-25hz.png"]
    assert all(p.read_bytes()[:4] == b"\x89PNG" for p in plots.iterdir())


@pytest.mark.parametrize("args,needle", [
    (["--plant", "missing.json", "--params", "paper:improved-adrc"], "missing.json"),
    (["--plant", "paper", "--params", "paper:nope"], "paper:nope"),
    (["--plant", "paper", "--params", "paper:improved-adrc", "--scenarios", "nope"], "nope"),
    (["--plant", "paper", "--params", "paper:improved-adrc-ilc", "--scenarios", "paper-sim"], "trial length"),
])
def test_bad_input_exit_2(capsys, args, needle):
    rc, out, err = _run(capsys, *args)
    assert rc == 2 and out == "" and needle in err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err


def test_bad_scenario_file(capsys, tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text('{"scenario": [{"name": "x", "topology": "ccd", "duration_s": "long"}]}')
    rc, out, err = _run(capsys, "--plant", "paper", "--params", "paper:improved-adrc",
                        "--scenarios", str(bad))
    assert rc == 2 and str(bad) in err and out == ""
