"""``fsmtune run`` from the command line: exit codes, one-line errors, batch mode.

Batch: a folder with two synthetic units (known plants, the library's ``synthetic_frf``) and a
broken log, run with ``--workers 2``; the broken unit must be a row with its error, the good ones
must carry their own identified plants.
"""
import csv
import subprocess
import sys

import numpy as np
import pytest

from fsmtune.batch import expand_inputs
from fsmtune.data.frf import synthetic_frf
from fsmtune.plant import PlantModel

from test_pipeline_run import short_scenarios

FSMTUNE = [sys.executable, "-m", "fsmtune"]
FAST = ["--controller", "integrator", "--baselines", "", "--budget", "fast"]


def fsmtune(*args, cwd=None):
    return subprocess.run([*FSMTUNE, *map(str, args)], capture_output=True, text=True, cwd=cwd,
                          timeout=600)


def unit_frf(path, k, fn_hz, zeta, delay_s, seed):
    plant = PlantModel(k, 2 * np.pi * fn_hz, zeta, delay_s)
    synthetic_frf(plant, np.geomspace(5, 5000, 200), noise=0.015, seed=seed).write_csv(path)
    return plant


def test_missing_file_is_exit_2_one_line(tmp_path):
    r = fsmtune("run", tmp_path / "nope.csv", "--out", tmp_path / "o")
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "nope.csv" in lines[0] and "Traceback" not in r.stderr
    assert not (tmp_path / "o").exists()


def test_bad_option_is_exit_2(tmp_path):
    f = tmp_path / "u.csv"
    unit_frf(f, 1.5, 600, 0.8, 1e-3, 0)
    r = fsmtune("run", f, "--out", tmp_path / "o", "--ts", "-1")
    assert r.returncode == 2 and "--ts" in r.stderr and "Traceback" not in r.stderr


def test_failed_fit_is_exit_3_with_reason(tmp_path):
    rng = np.random.default_rng(1)
    f = tmp_path / "junk.csv"
    with open(f, "w") as fh:
        fh.write("freq_hz,mag_db,phase_deg\n")
        for fz in np.geomspace(5, 5000, 40):
            fh.write(f"{fz:.6g},{rng.normal(0, 15):.4f},{rng.uniform(-180, 180):.3f}\n")
    out = tmp_path / "o"
    r = fsmtune("run", f, "--out", out, *FAST, "--scenarios", short_scenarios(tmp_path))
    assert r.returncode == 3, r.stderr
    assert r.stderr.strip().splitlines()[-1].startswith("fsmtune run: junk.csv: plant fit not accepted")
    assert (out / "report.html").exists() and not (out / "plant.json").exists()


def test_expand_inputs(tmp_path):
    for name in ("b.csv", "a.csv", "notes.txt"):
        (tmp_path / name).write_text("x")
    files, batch = expand_inputs([str(tmp_path)])
    assert [f.name for f in files] == ["a.csv", "b.csv"] and batch
    files, batch = expand_inputs([str(tmp_path / "*.csv")])
    assert [f.name for f in files] == ["a.csv", "b.csv"] and batch
    files, batch = expand_inputs([str(tmp_path / "a.csv")])
    assert len(files) == 1 and not batch
    files, batch = expand_inputs([str(tmp_path / "a.csv"), str(tmp_path / "a.csv")])
    assert len(files) == 1 and batch  # named twice, runs once
    from fsmtune.errors import InputError

    with pytest.raises(InputError, match="glob matches no file"):
        expand_inputs([str(tmp_path / "*.dat")])


def test_batch_with_a_failing_unit(tmp_path):
    logs = tmp_path / "logs"
    logs.mkdir()
    truth = {"mirror-a": unit_frf(logs / "mirror-a.csv", 1.2, 500, 0.7, 1.0e-3, 1),
             "mirror-b": unit_frf(logs / "mirror-b.csv", 2.0, 700, 0.9, 1.2e-3, 2)}
    (logs / "mirror-c.csv").write_text("freq_hz,mag_db\n1,2\n")  # no phase column: bad input
    out = tmp_path / "runs"
    r = fsmtune("run", logs, "--out", out, "--workers", 2, *FAST, "--no-robust",
                "--scenarios", short_scenarios(tmp_path))
    assert r.returncode == 2, r.stderr  # one unit had bad input; the batch still ran
    rows = {row["unit"]: row for row in csv.DictReader(open(out / "summary.csv"))}
    assert set(rows) == {"mirror-a", "mirror-b", "mirror-c"}
    bad = rows["mirror-c"]
    assert bad["status"] == "error" and bad["exit_code"] == "2" and "mirror-c.csv" in bad["reason"]
    for name, p in truth.items():
        row = rows[name]
        assert row["status"] == "ok", row["reason"]
        assert float(row["k"]) == pytest.approx(p.k, rel=0.02)
        assert float(row["fn_hz"]) == pytest.approx(p.wn_rad_s / (2 * np.pi), rel=0.02)
        assert float(row["delay_us"]) == pytest.approx(p.delay_s * 1e6, rel=0.02)
        assert float(row["ms"]) <= 2.0 + 1e-6
        for f in ("plant.json", "params.json", "fsm_gains.h", "report.html"):
            assert (out / name / f).is_file()
    assert not (out / "mirror-c" / "plant.json").exists()
    assert "2/3 unit(s) ok" in r.stderr


@pytest.mark.parametrize("kw", [{}, {"kind": "pid", "baselines": (), "budget": "fast", "ts_s": 5e-4,
                                     "robust": False, "seed": 3, "u_max": 10.0},
                                {"delay_frames": 2, "scenarios": "paper-sim", "fmin_hz": 10.0,
                                 "hysteresis_model": "pi", "prefix": "fsm_x"}])
def test_reproduce_command_parses_back_to_the_same_options(kw):
    """The report's ``fsmtune run`` line, parsed by the CLI, gives the options of the run."""
    import shlex

    from fsmtune.cli import build_parser
    from fsmtune.cli.run import options_from_args
    from fsmtune.pipeline import RunOptions
    from fsmtune.pipeline.commands import _run_command

    opts = RunOptions(**kw)
    argv = shlex.split(_run_command("unit 1.csv", "loop.csv", "out dir", opts))[1:]
    sys_argv = sys.argv
    try:
        sys.argv = ["fsmtune", *argv]
        args = build_parser().parse_args(argv)
    finally:
        sys.argv = sys_argv
    assert args.frf == ["unit 1.csv"] and args.out == "out dir" and args.hysteresis_log == "loop.csv"
    assert options_from_args(args) == opts
