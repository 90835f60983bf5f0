"""Batches on a real Dask distributed cluster (``fsmtune run --scheduler``; ``fsmtune.batch``).

A ``LocalCluster`` of two worker processes with one thread each, started here; a batch of four
small units (three synthetic mirrors and a bad log, the reduced size of ``test_pipeline_run``).
The rows must be those of the local process pool apart from the timings; a worker killed while
it runs a unit must cost nothing but time. Skipped without ``dask[distributed]``.
"""
import csv
import os
import signal
import subprocess
import sys
import threading
import time

import pytest

distributed = pytest.importorskip("distributed")

from fsmtune.batch import local_pool, run_batch  # noqa: E402

from test_batch import batch_options, make_units, stable_rows  # noqa: E402
from test_pipeline_cli import FSMTUNE  # noqa: E402
from test_pipeline_run import short_scenarios  # noqa: E402


@pytest.fixture(scope="module")
def cluster():
    cl = distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None, silence_logs=40)
    client = distributed.Client(cl)
    yield cl, client
    client.close()
    cl.close()


@pytest.fixture(scope="module")
def batch(tmp_path_factory):
    """The units, the options and the rows of the local process pool (the reference)."""
    tmp = tmp_path_factory.mktemp("dask")
    files = make_units(tmp / "logs", n_good=3)
    opts = batch_options(tmp, baselines=("pid",))
    ref = run_batch(files, tmp / "pool", None, opts, local_pool(2), progress=False)
    return tmp, files, opts, ref


def _check_outputs(out, summaries):
    by_unit = {s["unit"]: s for s in summaries}
    bad = by_unit.pop("mirror-z")
    assert bad["exit_code"] == 2 and "mirror-z.csv" in bad["reason"]
    for unit, s in by_unit.items():
        assert s["status"] == "ok", s["reason"]
        assert s["out_dir"] == str(out / unit)
        for name in s["files"]:
            assert (out / unit / name).is_file(), (unit, name)


def test_dask_rows_equal_the_local_pool(cluster, batch):
    _, client = cluster
    tmp, files, opts, ref = batch
    res = run_batch(files, tmp / "dask", None, opts, client.get_executor(pure=False),
                    progress=False)
    assert stable_rows(res) == stable_rows(ref)
    _check_outputs(tmp / "dask", res)


def test_a_killed_worker_costs_only_time(cluster, batch):
    """SIGKILL the worker process running a unit: the scheduler runs the unit again elsewhere
    (or fsmtune does, on KilledWorker), and every good unit's outputs are there."""
    _, client = cluster
    tmp, files, opts, ref = batch
    out = tmp / "killed"
    result, killed = {}, []

    def go():
        result["res"] = run_batch(files, out, None, opts, client.get_executor(pure=False),
                                  progress=False)

    pids = client.run(os.getpid)
    t = threading.Thread(target=go, daemon=True)
    t.start()
    deadline = time.time() + 60
    while not killed and time.time() < deadline and t.is_alive():
        busy = [w for w, keys in client.processing().items() if keys and w in pids]
        if busy:
            time.sleep(0.3)  # mid-unit
            os.kill(pids[busy[0]], signal.SIGKILL)
            killed.append(busy[0])
        time.sleep(0.05)
    t.join(timeout=180)
    assert killed, "no unit was seen running"
    assert not t.is_alive()
    assert stable_rows(result["res"]) == stable_rows(ref)
    _check_outputs(out, result["res"])


def test_cli_scheduler(cluster, batch):
    cl, _ = cluster
    tmp, files, _, ref = batch
    out = tmp / "cli"
    r = subprocess.run([*FSMTUNE, "run", str(tmp / "logs"), "--out", str(out), "--scheduler",
                        cl.scheduler_address, "--controller", "integrator", "--baselines", "",
                        "--scenarios", str(short_scenarios(tmp)), "--no-robust", "--budget",
                        "fast"], capture_output=True, text=True, timeout=300)
    assert r.returncode == 2, r.stderr  # the bad log; the batch ran
    rows = {row["unit"]: row for row in csv.DictReader(open(out / "summary.csv"))}
    assert set(rows) == {"mirror-a", "mirror-b", "mirror-c", "mirror-z"}
    assert rows["mirror-z"]["exit_code"] == "2"
    for unit in ("mirror-a", "mirror-b", "mirror-c"):
        assert rows[unit]["status"] == "ok", rows[unit]["reason"]
        assert (out / unit / "fsm_gains.h").is_file()
    assert "Dask scheduler" in r.stderr and "mirror-a: started" in r.stderr
    assert "3/4 unit(s) ok" in r.stderr


def test_a_tune_on_the_cluster_is_the_serial_tune(cluster):
    # the tuner's own tasks (spaces, starts, candidates, variants) on Dask workers
    from dataclasses import replace

    from fsmtune.plant import PAPER_PLANT
    from fsmtune.sim.scenarios import paper_table1
    from fsmtune.tune.tuner import tune

    _, client = cluster
    scs = tuple(replace(s, duration_s=0.4, metric_start_s=0.2) for s in paper_table1()[:2])
    kw = dict(seed=2, budget="fast", on_reject="return")
    here = tune(PAPER_PLANT, "improved-adrc", scs, **kw)
    there = tune(PAPER_PLANT, "improved-adrc", scs, executor=client.get_executor(pure=False), **kw)
    assert dict(there.params.gains) == dict(here.params.gains)
    assert [s.rmse for s in there.predicted.scenarios] == [s.rmse for s in here.predicted.scenarios]
    assert there.accepted == here.accepted
