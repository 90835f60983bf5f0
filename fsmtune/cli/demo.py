"""``fsmtune demo --out DIR``: the whole pipeline on the bundled example logs.

The same as ``fsmtune run`` (:func:`fsmtune.pipeline.run_unit`) on the paper-plant example FRF
(the paper's plant with a 1 ms camera delay and measurement noise) and the bundled hysteresis
loop log: identify → hysteresis → tune ``improved-adrc-ilc`` and the baselines → export →
``report.html``. Besides the files of ``fsmtune run`` it writes ``fit.png``, the identification
plot of ``fsmtune identify --plot``.

The demo tunes with the ``fast`` solver budget by default so that it finishes in minutes;
``--budget default`` runs the full tuner (as ``fsmtune run`` does).
"""
from __future__ import annotations

import shlex
import sys
from pathlib import Path

__all__ = ["add_arguments", "run", "run_demo"]


def add_arguments(parser) -> None:
    parser.add_argument("--out", required=True, metavar="DIR", help="directory for the results")
    parser.add_argument("--budget", default="fast", choices=("default", "fast"),
                        help="tuner effort (default: fast, a few minutes; 'default' is the full tune)")
    parser.add_argument("--seed", type=int, default=0, metavar="N", help="tuner and noise seed")
    parser.add_argument("--json", action="store_true", help="print a summary document to stdout")


def run_demo(out_dir, options=None, progress: bool = False, plot: bool = True) -> dict:
    """Run the demo pipeline into ``out_dir``.

    Parameters
    ----------
    out_dir : str or Path
        Created if missing; receives the files of :func:`fsmtune.pipeline.run_unit` and, with
        ``plot``, ``fit.png``.
    options : RunOptions, optional
        Default ``RunOptions(budget="fast")``.
    progress : bool
        Progress lines on stderr.
    plot : bool
        Also write ``fit.png`` (the ``fsmtune identify --plot`` figure).

    Returns
    -------
    dict
        ``schema: fsmtune.demo/1``, ``input`` (the example FRF's name), ``files`` (role →
        path: ``plant``, ``hysteresis``, ``params``, ``report``, ``summary``, ``fit_plot``, ``c``
        …), ``plant`` (the plant.json document, when identified) and ``summary`` (the unit's
        summary: status, exit code, reason, metrics).
    """
    from .._io import read_json
    from ..pipeline import RunOptions, example_inputs, run_unit

    out = Path(out_dir)
    frf, log = example_inputs()
    opts = options or RunOptions(budget="fast")
    # the report's reproduce line: `fsmtune demo` when its flags say it all, else the
    # equivalent `fsmtune run` on the bundled logs (built by run_unit)
    plain = isinstance(opts.budget, str) and opts == RunOptions(budget=opts.budget, seed=opts.seed)
    cmd = None
    if plain:
        cmd = (f"fsmtune demo --out {shlex.quote(str(out))}"
               + ("" if opts.budget == "fast" else f" --budget {opts.budget}")
               + ("" if opts.seed == 0 else f" --seed {opts.seed}"))
    summary = run_unit(frf, out, log, opts, progress=progress, commands_prefix=cmd)
    files = {}
    roles = {"plant.json": "plant", "hysteresis.json": "hysteresis", "params.json": "params",
             "report.html": "report", "summary.json": "summary", "plant-loop.json": "plant_loop"}
    for name in summary["files"]:
        key = roles.get(name) or (name.rsplit(".", 1)[0].replace("-", "_").replace("/", "_"))
        files[key] = str(out / name)
    plant = read_json(out / "plant.json") if "plant.json" in summary["files"] else None
    if plot and summary.get("plant") is not None and summary["status"] == "ok":
        from ..data.frf import read_frf
        from ..identify.plant_fit import PlantFit
        from ..identify.plots import plot_fit

        files["fit_plot"] = str(plot_fit(read_frf(frf), PlantFit.from_dict(plant), out / "fit.png"))
    return {"schema": "fsmtune.demo/1", "input": frf.name, "hysteresis_log": log.name,
            "files": files, "plant": plant, "summary": summary}


def run(args) -> int:
    from ..pipeline import RunOptions
    from .run import finish_unit

    res = run_demo(args.out, RunOptions(budget=args.budget, seed=args.seed), progress=True)
    extra = [f"  and {res['files']['fit_plot']}"] if "fit_plot" in res["files"] else []
    return finish_unit(res["summary"], res if args.json else None, extra)
