"""``fsmtune demo --out DIR``: the whole pipeline on the bundled example logs.

The same as ``fsmtune run`` (:func:`fsmtune.pipeline.run_unit`) on the paper-plant example FRF
(the paper's plant with a 1 ms camera delay and measurement noise) and the bundled hysteresis
loop log: identify → hysteresis → tune ``improved-adrc-ilc`` and the baselines → export →
``report.html``. Besides the files of ``fsmtune run`` it writes ``fit.png``, the identification
plot of ``fsmtune identify --plot``. The library function is :func:`fsmtune.demo.run_demo`.

The demo runs the full tune (as ``fsmtune run`` does); the tunes' tasks share a pool of
``--workers`` processes (default: 2, or 1 on a one-core machine).
"""
from __future__ import annotations

__all__ = ["add_arguments", "run"]


def add_arguments(parser) -> None:
    from ._options import integer

    parser.add_argument("--out", required=True, metavar="DIR", help="directory for the results")
    parser.add_argument("--workers", type=integer(limit="workers"), default=None, metavar="N",
                        help="processes for the tunes' tasks (default: 2, or 1 on a one-core machine)")
    parser.add_argument("--seed", type=integer(limit="seed"), default=0, metavar="N", help="tuner and noise seed")
    parser.add_argument("--json", action="store_true", help="print a summary document to stdout")


def run(args) -> int:
    import os

    from ..batch import local_pool
    from ..demo import run_demo
    from ..pipeline import RunOptions, example_inputs
    from ..pipeline.unit import check_unit_dir
    from .run import finish_unit

    check_unit_dir(args.out, "--out", example_inputs())
    n = args.workers if args.workers is not None else min(2, os.cpu_count() or 1)
    opts = RunOptions(seed=args.seed)
    if n == 1:
        res = run_demo(args.out, opts, progress=True)
    else:
        # the pool keeps every core busy: no OpenMP threads here either (docs/tuning.md)
        os.environ.setdefault("OMP_NUM_THREADS", "1")
        with local_pool(n)() as pool:
            res = run_demo(args.out, opts, progress=True, executor=pool)
    extra = [f"  and {res['files']['fit_plot']}"] if "fit_plot" in res["files"] else []
    return finish_unit(res["summary"], res if args.json else None, extra)
