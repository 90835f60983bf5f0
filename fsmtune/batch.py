"""Batches of units (a production line) on this machine's cores or a Dask distributed cluster.

:func:`run_batch` runs the pipeline on every FRF log of a batch with any
``concurrent.futures.Executor`` — a local process pool (:func:`local_pool`, ``fsmtune run
--workers N``), the executor of a Dask client (:func:`dask_executor`, ``fsmtune run
--scheduler ADDRESS``), or none (one unit after the other in this process) — and writes every
unit into ``DIR/<stem>/`` and one row per unit into ``DIR/summary.csv``
(:func:`write_summary_csv`).

Workers need no shared file system. The client reads each unit's inputs (FRF log, hysteresis
log) and ships their bytes in a :class:`UnitJob`, with the scenarios read once; the worker
(:func:`run_job`) writes them into a temporary directory, runs the unit there
(:func:`fsmtune.pipeline.compute_unit`) and returns its summary and files (bytes, paths relative
to the unit's directory); the client writes them atomically into the unit's directory
(:func:`fsmtune.pipeline.write_unit_output`). Messages and summaries name the client's paths.

A unit that fails — bad input, a failed acceptance test, a defect (an exception: ``exit_code``
1), a worker lost twice — is a row saying why; the batch goes on. A unit whose worker is lost
(``BrokenProcessPool``, ``distributed.KilledWorker``, a cancelled future) is run once more; a
broken process pool is replaced (when the executor was given as a factory, as
:func:`local_pool` makes). Units are handed out no faster than the workers take them, so a
unit's "started" line on stderr is when it starts, and a lost worker costs only the units that
were running on the executor.

The inputs and jobs are :mod:`fsmtune.batch_jobs`, the local pool and the lost-worker logic
:mod:`fsmtune.batch_workers` (both re-exported here); this module owns the batch loop
(:func:`run_batch`), the table (:func:`write_summary_csv`) and the Dask connection
(:func:`dask_executor`).
"""
from __future__ import annotations

import sys
import time
from concurrent.futures import FIRST_COMPLETED, wait
from pathlib import Path

from .batch_jobs import (InputFile, UnitJob, expand_inputs, hysteresis_log_for, make_job,
                         run_job, unit_dirs)
from .batch_workers import _Workers, is_lost_worker, local_pool

__all__ = ["expand_inputs", "unit_dirs", "hysteresis_log_for", "InputFile", "UnitJob",
           "make_job", "run_job", "run_batch", "write_summary_csv", "local_pool",
           "dask_executor", "is_lost_worker", "DASK_HINT"]

#: how to get the optional Dask dependency
DASK_HINT = "pip install 'fsmtune[dask]'"


def dask_executor(address: str, **client_kw):
    """Connect to the Dask scheduler at ``address``; returns ``(client, executor)``, the
    executor being ``client.get_executor(pure=False)`` (every unit runs; none is cached).

    Dask is imported here only. Raises :class:`~fsmtune.errors.FsmtuneError` (exit 2) when it
    is not installed (with the install hint) or the scheduler cannot be reached
    (docs/batch.md#on-a-dask-distributed-cluster---scheduler-address).

    Parameters
    ----------
    address : str
        The scheduler's address, e.g. ``tcp://A:8786`` (``fsmtune run --scheduler ADDRESS``).
    **client_kw
        Keyword arguments (``client_kw``) passed on to ``distributed.Client`` (e.g.
        ``timeout="10s"``, the timeout of the connection to the scheduler).
        Nothing is swallowed: ``Client`` rejects a keyword it does not know (a ``ValueError``
        naming it, raised before it connects). Close the client when the batch is done
        (``client.close()``).

    Returns
    -------
    (distributed.Client, concurrent.futures.Executor)
    """
    from .errors import FsmtuneError

    try:
        from distributed import Client
    except ImportError as exc:
        raise FsmtuneError(f"--scheduler needs Dask distributed, which is not installed "
                           f"({exc}); install it with: {DASK_HINT}") from None
    try:
        client = Client(address, **client_kw)
    except (OSError, TimeoutError) as exc:
        raise FsmtuneError(f"cannot reach the Dask scheduler at {address}: {exc}") from None
    return client, client.get_executor(pure=False)


# ------------------------------------------------------------------------------ the batch

def _failed(job: UnitJob, reason: str):
    """The output of a unit that produced none (a defect, a lost worker): its summary only,
    ``exit_code`` 1."""
    from . import __version__
    from ._io import dumps_json
    from .pipeline import RUN_SCHEMA, UnitOutput

    s = {"schema": RUN_SCHEMA, "version": __version__, "unit": job.unit, "frf": job.frf.path,
         "hysteresis_log": job.hysteresis_log.path if job.hysteresis_log else None,
         "out_dir": job.unit_dir, "status": "error", "exit_code": 1, "reason": reason}
    return UnitOutput(s, (("summary.json", dumps_json(s).encode()),))


class _Progress:
    def __init__(self, enabled, n):
        self.enabled, self.n, self.done = bool(enabled), n, 0

    def say(self, msg):
        if self.enabled:
            print(f"fsmtune run: {msg}", file=sys.stderr, flush=True)

    def started(self, job, attempt):
        self.say(f"{job.unit}: started" + (f" (attempt {attempt})" if attempt > 1 else ""))

    def ended(self, s, wall):
        self.done += 1
        extra = f" — {s.get('reason')}" if s.get("status") != "ok" else ""
        self.say(f"[{self.done}/{self.n}] {s['unit']}: {s['status']} "
                 f"({s.get('wall_s', wall):.1f} s){extra}")


def _outcome(job, fut):
    """``(UnitOutput, None)`` of a finished future, or ``(None, exception)`` when the worker
    running it was lost. A defect in the unit is its output (``exit_code`` 1)."""
    try:
        return fut.result(), None
    except Exception as exc:  # noqa: BLE001 - one unit's failure is its row, not the batch's end
        if is_lost_worker(exc):
            return None, exc
        return _failed(job, f"internal error: {type(exc).__name__}: {exc}"), None


class _Batch:
    """The loop of :func:`run_batch`: hand the jobs out no faster than the workers take them,
    write each finished unit, run a unit whose worker was lost once more.

    A process pool that loses a worker fails every unit it was running, not only the one that
    killed it. Those units are run again one at a time (``isolated``), free of charge; a unit
    that loses its worker while it runs alone (or, on Dask, whose own worker was lost) has
    lost it, and is run once more (``retries``) before its row says so. So a unit that always
    kills its worker fails alone, and the others pass."""

    def __init__(self, jobs, workers: _Workers, task, retries, prog):
        self.jobs, self.workers, self.task, self.retries, self.prog = jobs, workers, task, retries, prog
        self.waiting = list(range(len(jobs)))
        self.attempts = [0] * len(jobs)
        self.losses = [0] * len(jobs)
        self.results = [None] * len(jobs)
        self.running = {}  # future -> (index, job, start time, executor generation, alone)
        self.isolated = set()

    def run(self) -> list:
        while self.waiting or self.running:
            self._hand_out()
            done, _ = wait(self.running, timeout=10, return_when=FIRST_COMPLETED)
            for fut in done:
                i, job, t0, gen, alone = self.running.pop(fut)
                out, lost = _outcome(job, fut)
                if lost is not None:
                    out = self._lost(i, job, gen, alone, lost)
                if out is not None:
                    self._finish(i, job, out, t0)
            self.waiting.sort(key=lambda j: (self.attempts[j] == 0, j))  # retries first
        return self.results

    def _hand_out(self) -> None:
        while self.waiting and len(self.running) < self.workers.slots():
            if any(v[4] for v in self.running.values()):
                return  # an isolated unit runs alone
            if self.waiting[0] in self.isolated and self.running:
                return
            i = self.waiting.pop(0)
            self.attempts[i] += 1
            job = self.jobs[i]()
            self.prog.started(job, self.attempts[i])
            t0 = time.perf_counter()
            try:
                fut = self.workers.submit(self.task, job)
            except Exception as exc:  # noqa: BLE001 - an executor that takes no more work
                self._finish(i, job, _failed(job, f"not run: {type(exc).__name__}: {exc}"), t0)
                continue
            self.running[fut] = (i, job, t0, self.workers.generation, i in self.isolated)

    def _lost(self, i, job, gen, alone, exc):
        """Retry (``None``) or the failed output of a unit whose worker was lost; a broken pool
        is replaced (once per breakage: its other futures come from the same generation)."""
        from concurrent.futures import BrokenExecutor

        broken = isinstance(exc, BrokenExecutor)
        if broken and gen == self.workers.generation:
            self.workers.replace()
        what = f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__
        if broken and not alone:  # one of the units the pool was running: which, we do not know
            self.isolated.add(i)
            self.prog.say(f"{job.unit}: the pool lost a worker ({what}); running it again alone")
            self.waiting.insert(0, i)
            return None
        self.losses[i] += 1
        if self.losses[i] <= self.retries:
            self.prog.say(f"{job.unit}: its worker was lost ({what}); running it again")
            self.waiting.insert(0, i)
            return None
        return _failed(job, f"worker lost {self.losses[i]} time(s) running this unit ({what})")

    def _finish(self, i, job, out, t0) -> None:
        from .pipeline import write_unit_output

        write_unit_output(job.unit_dir, out)
        self.results[i] = out.summary
        self.prog.ended(out.summary, time.perf_counter() - t0)


def run_batch(files, out, hysteresis_log=None, options=None, executor=None, *,
              progress: bool = True, retries: int = 1, max_running: int | None = None,
              task=None) -> list:
    """Run every unit of a batch; write ``out/<stem>/`` per unit; return the summaries in input
    order (:func:`write_summary_csv` writes the table).

    Parameters
    ----------
    files : list of path
        FRF logs (:func:`expand_inputs`).
    out : path
        The batch's directory.
    hysteresis_log : path, optional
        One log for every unit, or a folder of ``<stem>.csv`` (:func:`hysteresis_log_for`).
    options : RunOptions, optional
    executor : Executor, callable or None
        Where the units run: ``None`` here, one after the other; a
        ``concurrent.futures.Executor`` (e.g. ``dask.distributed.Client.get_executor()``); or a
        callable making one (:func:`local_pool`), called again to replace a broken pool.
    progress : bool
        A line on stderr as each unit starts and ends (with its wall time).
    retries : int
        Runs more of a unit whose worker was lost (default 1).
    max_running : int, optional
        Units handed out at once (default: the executor's workers or threads).
    task : callable, optional
        The per-unit task (default :func:`run_job`; picklable, ``UnitJob -> UnitOutput``).

    Raises InputError for a bad scenario file (read once, here, for every unit).
    """
    from .pipeline import RunOptions, run_scenarios

    opts = options or RunOptions()
    scenarios = run_scenarios(opts)
    dirs = unit_dirs(files, out)
    jobs = [lambda f=f, d=d: make_job(f, d, hysteresis_log_for(hysteresis_log, f), opts,
                                      scenarios)
            for f, d in zip(files, dirs)]
    prog = _Progress(progress, len(jobs))
    t0 = time.perf_counter()
    workers = _Workers(executor, max_running)
    try:
        results = _Batch(jobs, workers, task or run_job, retries, prog).run()
    except BaseException:
        workers.close(cancel=True)
        raise
    workers.close()
    prog.say(f"batch of {len(jobs)} unit(s) {workers.describe()} in "
             f"{time.perf_counter() - t0:.1f} s")
    return results


def write_summary_csv(path, summaries) -> Path:
    """Write the batch table: one row per unit (:func:`fsmtune.pipeline.summary_row`), columns
    the union of the rows' in order of appearance (docs/formats.md#batch-table).

    Floats are written with 6 significant digits, infinity as ``inf``, a missing value
    (``None`` or a column a row lacks) as an empty cell. The file is written atomically.

    Parameters
    ----------
    path : str or Path
        The CSV file to write (``DIR/summary.csv`` for ``fsmtune run``); missing folders are
        created.
    summaries : iterable of dict
        The units' summaries (``summary.json``, docs/formats.md#run-summary), e.g. as
        :func:`run_batch` returns them; one row each, in this order.

    Returns
    -------
    Path
        ``path``.
    """
    import csv
    import io
    import math

    from ._io import atomic_write_text
    from .pipeline import summary_row

    rows = [summary_row(s) for s in summaries]
    cols = []
    for r in rows:
        cols += [c for c in r if c not in cols]
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=cols, lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({c: ("" if r.get(c) is None else
                        ("inf" if isinstance(r.get(c), float) and math.isinf(r[c]) else
                         (f"{r[c]:.6g}" if isinstance(r.get(c), float) else r[c])))
                    for c in cols})
    return atomic_write_text(path, buf.getvalue())
