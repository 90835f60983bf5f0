"""Batches (``fsmtune.batch``) on this machine: the local process pool against the serial run,
units that need no file of the client, lost workers, and the parallel tunes of one unit.

Reduced size as in ``test_pipeline_run``: the cheap kinds, two short scenarios, a tiny tuner
budget, no figures. The Dask cluster has its own module (``test_batch_dask``).
"""
import csv
import functools
import os
import subprocess
import sys
from pathlib import Path

import pytest

from fsmtune.batch import (UnitJob, expand_inputs, local_pool, make_job, run_batch, run_job,
                           write_summary_csv)
from fsmtune.pipeline import (RunOptions, UnitOutput, compute_unit, example_inputs, run_scenarios,
                              summary_row)

from test_pipeline_cli import unit_frf
from test_pipeline_run import tiny_options

#: columns that depend on when and where a unit ran, not on its result
VOLATILE = ("wall_s", "out_dir")


def make_units(folder: Path, n_good: int = 2, bad: bool = True) -> list:
    """``n_good`` synthetic mirrors (known plants) and, with ``bad``, a log without phase."""
    folder.mkdir(parents=True, exist_ok=True)
    plants = [(1.2, 500, 0.7, 1.0e-3), (2.0, 700, 0.9, 1.2e-3), (1.6, 600, 0.8, 1.05e-3),
              (1.4, 650, 0.75, 1.1e-3)]
    for i in range(n_good):
        unit_frf(folder / f"mirror-{chr(97 + i)}.csv", *plants[i % len(plants)], seed=i + 1)
    if bad:
        (folder / "mirror-z.csv").write_text("freq_hz,mag_db\n1,2\n")  # no phase column
    return expand_inputs([str(folder)])[0]


def batch_options(tmp_path, **kw):
    return tiny_options(tmp_path, **{"baselines": (), "figures": False, **kw})


def stable_rows(summaries) -> list:
    return [{k: v for k, v in summary_row(s).items() if k not in VOLATILE} for s in summaries]


def test_pool_batch_equals_the_serial_one(tmp_path):
    files = make_units(tmp_path / "logs", n_good=2)
    opts = batch_options(tmp_path)
    serial = run_batch(files, tmp_path / "serial", None, opts, None, progress=False)
    pooled = run_batch(files, tmp_path / "pool", None, opts, local_pool(2), progress=False)
    assert stable_rows(serial) == stable_rows(pooled)
    by_unit = {s["unit"]: s for s in pooled}
    assert by_unit["mirror-z"]["exit_code"] == 2
    assert str(tmp_path / "logs" / "mirror-z.csv") in by_unit["mirror-z"]["reason"]  # the client's path
    for unit in ("mirror-a", "mirror-b"):
        assert by_unit[unit]["status"] == "ok", by_unit[unit]["reason"]
        assert by_unit[unit]["out_dir"] == str(tmp_path / "pool" / unit)
        for name in by_unit[unit]["files"]:
            assert (tmp_path / "pool" / unit / name).read_bytes() != b"", name
    assert (tmp_path / "pool" / "mirror-z" / "summary.json").is_file()
    assert not (tmp_path / "pool" / "mirror-z" / "plant.json").exists()
    write_summary_csv(tmp_path / "pool" / "summary.csv", pooled)
    rows = list(csv.DictReader(open(tmp_path / "pool" / "summary.csv")))
    assert [r["unit"] for r in rows] == ["mirror-a", "mirror-b", "mirror-z"]  # input order


def test_a_job_needs_no_file_of_the_client(tmp_path):
    """The worker gets bytes: the client's inputs may be gone when it runs; messages and the
    summary still name the client's paths."""
    files = make_units(tmp_path / "logs", n_good=1)
    opts = batch_options(tmp_path)
    scs = run_scenarios(opts)
    good = make_job(files[0], tmp_path / "out" / "mirror-a", None, opts, scs)
    bad = make_job(files[1], tmp_path / "out" / "mirror-z", None, opts, scs)
    nolog = make_job(files[0], tmp_path / "out" / "x", tmp_path / "loops" / "mirror-a.csv", opts, scs)
    for f in files:
        f.unlink()
    out = run_job(good)
    assert isinstance(out, UnitOutput) and out.summary["status"] == "ok", out.summary["reason"]
    assert out.summary["frf"] == str(tmp_path / "logs" / "mirror-a.csv")
    assert out.summary["out_dir"] == str(tmp_path / "out" / "mirror-a")
    names = [n for n, _ in out.files]
    assert names[-2:] == ["report.html", "summary.json"] and "plant.json" in names
    assert str(tmp_path / "logs" / "mirror-a.csv") in dict(out.files)["report.html"].decode()
    assert not (tmp_path / "out").exists()  # the worker wrote nothing of the client's
    r = run_job(bad).summary
    assert r["exit_code"] == 2 and r["reason"].startswith(str(tmp_path / "logs" / "mirror-z.csv"))
    r = run_job(nolog).summary
    assert r["reason"] == f"{tmp_path / 'loops' / 'mirror-a.csv'}: file not found"


def _dies_once(marker_dir, always, job):
    """A unit task whose worker process dies: once for ``mirror-b``, every time for ``always``."""
    marker = Path(marker_dir) / job.unit
    if job.unit == always or (job.unit == "mirror-b" and not marker.exists()):
        marker.touch()
        os._exit(1)
    return _quick(job)


def _quick(job: UnitJob) -> UnitOutput:
    s = {"unit": job.unit, "status": "ok", "exit_code": 0, "reason": None, "wall_s": 0.0,
         "pid": os.getpid()}
    return UnitOutput(s, (("summary.json", b"{}\n"),))


def test_a_lost_worker_is_retried_once_and_the_pool_replaced(tmp_path):
    files = make_units(tmp_path / "logs", n_good=4, bad=False)
    task = functools.partial(_dies_once, str(tmp_path), "mirror-d")
    res = run_batch(files, tmp_path / "out", None, batch_options(tmp_path), local_pool(2),
                    progress=False, task=task)
    by_unit = {s["unit"]: s for s in res}
    assert [s["unit"] for s in res] == ["mirror-a", "mirror-b", "mirror-c", "mirror-d"]
    for unit in ("mirror-a", "mirror-b", "mirror-c"):
        assert by_unit[unit]["status"] == "ok", by_unit[unit]["reason"]
        assert (tmp_path / "out" / unit / "summary.json").is_file()
    d = by_unit["mirror-d"]
    assert d["status"] == "error" and d["exit_code"] == 1
    assert "worker lost 2 time(s)" in d["reason"] and "BrokenProcessPool" in d["reason"]
    assert (tmp_path / "out" / "mirror-d" / "summary.json").is_file()


def _raises(job):
    raise RuntimeError(f"a defect in {job.unit}")


def test_a_defect_in_one_unit_is_its_row(tmp_path):
    files = make_units(tmp_path / "logs", n_good=2, bad=False)
    res = run_batch(files, tmp_path / "out", None, batch_options(tmp_path), None,
                    progress=False, task=_raises)
    assert [s["exit_code"] for s in res] == [1, 1]
    assert res[0]["reason"] == "internal error: RuntimeError: a defect in mirror-a"


def test_parallel_tunes_of_one_unit_equal_the_serial_run(tmp_path):
    """``run_unit(..., executor=)`` tunes the kinds of one unit in parallel: the same summary and
    files as one after the other (timings apart)."""
    frf, log = example_inputs()
    opts = tiny_options(tmp_path, kind="pid", baselines=("integrator",))
    serial = compute_unit(frf, log, opts, out_dir=tmp_path / "o")
    with local_pool(2)() as pool:
        parallel = compute_unit(frf, log, opts, out_dir=tmp_path / "o", executor=pool)

    def strip(s):
        return {k: v for k, v in s.items() if k not in ("timings", "wall_s")}

    assert strip(serial.summary) == strip(parallel.summary)
    assert [n for n, _ in serial.files] == [n for n, _ in parallel.files]
    a, b = dict(serial.files), dict(parallel.files)
    for name in ("plant-loop.json", "hysteresis.json", "fsm_ctrl.c", "fsm_ctrl.h",
                 "figures/responses.png", "figures/sensitivity.png"):
        assert a[name] == b[name], name
    import json

    for name in ("params.json", "params-integrator.json"):
        pa, pb = json.loads(a[name]), json.loads(b[name])
        assert pa["gains"] == pb["gains"] and pa["predicted"] == pb["predicted"], name


def test_scheduler_without_dask_is_exit_2_with_the_hint(tmp_path):
    frf, _ = example_inputs()
    code = ("import sys; sys.modules['distributed'] = None; sys.modules['dask'] = None\n"
            "from fsmtune.cli import main\n"
            f"sys.exit(main(['run', {str(frf)!r}, '--out', {str(tmp_path / 'o')!r}, "
            "'--scheduler', 'tcp://127.0.0.1:1']))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "pip install 'fsmtune[dask]'" in lines[0], r.stderr
    assert "Traceback" not in r.stderr and not (tmp_path / "o").exists()


@pytest.mark.parametrize("argv, what", [(["--baselines", "pid,lqr"], "unknown controller kind 'lqr'"),
                                        (["--prefix", "1fsm"], "not a C identifier"),
                                        (["--noise-rms", "-1"], "--noise-rms"),
                                        (["--workers", "2", "--scheduler", "tcp://x:1"], "not allowed")])
def test_bad_options_are_exit_2_before_any_work(tmp_path, capsys, argv, what):
    from fsmtune.cli import main

    frf, _ = example_inputs()
    try:
        rc = main(["run", str(frf), "--out", str(tmp_path / "o"), *argv])
    except SystemExit as exc:  # argparse
        rc = exc.code
    err = capsys.readouterr().err
    assert rc == 2 and what in err and len(err.strip().splitlines()) == 1, err
    assert not (tmp_path / "o").exists()


def test_options_reject_bad_values_as_input_and_value_errors():
    from fsmtune.errors import InputError

    for kw in ({"kind": "lqr"}, {"baselines": ("pid", "x")}, {"prefix": "a-b"},
               {"hysteresis_model": "preisach"}):
        with pytest.raises(InputError):
            RunOptions(**kw)
        with pytest.raises(ValueError):
            RunOptions(**kw)
