"""The executors a batch runs on: the local process pool and the lost-worker logic.

:func:`local_pool` (``fsmtune run --workers N``), :func:`is_lost_worker` (a lost worker, not a
failed task) and ``_Workers`` (internal: the executor of a batch, which replaces a broken
pool). The Dask connection is :func:`fsmtune.batch.dask_executor`. Re-exported by
:mod:`fsmtune.batch`.
"""
from __future__ import annotations

import os
import sys
from concurrent.futures import Executor

__all__ = ["local_pool", "is_lost_worker"]


def _worker_init(threads=1):
    # one BLAS thread per worker: the pool is the parallelism (2 workers on 2 cores must not
    # run 4 BLAS threads). Effective because the workers are spawned: numpy is imported after.
    for v in ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(v, "1")
    # the compiled costs' OpenMP maps (docs/tuning.md#compiled-cost-and-the-cache)
    os.environ.setdefault("OMP_NUM_THREADS", str(int(threads)))


def local_pool(workers: int, threads: int = 1):
    """A factory of the local process pool of ``fsmtune run --workers N``: ``workers`` spawned
    processes with one BLAS thread each and ``threads`` OpenMP threads for the compiled costs
    (unless ``OMP_NUM_THREADS`` is set). Give the factory (not a pool) to :func:`run_batch` so
    that a pool broken by a dying worker is replaced; call it for a pool
    (``with local_pool(2)() as ex: run_unit(..., executor=ex)``)."""
    import functools
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    return functools.partial(ProcessPoolExecutor, max_workers=int(workers),
                             mp_context=multiprocessing.get_context("spawn"),
                             initializer=functools.partial(_worker_init, int(threads)))


def is_lost_worker(exc) -> bool:
    """Whether ``exc`` says the worker running a task was lost (not that the task failed):
    a broken process pool, a cancelled future, Dask's ``KilledWorker`` or a closed comm."""
    from concurrent.futures import BrokenExecutor, CancelledError

    if isinstance(exc, (BrokenExecutor, CancelledError)):
        return True
    kinds = []
    if "distributed" in sys.modules:
        kinds.append(getattr(sys.modules["distributed"], "KilledWorker", None))
        core = sys.modules.get("distributed.comm.core")
        kinds.append(getattr(core, "CommClosedError", None) if core else None)
    kinds = tuple(k for k in kinds if isinstance(k, type))
    return bool(kinds) and isinstance(exc, kinds)


class _Workers:
    """The executor of a batch: submits, says how many units it takes at once, and replaces
    itself when broken (if made by a factory). ``generation`` counts the replacements."""

    def __init__(self, executor, max_running=None):
        self.factory = None if executor is None or isinstance(executor, Executor) else executor
        self.executor = self.factory() if self.factory is not None else executor
        self.max_running = max_running
        self.generation = 0

    def slots(self) -> int:
        if self.executor is None:
            return 1
        if self.max_running:
            return int(self.max_running)
        n = getattr(self.executor, "_max_workers", None)  # process/thread pools
        if n:
            return int(n)
        client = getattr(self.executor, "_client", None)  # distributed's ClientExecutor
        if client is not None:
            try:
                return max(1, sum(client.nthreads().values()))
            except Exception:  # noqa: BLE001 - a scheduler that does not answer: one at a time
                return 1
        return os.cpu_count() or 1

    def describe(self) -> str:
        if self.executor is None:
            return "in this process"
        client = getattr(self.executor, "_client", None)
        if client is not None:
            addr = getattr(getattr(client, "scheduler", None), "address", "")
            return f"on the Dask cluster {addr} ({self.slots()} thread(s))"
        return f"with {self.slots()} worker(s)"

    def submit(self, fn, *args):
        """A future of ``fn(*args)``; without an executor it is computed here, now."""
        from concurrent.futures import BrokenExecutor, Future

        if self.executor is None:
            fut = Future()
            try:
                fut.set_result(fn(*args))
            except Exception as exc:  # noqa: BLE001 - the batch records it as the unit's failure
                fut.set_exception(exc)
            return fut
        try:
            return self.executor.submit(fn, *args)
        except BrokenExecutor:
            if not self.replace():
                raise
            return self.executor.submit(fn, *args)

    def replace(self) -> bool:
        """A new executor for a broken one (``False``: there is no factory to make one)."""
        if self.factory is None:
            return False
        self.executor.shutdown(wait=False, cancel_futures=True)
        self.executor = self.factory()
        self.generation += 1
        return True

    def close(self, cancel: bool = False) -> None:
        """Shut down an executor made here (``cancel``: without waiting for its work)."""
        if self.factory is not None:
            self.executor.shutdown(wait=not cancel, cancel_futures=cancel)
