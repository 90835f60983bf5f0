"""The demo: the whole pipeline on the bundled example logs (``fsmtune demo``).

:func:`run_demo` is :func:`fsmtune.pipeline.run_unit` on the paper-plant example FRF (the
paper's plant with a 1 ms camera delay and measurement noise) and the bundled hysteresis loop
log: identify → hysteresis → tune ``improved-adrc-ilc`` and the baselines → export →
``report.html``. Besides the files of ``fsmtune run`` it writes ``fit.png``, the identification
plot of ``fsmtune identify --plot``. It runs the full tune (the ``default`` solver budget), the
kinds' tunes in parallel when given an executor (``fsmtune demo`` uses a process pool).
"""
from __future__ import annotations

import shlex
from pathlib import Path

__all__ = ["run_demo", "demo_command"]

_ROLES = {"plant.json": "plant", "hysteresis.json": "hysteresis", "params.json": "params",
          "report.html": "report", "summary.json": "summary", "plant-loop.json": "plant_loop"}


def demo_command(out_dir, options) -> str | None:
    """The ``fsmtune demo`` line that runs ``options`` into ``out_dir``, or ``None`` when its
    flags cannot say them (then the report shows the equivalent ``fsmtune run``)."""
    from .pipeline import RunOptions

    if options != RunOptions(seed=options.seed):
        return None
    return (f"fsmtune demo --out {shlex.quote(str(out_dir))}"
            + ("" if options.seed == 0 else f" --seed {options.seed}"))


def run_demo(out_dir, options=None, progress: bool = False, plot: bool = True,
             executor=None) -> dict:
    """Run the demo pipeline into ``out_dir``.

    Parameters
    ----------
    out_dir : str or Path
        Created if missing; receives the files of :func:`fsmtune.pipeline.run_unit` and, with
        ``plot``, ``fit.png``.
    options : RunOptions, optional
        Default ``RunOptions()`` (the full tune).
    progress : bool
        Progress lines on stderr.
    plot : bool
        Also write ``fit.png`` (the ``fsmtune identify --plot`` figure).
    executor : concurrent.futures.Executor, optional
        Runs the tunes in parallel (:func:`~fsmtune.pipeline.run_unit`).

    Returns
    -------
    dict
        ``schema: fsmtune.demo/1``, ``input`` (the example FRF's name), ``files`` (role →
        path: ``plant``, ``hysteresis``, ``params``, ``report``, ``summary``, ``fit_plot``, ``c``
        …), ``plant`` (the plant.json document, when identified) and ``summary`` (the unit's
        summary: status, exit code, reason, metrics).
    """
    from ._io import read_json
    from .pipeline import RunOptions, example_inputs, run_unit

    out = Path(out_dir)
    frf, log = example_inputs()
    opts = options or RunOptions()
    summary = run_unit(frf, out, log, opts, progress=progress,
                       commands_prefix=demo_command(out, opts), executor=executor)
    files = {}
    for name in summary["files"]:
        key = _ROLES.get(name) or (name.rsplit(".", 1)[0].replace("-", "_").replace("/", "_"))
        files[key] = str(out / name)
    plant = read_json(out / "plant.json") if "plant.json" in summary["files"] else None
    if plot and summary.get("plant") is not None and summary["status"] == "ok":
        from .data.frf import read_frf
        from .identify.plant_fit import PlantFit
        from .identify.plots import plot_fit

        files["fit_plot"] = str(plot_fit(read_frf(frf), PlantFit.from_dict(plant), out / "fit.png"))
    return {"schema": "fsmtune.demo/1", "input": frf.name, "hysteresis_log": log.name,
            "files": files, "plant": plant, "summary": summary}
