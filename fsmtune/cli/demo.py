"""``fsmtune demo --out DIR``: the whole pipeline on the bundled example logs.

The same as ``fsmtune run`` (:func:`fsmtune.pipeline.run_unit`) on the paper-plant example FRF
(the paper's plant with a 1 ms camera delay and measurement noise) and the bundled hysteresis
loop log: identify → hysteresis → tune ``improved-adrc-ilc`` and the baselines → export →
``report.html``. Besides the files of ``fsmtune run`` it writes ``fit.png``, the identification
plot of ``fsmtune identify --plot``. The library function is :func:`fsmtune.demo.run_demo`.

The demo tunes with the ``fast`` solver budget by default so that it finishes in minutes;
``--budget default`` runs the full tuner (as ``fsmtune run`` does).
"""
from __future__ import annotations

__all__ = ["add_arguments", "run"]


def add_arguments(parser) -> None:
    parser.add_argument("--out", required=True, metavar="DIR", help="directory for the results")
    parser.add_argument("--budget", default="fast", choices=("default", "fast"),
                        help="tuner effort (default: fast, a few minutes; 'default' is the full tune)")
    parser.add_argument("--seed", type=int, default=0, metavar="N", help="tuner and noise seed")
    parser.add_argument("--json", action="store_true", help="print a summary document to stdout")


def run(args) -> int:
    from ..demo import run_demo
    from ..pipeline import RunOptions
    from .run import finish_unit

    res = run_demo(args.out, RunOptions(budget=args.budget, seed=args.seed), progress=True)
    extra = [f"  and {res['files']['fit_plot']}"] if "fit_plot" in res["files"] else []
    return finish_unit(res["summary"], res if args.json else None, extra)
