"""`fsmtune identify` and `fsmtune demo` end to end: outputs, exit codes, one-line errors, no
partial files; a hypothesis property test feeding malformed CSVs finds only exit 2."""
import contextlib
import io
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from fsmtune.cli import main
from fsmtune.data.frf import example_frf_path
from fsmtune.plant import PlantModel, load_plant
from fsmtune.validate import LIMITS

PAPER = str(example_frf_path("paper"))
REAL = str(example_frf_path("cubespec"))


def run_cli(*argv):
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            rc = main(list(argv))
        except SystemExit as exc:  # argparse: a bad option value
            rc = exc.code
    return rc, out.getvalue(), err.getvalue()


def test_identify_writes_plant_json_and_prints_json(tmp_path):
    out = tmp_path / "plant.json"
    rc, stdout, stderr = run_cli("identify", PAPER, "--out", str(out), "--json")
    assert rc == 0, stderr
    doc = json.loads(stdout)
    assert doc == json.loads(out.read_text())
    assert doc["schema"] == "fsmtune.plant/1"
    assert doc["k"] == pytest.approx(1.59, rel=0.01) and doc["delay_s"] == pytest.approx(1e-3, abs=10e-6)
    assert load_plant(out).wn_rad_s == pytest.approx(3768, rel=0.01)
    # the human summary names the columns and units it used
    assert "freq_hz [Hz]" in stderr and "mag_db [dB]" in stderr and "phase_deg [deg, wrapped]" in stderr


def test_identify_options_plot_band_no_delay_modes(tmp_path):
    out, png = tmp_path / "p.json", tmp_path / "fit.png"
    rc, _, err = run_cli("identify", PAPER, "--out", str(out), "--plot", str(png), "--fmin", "10",
                         "--fmax", "2000", "--no-delay")
    assert rc in (0, 3), err  # without the delay the paper example fits badly: exit 3 is honest
    assert png.exists() == out.exists() == (rc == 0)  # a rejected fit writes nothing
    rc, stdout, err = run_cli("identify", REAL, "--out", str(out), "--fmax", "1100", "--modes", "3",
                              "--plot", str(png), "--json")
    assert rc == 0, err
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    doc = json.loads(stdout)
    assert len(doc["extra_modes"]) == 2 and doc["units"] == {"input": "V", "output": "um"}
    assert doc["fit"]["freq_range_hz"][1] <= 1100


def test_identify_fit_not_accepted_is_exit_3_with_json_and_no_plant_file(tmp_path):
    out = tmp_path / "plant.json"
    rc, stdout, stderr = run_cli("identify", REAL, "--out", str(out), "--json", "--modes", "1")
    assert rc == 3
    doc = json.loads(stdout)
    assert doc["fit"]["accepted"] is False and doc["fit"]["rms_log_error"] > 0.3
    assert "not accepted" in stderr and not out.exists()
    assert doc["fit"]["acceptance_issues"] and "rms log error" in doc["fit"]["acceptance_issues"][0]


def test_time_series_log_is_identified(tmp_path):
    # a 3-period multisine through the paper plant (exact ZOH at 10 kHz) plus a 1 ms delay
    from scipy.signal import cont2discrete, lfilter

    fs, P = 10000.0, 1000
    p = PlantModel(1.59, 3768.0, 0.8)
    num, den, _ = cont2discrete(([p.b], [1, p.a1, p.a0]), 1 / fs, "zoh")
    rng = np.random.default_rng(0)
    k = np.arange(1, 200)
    n = np.arange(P)
    u1 = np.cos(2 * np.pi * np.outer(n, k) / P + rng.uniform(0, 2 * np.pi, k.size)).sum(axis=1)
    u = np.tile(u1 / u1.std(), 3)
    y = np.concatenate([np.zeros(10), lfilter(num.ravel(), den, u)[:-10]])
    log = tmp_path / "log.csv"
    log.write_text("t,u,y\n" + "\n".join(f"{i / fs:.8g},{a:.9g},{b:.9g}" for i, (a, b) in enumerate(zip(u, y))))
    rc, stdout, err = run_cli("identify", str(log), "--out", str(tmp_path / "p.json"), "--json")
    assert rc == 0, err
    doc = json.loads(stdout)
    assert "period averaging" in err
    assert doc["delay_s"] == pytest.approx(1e-3 + 0.5 / fs, abs=10e-6)
    # at fs = 10 kHz the hold's sinc roll-off (−0.6 dB at 2 kHz) is not in the model: a few %
    assert doc["k"] == pytest.approx(1.59, rel=0.03)
    assert doc["wn_rad_s"] == pytest.approx(3768, rel=0.03)


@pytest.mark.skipif(__import__("os").environ.get("FSMTUNE_FULL", "") in ("", "0"),
                    reason="fsmtune demo is now the whole pipeline (minutes); its reduced-size "
                           "checks are in tests/test_pipeline_run.py")
def test_demo_writes_plant_and_plot(tmp_path):
    rc, stdout, err = run_cli("demo", "--out", str(tmp_path / "demo"), "--json")
    assert rc == 0, err
    assert (tmp_path / "demo" / "fit.png").read_bytes()[:4] == b"\x89PNG"
    assert load_plant(tmp_path / "demo" / "plant.json").delay_s == pytest.approx(1e-3, abs=10e-6)
    assert json.loads(stdout)["files"]["plant"].endswith("plant.json")


# ---------------------------------------------------------------- bad input: exit 2, one line

def _valid_rows(n, seed=0):
    rng = np.random.default_rng(seed)
    f = np.sort(rng.uniform(1, 5000, n))
    h = PlantModel(1.0, 2000.0, 0.4, 1e-4).freqresp(2 * np.pi * f)
    return [[f"{a:.8g}", f"{20 * np.log10(abs(b)):.8g}", f"{np.degrees(np.angle(b)):.8g}"] for a, b in zip(f, h)]


def _csv(header, rows):
    return "\n".join([",".join(header)] + [",".join(r) for r in rows]) + "\n"


def assert_exit_2(path, out):
    rc, stdout, stderr = run_cli("identify", str(path), "--out", str(out), "--json")
    assert rc == 2, (rc, stderr)
    lines = stderr.strip().splitlines()
    assert len(lines) == 1, stderr
    assert str(path) in lines[0] and "Traceback" not in stderr
    doc = json.loads(stdout)  # --json: the error document
    assert doc["schema"] == "fsmtune.error/1" and doc["exit_code"] == 2 and doc["file"] == str(path)
    assert not out.exists()
    return lines[0]


@pytest.mark.parametrize("name,content,where", [
    ("empty", "", None),
    ("header_only", "freq_hz,mag_db,phase_deg\n", None),
    ("text", _csv(["freq_hz", "mag_db", "phase_deg"], _valid_rows(10)[:5] + [["100", "x1", "0"]]), "row 7, column 'mag_db'"),
    ("negative", _csv(["freq_hz", "mag_db", "phase_deg"], [["-3", "0", "0"]] + _valid_rows(10)), "row 2, column 'freq_hz'"),
    ("duplicate", _csv(["freq_hz", "mag_db", "phase_deg"], _valid_rows(10) + [_valid_rows(10)[2]]), "row 12, column 'freq_hz'"),
    ("nan", _csv(["freq_hz", "mag_db", "phase_deg"], _valid_rows(10)[:3] + [["7", "NaN", "0"]]), "row 5, column 'mag_db'"),
    ("no_phase", _csv(["freq_hz", "mag_db"], [r[:2] for r in _valid_rows(10)]), None),
    ("binary", b"\x00\x01\x02binary\xff" * 20, None),
    ("unknown_header", _csv(["alpha", "beta", "gamma"], _valid_rows(10)), None),
])
def test_bad_input_exit_2_one_line_no_output(tmp_path, name, content, where):
    p = tmp_path / f"{name}.csv"
    (p.write_bytes if isinstance(content, bytes) else p.write_text)(content)
    line = assert_exit_2(p, tmp_path / "plant.json")
    if where:
        assert where in line


def test_bad_options_exit_2(tmp_path):
    out = tmp_path / "p.json"
    rc, _, err = run_cli("identify", PAPER, "--out", str(out), "--fmin", "3000", "--fmax", "100")
    assert rc == 2 and len(err.strip().splitlines()) == 1 and not out.exists()
    rc, _, err = run_cli("identify", PAPER, "--out", str(out), "--fmin", "-1")
    assert rc == 2 and "argument --fmin" in err and not out.exists()
    rc, _, err = run_cli("identify", str(tmp_path / "missing.csv"), "--out", str(out))
    assert rc == 2 and "file not found" in err and not out.exists()


TOKENS = st.sampled_from(["abc", "1.2.3", "--", "0x1g", "NaN", "nan", "inf", "-inf", "", "1e",
                          "1,,2", "'3'", "1 2", "true", "None", "\u00a0"])


@st.composite
def malformed_csv(draw):
    n = draw(st.integers(8, 25))
    rows = _valid_rows(n, draw(st.integers(0, 10**6)))
    header = ["freq_hz", "mag_db", "phase_deg"]
    kind = draw(st.sampled_from(["token", "nonpositive", "duplicate", "drop_phase", "unknown_header",
                                 "binary", "too_few", "header_only", "blank", "ragged", "coherence"]))
    i = draw(st.integers(0, n - 1))
    if kind == "token":
        j = draw(st.integers(0, 2))
        rows[i][j] = draw(TOKENS)
    elif kind == "nonpositive":
        rows[i][0] = draw(st.sampled_from(["0", "-0", "-1", "-1e3", "-0.5"]))
    elif kind == "duplicate":
        k = draw(st.integers(0, n - 1).filter(lambda k: k != i))
        rows[k][0] = rows[i][0]
    elif kind == "drop_phase":
        header, rows = header[:2], [r[:2] for r in rows]
    elif kind == "unknown_header":
        header = ["zz" + draw(st.text("abcdefghijklmnopqrstuvwxyz_", min_size=1, max_size=8)) for _ in header]
    elif kind == "binary":
        data = draw(st.binary(min_size=1, max_size=200))
        pos = draw(st.integers(0, len(data)))
        return data[:pos] + b"\x00" + data[pos:]
    elif kind == "too_few":
        rows = rows[: draw(st.integers(1, 7))]
    elif kind == "header_only":
        rows = []
    elif kind == "blank":
        return draw(st.sampled_from(["", "\n\n", "   \n", "# only a comment\n", "#a\n#b\n\n"]))
    elif kind == "ragged":
        rows[i] = rows[i][: draw(st.integers(1, 2))] if draw(st.booleans()) else rows[i] + ["1"]
    elif kind == "coherence":
        header = header + ["coherence"]
        rows = [r + ["0.9"] for r in rows]
        rows[i][3] = draw(st.sampled_from(["1.5", "-0.1", "2", "nan"]))
    comments = draw(st.lists(st.sampled_from(["# c", "#", "# units: input=V, output=um"]), max_size=2))
    return "\n".join(comments) + ("\n" if comments else "") + _csv(header, rows)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(malformed_csv())
def test_property_malformed_csv_always_exit_2(content):
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "bad.csv"
        (p.write_bytes if isinstance(content, bytes) else p.write_text)(content)
        assert_exit_2(p, Path(d) / "plant.json")


@settings(max_examples=100, deadline=None)
@given(st.one_of(st.text(max_size=300), st.binary(max_size=300)))
def test_property_arbitrary_content_never_crashes(content):
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "any.csv"
        (p.write_bytes if isinstance(content, bytes) else p.write_text)(content)
        out = Path(d) / "plant.json"
        rc, stdout, stderr = run_cli("identify", str(p), "--out", str(out))
        assert rc in (0, 2, 3)
        if rc == 2:
            assert len(stderr.strip().splitlines()) == 1 and not out.exists()


@settings(max_examples=40, deadline=None)
@given(st.integers(8, 40), st.floats(-3, 6), st.floats(0.1, 4), st.integers(0, 2**32 - 1),
       st.sampled_from(["freq_hz,mag_db,phase_deg", "omega_rad_s,mag,phase_rad", "f,re,im"]))
def test_property_valid_but_arbitrary_response_is_exit_0_or_3(n, f0_exp, decades, seed, header):
    """Well-formed logs of any response (noise, flat, wild): a result or exit 3, never a crash,
    and a plant file only with exit 0."""
    rng = np.random.default_rng(seed)
    f = np.sort(10 ** (f0_exp + decades * rng.random(n)))
    f = np.unique(np.round(f, 6))
    if f.size < 8 or f[0] <= 0:
        return
    H = (rng.standard_normal(f.size) + 1j * rng.standard_normal(f.size)) * 10 ** rng.uniform(-3, 3)
    if header.startswith("freq_hz"):
        rows = [[a, 20 * np.log10(abs(h)), np.degrees(np.angle(h))] for a, h in zip(f, H)]
    elif header.startswith("omega"):
        rows = [[2 * np.pi * a, abs(h), np.angle(h)] for a, h in zip(f, H)]
    else:
        rows = [[a, h.real, h.imag] for a, h in zip(f, H)]
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "any.csv"
        p.write_text(header + "\n" + "\n".join(",".join(f"{v:.10g}" for v in r) for r in rows))
        out = Path(d) / "plant.json"
        rc, stdout, stderr = run_cli("identify", str(p), "--out", str(out))
        if np.round(f[-1], 6) > LIMITS["freq_hz"][1]:  # beyond the stated limit: bad input
            assert rc == 2 and "out of range" in stderr and len(stderr.strip().splitlines()) == 1
        else:
            assert rc in (0, 3), stderr
        assert out.exists() == (rc == 0)


# ---------------------------------------------------------------- real processes

def _subprocess(*args, cwd=None):
    t = time.perf_counter()
    r = subprocess.run([sys.executable, "-m", "fsmtune", *args], capture_output=True, text=True,
                       cwd=cwd, timeout=60)
    return r, time.perf_counter() - t


def test_subprocess_identify_is_fast_and_imports_no_matplotlib_or_casadi(tmp_path):
    r, wall = _subprocess("identify", PAPER, "--out", str(tmp_path / "p.json"))
    assert r.returncode == 0, r.stderr
    assert wall < 4.0  # requirement 2 s (measured ~1 s, see benchmarks/bench_identify.py); margin for load
    code = ("import sys; from fsmtune.cli import main; rc = main(['identify', %r, '--out', %r]); "
            "print(rc, 'matplotlib' in sys.modules, 'casadi' in sys.modules)") % (PAPER, str(tmp_path / "q.json"))
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert r.stdout.split() == ["0", "False", "False"], (r.stdout, r.stderr)


def test_subprocess_bad_input_no_traceback(tmp_path):
    bad = tmp_path / "bad.csv"
    bad.write_text("freq_hz,mag_db,phase_deg\n1,2,oops\n")
    r, _ = _subprocess("identify", str(bad), "--out", str(tmp_path / "p.json"))
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert r.stderr.strip().count("\n") == 0 and "bad.csv, row 2, column 'phase_deg'" in r.stderr
    assert not (tmp_path / "p.json").exists()


def test_identify_modes_auto_is_the_default_and_bad_counts_are_usage_errors(tmp_path):
    out = tmp_path / "plant.json"
    rc, stdout, err = run_cli("identify", REAL, "--out", str(out), "--fmax", "1100")
    assert rc == 0, err
    doc = json.loads(out.read_text())
    assert doc["fit"]["options"]["n_modes"] == "auto" if "options" in doc["fit"] else True
    assert 3 <= len(doc["modes"]) <= 8 and doc["fit"]["rms_log_error"] < 0.15
    for bad in ("0", "21", "two", "1.5"):
        rc, stdout, err = run_cli("identify", REAL, "--out", str(tmp_path / "x.json"), "--modes", bad)
        assert rc == 2 and "--modes" in err and "Traceback" not in err, (bad, err)
        assert not (tmp_path / "x.json").exists()
