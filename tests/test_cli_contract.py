"""The output contract of every command (docs/cli.md#exit-statuses, #output-files,
#error-document): bad input or usage is exit 2 with one stderr line naming the file or option,
no traceback, nothing written and nothing stale left; outputs are all or nothing; ``--json``
prints an ``fsmtune.error/1`` document on failure.

Small inputs throughout (the bundled example logs, the preset parameter sets, the cheapest
pipeline: integrator, no baselines, fast budget, two short scenarios).
"""
from __future__ import annotations

import contextlib
import io
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from fsmtune.cli import main
from fsmtune.data.frf import example_frf_path

from test_pipeline_run import SHORT_TOML

PAPER = str(example_frf_path("paper"))
LOOP = str(Path(PAPER).parent / "hysteresis_loop.csv")
TUNED = Path(__file__).parent / "data" / "export_ilc_tuned.json"
FSMTUNE = [sys.executable, "-m", "fsmtune"]


def cli(*argv):
    """``fsmtune argv`` in process: (exit status, stdout, stderr); argparse's exit included."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            rc = main([str(a) for a in argv])
        except SystemExit as exc:
            rc = exc.code
    return rc, out.getvalue(), err.getvalue()


def listing(root) -> dict:
    """Every file under ``root`` with its bytes (hidden temporaries included)."""
    root = Path(root)
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def assert_one_line_error(rc, err, *names, code=2):
    assert rc == code, err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert "Traceback" not in err
    for n in names:
        assert str(n)[:40] in lines[0], (n, lines[0])
    return lines[0]


@pytest.fixture
def short(tmp_path):
    p = tmp_path / "short.toml"
    p.write_text(SHORT_TOML)
    return p


def bad_csv(tmp_path) -> Path:
    p = tmp_path / "bad.csv"
    p.write_text("freq_hz,mag_db,phase_deg\n" + "".join(f"{10 * (i + 1)},0,-{i}\n" for i in range(12))
                 .replace("50,0,-4", "50,abc,-4"))
    return p


FAST_RUN = ["--controller", "integrator", "--baselines", "", "--budget", "fast", "--no-robust"]


# ---------------------------------------------------------------- 1. nothing stale, nothing partial

def test_run_failure_after_a_good_run_leaves_no_stale_firmware(tmp_path, short):
    out = tmp_path / "out"
    rc, _, err = cli("run", PAPER, "--out", out, "--scenarios", short, *FAST_RUN)
    assert rc == 0, err
    assert {"plant.json", "params.json", "plant-loop.json", "fsm_gains.h", "fsm_ctrl.c"} <= set(listing(out))
    rc, _, err = cli("run", bad_csv(tmp_path), "--out", out, "--scenarios", short, *FAST_RUN)
    assert_one_line_error(rc, err, "bad.csv", "row 6")
    files = listing(out)
    assert sorted(files) == ["report.html", "summary.json"]  # the old unit is gone as a whole
    s = json.loads(files["summary.json"])
    assert s["status"] == "error" and "bad.csv" in s["reason"]
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".out.")]  # no temporaries


def test_run_refuses_a_foreign_folder_and_one_holding_its_input(tmp_path, short):
    foreign = tmp_path / "mine"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("keep me")
    before = listing(foreign)
    rc, _, err = cli("run", PAPER, "--out", foreign, "--scenarios", short, *FAST_RUN)
    assert_one_line_error(rc, err, "--out", "mine")
    assert listing(foreign) == before
    inside = tmp_path / "unit"
    inside.mkdir()
    frf = inside / "u.csv"
    shutil.copy(PAPER, frf)
    rc, _, err = cli("run", frf, "--out", inside, "--scenarios", short, *FAST_RUN)
    assert_one_line_error(rc, err, "--out", "u.csv")
    assert frf.read_bytes() == Path(PAPER).read_bytes()


def test_export_is_all_or_nothing(tmp_path):
    c = tmp_path / "c"
    rc, _, err = cli("export", "paper:improved-adrc-ilc", "--c-dir", c, "--ilc-trial-len", 200)
    assert rc == 0, err
    before = listing(c)
    # a directory where a C file goes: refused before anything is written
    (c / "fsm_ctrl.c").unlink()
    (c / "fsm_ctrl.c").mkdir()
    rc, _, err = cli("export", "paper:improved-adrc", "--c-dir", c)
    assert_one_line_error(rc, err, "--c-dir", "fsm_ctrl.c")
    assert listing(c) == {k: v for k, v in before.items() if k != "fsm_ctrl.c"}
    # an unwritable TOML destination (under a regular file): the C files stay the old ones
    (c / "fsm_ctrl.c").rmdir()
    (c / "fsm_ctrl.c").write_bytes(before["fsm_ctrl.c"])
    (tmp_path / "plain").write_text("x")
    rc, _, err = cli("export", "paper:improved-adrc", "--c-dir", c, "--toml", tmp_path / "plain" / "q.toml")
    assert_one_line_error(rc, err, "--toml")
    assert listing(c) == before


def test_write_files_rolls_back_when_a_rename_fails(tmp_path, monkeypatch):
    from fsmtune import _io
    from fsmtune.errors import InputError

    a, b = tmp_path / "a.h", tmp_path / "sub" / "b.c"
    a.write_text("old a")
    real = os.replace
    calls = []

    def failing(src, dst):
        calls.append(dst)
        if str(dst) == str(b):
            raise OSError(28, "No space left on device")
        return real(src, dst)

    monkeypatch.setattr(_io.os, "replace", failing)
    with pytest.raises(InputError, match="No space left"):
        _io.write_files({a: "new a", b: "new b"})
    monkeypatch.undo()
    assert a.read_text() == "old a" and not (tmp_path / "sub").exists()
    assert [p.name for p in tmp_path.iterdir()] == ["a.h"]  # no temporaries or backups


def test_identify_and_hysteresis_leave_no_plot_when_out_fails(tmp_path):
    (tmp_path / "taken").mkdir()
    png = tmp_path / "fit.png"
    rc, _, err = cli("identify", PAPER, "--out", tmp_path / "taken", "--plot", png)
    assert_one_line_error(rc, err, "--out")
    assert not png.exists()
    loop_png = tmp_path / "loop.png"
    rc, _, err = cli("hysteresis", LOOP, "--out", tmp_path / "taken", "--plot", loop_png)
    assert_one_line_error(rc, err, "--out")
    assert not loop_png.exists()
    assert sorted(os.listdir(tmp_path)) == ["taken"]


def test_identify_rejected_fit_writes_nothing(tmp_path):
    rng = np.random.default_rng(1)
    junk = tmp_path / "junk.csv"
    junk.write_text("freq_hz,mag_db,phase_deg\n" + "".join(
        f"{f:.6g},{rng.normal(0, 15):.4f},{rng.uniform(-180, 180):.3f}\n" for f in np.geomspace(5, 5000, 40)))
    rc, out, err = cli("identify", junk, "--out", tmp_path / "p.json", "--plot", tmp_path / "fit.png", "--json")
    assert rc == 3, err
    doc = json.loads(out)
    assert doc["schema"] == "fsmtune.plant/1" and doc["error"]["exit_code"] == 3
    assert "not accepted" in doc["error"]["message"]
    assert sorted(os.listdir(tmp_path)) == ["junk.csv"]


# ---------------------------------------------------------------- 2. bad output paths, before computing

def _long_name():
    return "n" * 300 + ".json"


@pytest.mark.parametrize("case", ["existing-dir", "under-file", "empty", "long-name", "path-max"])
def test_identify_bad_out_path(tmp_path, case):
    (tmp_path / "d").mkdir()
    (tmp_path / "f").write_text("x")
    path = {"existing-dir": tmp_path / "d", "under-file": tmp_path / "f" / "p.json", "empty": "",
            "long-name": tmp_path / _long_name(),
            "path-max": tmp_path.joinpath(*["p" * 200] * 25) / "p.json"}[case]
    before = listing(tmp_path)
    rc, _, err = cli("identify", PAPER, "--out", path)
    assert_one_line_error(rc, err, "--out")
    assert listing(tmp_path) == before


@pytest.mark.parametrize("argv,option", [
    (["hysteresis", LOOP, "--plot", "{f}/loop.png"], "--plot"),
    (["simulate", "--plant", "paper", "--params", "paper:improved-adrc", "--plot", "{f}"], "--plot"),
    (["tune", "--plant", "paper", "--out", "{d}"], "--out"),
    (["run", PAPER, "--out", "{f}/out"], "--out"),
    (["demo", "--out", "{f}"], "--out"),
    (["export", "paper:improved-adrc", "--c-dir", "{f}/c"], "--c-dir"),
    (["export", "paper:improved-adrc", "--toml", "{d}"], "--toml"),
    (["export", "paper:improved-adrc", "--c-dir", "{d}/c", "--prefix", "p" * 300], "--prefix"),
    (["run", PAPER, "--out", "{d}/o", "--prefix", "p" * 300], "--prefix"),
    (["run", PAPER, "--out", "{d}/" + _long_name()], "--out"),
])
def test_bad_output_path_is_exit_2_before_any_computation(tmp_path, argv, option):
    (tmp_path / "d").mkdir()
    (tmp_path / "f").write_text("x")
    argv = [a.format(d=tmp_path / "d", f=tmp_path / "f") for a in argv]
    before = listing(tmp_path)
    t0 = time.perf_counter()
    rc, out, err = cli(*argv, "--json")
    assert time.perf_counter() - t0 < 5  # refused up front, not after a tune
    assert_one_line_error(rc, err, option)
    doc = json.loads(out)
    assert doc["schema"] == "fsmtune.error/1" and doc["exit_code"] == 2
    assert listing(tmp_path) == before


def test_unwritable_directory_is_exit_2(tmp_path):
    """As a user without write permission (root ignores permission bits: the check runs as
    ``nobody`` then)."""
    locked = tmp_path / "locked"
    locked.mkdir()
    if os.geteuid() == 0:
        os.chmod(tmp_path, 0o755)
        os.chmod(locked, 0o755)
        try:
            probe = subprocess.run([sys.executable, "-c", "import fsmtune"], user=65534,
                                   capture_output=True, cwd="/")
        except OSError:
            probe = None
        if probe is None or probe.returncode != 0:
            pytest.skip("cannot run fsmtune as an unprivileged user here (see the next test)")
        kw = {"user": 65534}
    else:
        os.chmod(locked, 0o555)
        kw = {}
    try:
        r = subprocess.run([*FSMTUNE, "identify", PAPER, "--out", str(locked / "p.json")],
                           capture_output=True, text=True, cwd="/", timeout=60, **kw)
    finally:
        os.chmod(locked, 0o755)
    line = assert_one_line_error(r.returncode, r.stderr, "--out")
    assert "permission" in line or "not writable" in line
    assert os.listdir(locked) == []


def test_unwritable_directory_seen_by_access_is_exit_2(tmp_path, monkeypatch):
    """The same check in process, with ``os.access`` reporting the directory read-only (what a
    non-root user gets on a 0o555 directory or a read-only mount)."""
    from fsmtune import _io

    locked = tmp_path / "locked"
    locked.mkdir()
    real = os.access
    monkeypatch.setattr(_io.os, "access",
                        lambda p, mode: False if Path(p) == locked else real(p, mode))
    rc, _, err = cli("identify", PAPER, "--out", locked / "p.json")
    assert "permission denied" in assert_one_line_error(rc, err, "--out", "locked")
    rc, _, err = cli("export", "paper:improved-adrc", "--c-dir", locked)
    assert "not writable" in assert_one_line_error(rc, err, "--c-dir", "locked")
    assert os.listdir(locked) == []


def test_outputs_never_overwrite_an_input(tmp_path):
    frf = tmp_path / "f.csv"
    shutil.copy(PAPER, frf)
    rc, _, err = cli("identify", frf, "--out", frf)
    assert_one_line_error(rc, err, "--out", "input")
    (tmp_path / "link.csv").symlink_to(frf)
    rc, _, err = cli("identify", frf, "--plot", tmp_path / "link.csv")
    assert_one_line_error(rc, err, "--plot", "input")
    q = tmp_path / "q.json"
    shutil.copy(TUNED, q)
    rc, _, err = cli("export", q, "--toml", q)
    assert_one_line_error(rc, err, "--toml", "input")
    assert frf.read_bytes() == Path(PAPER).read_bytes() and q.read_bytes() == TUNED.read_bytes()


# ---------------------------------------------------------------- 3. no noise, numeric failures

def _overflowing_frf(tmp_path) -> Path:
    """|H| = 1e300 everywhere: the fit's linear algebra fails on it (not finite / SVD)."""
    p = tmp_path / "huge.csv"
    p.write_text("freq_hz,mag_db,phase_deg\n"
                 + "".join(f"{f:.6g},6000,-10\n" for f in np.geomspace(5, 5000, 40)))
    return p


def test_numeric_failure_is_one_line_exit_2_without_warnings(tmp_path):
    huge = _overflowing_frf(tmp_path)
    r = subprocess.run([*FSMTUNE, "identify", str(huge), "--out", str(tmp_path / "p.json"), "--json"],
                       capture_output=True, text=True, timeout=60, env={**os.environ, "PYTHONWARNINGS": "default"})
    line = assert_one_line_error(r.returncode, r.stderr, "huge.csv")
    assert line.startswith("fsmtune identify: ") and "Warning" not in r.stderr
    doc = json.loads(r.stdout)
    assert doc["schema"] == "fsmtune.error/1" and doc["file"] == str(huge)
    assert not (tmp_path / "p.json").exists()


def test_run_numeric_failure_is_the_units_bad_input(tmp_path, short):
    huge = _overflowing_frf(tmp_path)
    out = tmp_path / "out"
    rc, stdout, err = cli("run", huge, "--out", out, "--scenarios", short, *FAST_RUN, "--json")
    assert_one_line_error(rc, err, "huge.csv")
    s = json.loads(stdout)
    assert s["status"] == "error" and s["exit_code"] == 2 and "huge.csv" in s["reason"]
    assert sorted(listing(out)) == ["report.html", "summary.json"]


def test_warnings_are_silenced_and_other_exceptions_are_not_swallowed(monkeypatch):
    import warnings

    import fsmtune.cli.export as export_cli

    def noisy(args):
        np.log(np.zeros(2))  # a numpy RuntimeWarning (divide by zero)
        warnings.warn("library noise", UserWarning)
        return 0

    monkeypatch.setattr(export_cli, "run", noisy)
    rc, out, err = cli("export", "paper:improved-adrc", "--toml", "unused.toml")
    assert (rc, out, err) == (0, "", "")

    def defect(args):
        raise KeyError("a real bug")

    monkeypatch.setattr(export_cli, "run", defect)
    with pytest.raises(KeyError):
        cli("export", "paper:improved-adrc", "--toml", "unused.toml")


# ---------------------------------------------------------------- 4. --json on failure

@pytest.mark.parametrize("argv,file", [
    (["identify", "{bad}"], "{bad}"),
    (["hysteresis", "{bad}"], "{bad}"),
    (["simulate", "--plant", "{bad}", "--params", "paper:improved-adrc"], "{bad}"),
    (["tune", "--plant", "{bad}"], "{bad}"),
    (["export", "{bad}", "--toml", "{tmp}/x.toml"], "{bad}"),
])
def test_json_failure_prints_the_error_document(tmp_path, argv, file):
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    fmt = dict(bad=bad, tmp=tmp_path)
    rc, out, err = cli(*[a.format(**fmt) for a in argv], "--json")
    assert_one_line_error(rc, err, "bad.json")
    doc = json.loads(out)
    assert set(doc) == {"schema", "version", "command", "exit_code", "message", "file", "row", "column"}
    assert doc["schema"] == "fsmtune.error/1" and doc["command"] == argv[0] and doc["exit_code"] == 2
    assert doc["file"] == file.format(**fmt) and doc["message"] in err
    assert sorted(os.listdir(tmp_path)) == ["bad.json"]


def test_json_error_document_carries_row_and_column(tmp_path):
    rc, out, err = cli("identify", bad_csv(tmp_path), "--json")
    assert_one_line_error(rc, err, "row 6", "mag_db")
    doc = json.loads(out)
    assert (doc["row"], doc["column"]) == (6, "mag_db") and doc["file"].endswith("bad.csv")


# ---------------------------------------------------------------- 5. option values

#: missing inputs, so that a value wrongly accepted fails at once (on the file), not after a tune
MISSING = "{tmp}/missing.csv"


@pytest.mark.parametrize("argv,option", [
    (["run", MISSING, "--out", "{tmp}/o", "--ts", "10"], "--ts"),
    (["run", MISSING, "--out", "{tmp}/o", "--noise-rms=-1"], "--noise-rms"),
    (["run", MISSING, "--out", "{tmp}/o", "--noise-rms", "nan"], "--noise-rms"),
    (["run", MISSING, "--out", "{tmp}/o", "--workers", "0"], "--workers"),
    (["run", MISSING, "--out", "{tmp}/o", "--delay-frames", "101"], "--delay-frames"),
    (["run", MISSING, "--out", "{tmp}/o", "--ilc-trial-len", "10000000"], "--ilc-trial-len"),
    (["run", MISSING, "--out", "{tmp}/o", "--max-sensitivity", "inf"], "--max-sensitivity"),
    (["run", MISSING, "--out", "{tmp}/o", "--seed", "-1"], "--seed"),
    (["identify", MISSING, "--max-rms-log-error", "nan"], "--max-rms-log-error"),
    (["identify", MISSING, "--fmin", "-5"], "--fmin"),
    (["simulate", "--plant", MISSING, "--params", "paper:improved-adrc", "--seed", "-1"], "--seed"),
    (["tune", "--plant", MISSING, "--ts", "0"], "--ts"),
    (["tune", "--plant", MISSING, "--u-max", "nan"], "--u-max"),
    (["hysteresis", MISSING, "--operators", "1"], "--operators"),
    (["export", MISSING, "--toml", "{tmp}/q.toml", "--ilc-trial-len", "0"], "--ilc-trial-len"),
    (["demo", "--out", "{tmp}/o", "--workers", "-3"], "--workers"),
])
def test_bad_option_value_names_the_option(tmp_path, argv, option):
    rc, out, err = cli(*[a.format(tmp=tmp_path) for a in argv], "--json")
    line = assert_one_line_error(rc, err, option)
    assert "paper-table1" not in line
    assert json.loads(out)["message"].startswith(f"argument {option}")
    assert os.listdir(tmp_path) == []
