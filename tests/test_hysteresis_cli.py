"""``fsmtune hysteresis`` end to end: JSON contract, plot, model choice, bad input -> exit 2."""
import json
from pathlib import Path

import numpy as np
import pytest

from fsmtune.cli import main
from fsmtune.identify.hysteresis import SCHEMA, load_hysteresis, read_hysteresis_fit
from fsmtune.identify.hysteresis_models import BoucWen, PrandtlIshlinskii, mean_slope

EXAMPLE = Path(__file__).resolve().parents[1] / "fsmtune" / "data" / "examples" / "hysteresis_loop.csv"
PIEZO = Path(__file__).parent / "data" / "piezo_p885_aye2018"


def _run(capsys, *argv):
    rc = main(["hysteresis", *map(str, argv)])
    out, err = capsys.readouterr()
    return rc, out, err


def test_bundled_example_json_contract(tmp_path, capsys):
    out_json, png = tmp_path / "hysteresis.json", tmp_path / "loop.png"
    rc, out, err = _run(capsys, EXAMPLE, "--out", out_json, "--plot", png, "--json")
    assert rc == 0, err
    d = json.loads(out)
    assert d == json.loads(out_json.read_text())
    assert d["schema"] == SCHEMA and d["version"]
    loops = d["metrics"]["loops"]
    assert [round(l["amplitude"]) for l in loops] == [10, 20, 30]
    for l in loops:
        assert {"amplitude", "width_pct", "area"} <= set(l)
    assert d["metrics"]["max_width_pct"] == max(l["width_pct"] for l in loops)
    assert {"d_p", "alpha", "beta", "gamma", "n", "fit_nrmse_pct"} <= set(d["bouc_wen"])
    assert {"thresholds", "weights", "fit_nrmse_pct"} <= set(d["prandtl_ishlinskii"])
    assert d["units"]["input"] == "V" and d["units"]["output"] == "urad"
    assert d["source"]["file"] == EXAMPLE.name and d["simulator"]["model"] == "bouc-wen"
    # the script's known truth (scripts/make_example_hysteresis.py)
    assert d["bouc_wen"]["d_p"] == pytest.approx(2.0, rel=0.02)
    assert d["bouc_wen"]["alpha"] == pytest.approx(0.4, abs=0.02)
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "max width" in err
    sim = load_hysteresis(out_json)
    assert isinstance(sim, BoucWen)


def test_model_flag_marks_pi_for_the_simulator(tmp_path, capsys):
    out_json = tmp_path / "h.json"
    rc, _, err = _run(capsys, EXAMPLE, "--model", "pi", "--out", out_json)
    assert rc == 0, err
    sim = load_hysteresis(out_json)
    assert isinstance(sim, PrandtlIshlinskii)
    fit = read_hysteresis_fit(out_json)
    assert fit.bw_nrmse_pct > 0 and fit.pi_nrmse_pct > 0      # both reported
    # the simulator form is normalised: v ~ u on average, and v = 0 at rest
    u = 20 * np.sin(np.linspace(0, 6 * np.pi, 600))
    v = sim.simulate(u, np.zeros(len(sim.thresholds)))
    assert mean_slope(u, v) == pytest.approx(1.0, abs=0.05)
    from fsmtune.controllers.base import NUMPY
    st, v0 = sim.step(NUMPY, sim.init_state(), 0.0)
    assert v0 == 0.0


def test_real_piezo_log_as_csv(tmp_path, capsys):
    raw = np.loadtxt(PIEZO / "Model_Vi_Do.dat")
    f = tmp_path / "piezo.csv"
    t = np.arange(raw.shape[0]) * 0.005
    f.write_text("t,voltage (V),position (um)\n"
                 + "\n".join(f"{a:.3f},{b:.6f},{c:.6f}" for a, b, c in zip(t, raw[:, 0], raw[:, 4])))
    rc, out, err = _run(capsys, f, "--json")
    assert rc == 0, err
    d = json.loads(out)
    assert abs(d["metrics"]["max_width_pct"] - 23.0) < 1.0          # SOURCE.txt: 23.0 %
    rc, out, err = _run(capsys, f, "--json", "--output-lag", "1")
    assert json.loads(out)["metrics"]["max_width_pct"] < 21.0          # sensor lag removed
    assert json.loads(out)["output_lag_samples"] == 1


def _write(tmp_path, text, name="bad.csv"):
    p = tmp_path / name
    p.write_text(text)
    return p


def _good_rows(n=400):
    t = np.arange(n) * 1e-3
    u = -np.cos(2 * np.pi * 5 * t)
    return t, u, 2 * u


@pytest.mark.parametrize("case, expect", [
    ("decreasing", r"bad.csv, row 12, column 't': time not strictly increasing"),
    ("missing", r"bad.csv: no output column"),
    ("text", r"bad.csv, row 6, column 'y': not a number"),
    ("ramp", r"bad.csv: no full cycle"),
    ("empty", r"bad.csv: empty file"),
])
def test_bad_input_exit_2_one_line_no_output(tmp_path, capsys, case, expect):
    t, u, y = _good_rows()
    rows = [f"{a},{b},{c}" for a, b, c in zip(t, u, y)]
    header = "t,u,y"
    if case == "decreasing":
        rows[10] = f"{t[5]},{u[10]},{y[10]}"
    elif case == "missing":
        header = "t,u,z"
    elif case == "text":
        rows[4] = f"{t[4]},{u[4]},oops"
    elif case == "ramp":
        rows = [f"{a},{a},{2 * a}" for a in t]
    text = "" if case == "empty" else header + "\n" + "\n".join(rows) + "\n"
    f = _write(tmp_path, text)
    out_json, png = tmp_path / "h.json", tmp_path / "loop.png"
    rc, out, err = _run(capsys, f, "--out", out_json, "--plot", png)
    assert rc == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err
    import re
    assert re.search(expect, lines[0]), lines[0]
    assert not out_json.exists() and not png.exists()
    assert list(tmp_path.iterdir()) == [f]


def test_fit_that_fails_its_acceptance_test_exits_3(tmp_path, capsys):
    t, u, _ = _good_rows(2000)
    y = np.random.default_rng(0).standard_normal(t.size)       # no relation to the input
    f = _write(tmp_path, "t,u,y\n" + "\n".join(f"{a},{b},{c}" for a, b, c in zip(t, u, y)))
    out_json = tmp_path / "h.json"
    rc, out, err = _run(capsys, f, "--out", out_json, "--json")
    assert rc == 3 and "NRMSE" in err
    assert json.loads(out)["schema"] == SCHEMA              # the JSON still says why
    assert not out_json.exists()


def test_ten_thousand_samples_under_60_s(tmp_path, capsys):
    import time

    from fsmtune.identify.hysteresis_models import BoucWen

    t = np.arange(10_000) / 5000.0
    amp = np.where(t < 1.0, 0.8, 1.8)
    u = -amp * np.cos(2 * np.pi * 10 * t)
    v = BoucWen(12.0, 0.35, 0.05, -0.02, 2.5, substeps=1).simulate(u)
    y = v + 0.004 * np.ptp(v) * np.random.default_rng(2).standard_normal(t.size)
    f = _write(tmp_path, "time_s,input,output\n"
               + "\n".join(f"{a:.6f},{b:.6f},{c:.6f}" for a, b, c in zip(t, u, y)), "big.csv")
    t0 = time.perf_counter()
    rc, out, err = _run(capsys, f, "--json", "--plot", tmp_path / "p.png")
    elapsed = time.perf_counter() - t0
    assert rc == 0, err
    assert elapsed < 60.0
    d = json.loads(out)
    assert d["bouc_wen"]["n"] == pytest.approx(2.5, abs=0.2)
    assert d["bouc_wen"]["fit_nrmse_pct"] < 1.0


def test_bad_hysteresis_json_names_the_file(tmp_path):
    from fsmtune.errors import InputError

    f = tmp_path / "h.json"
    f.write_text('{"schema": "fsmtune.plant/1"}')
    with pytest.raises(InputError, match=r"h.json: schema 'fsmtune.plant/1'"):
        load_hysteresis(f)
    f.write_text('{"schema": "%s", "metrics": {"loops": []}}' % SCHEMA)
    with pytest.raises(InputError, match=r"h.json: not a valid hysteresis file"):
        load_hysteresis(f)
    f.write_text('{"schema": ')
    with pytest.raises(InputError, match=r"h.json, row 1"):
        load_hysteresis(f)


def test_the_fit_does_not_depend_on_the_blas_threads(tmp_path):
    # the simulator's model is divided by its mean slope: a threaded BLAS dot sums in an order
    # that depends on its thread count, and one bit of the slope moved the demo's tuned gains
    import os
    import subprocess
    import sys

    root = Path(__file__).resolve().parents[1]
    out = {}
    for n in ("1", "2"):
        env = {**os.environ, "OMP_NUM_THREADS": n, "OPENBLAS_NUM_THREADS": n,
               "PYTHONPATH": str(root)}
        f = tmp_path / f"h{n}.json"
        subprocess.run([sys.executable, "-m", "fsmtune", "hysteresis", str(EXAMPLE), "--out", str(f)],
                       env=env, check=True, capture_output=True)
        out[n] = json.loads(f.read_text())
    assert out["1"] == out["2"]
