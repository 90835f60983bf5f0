"""``report.html``: one self-contained page per unit (figures embedded as base64 PNG).

:func:`render_report` turns a :class:`ReportData` — the results of the pipeline's steps, any of
which may be missing when an earlier step failed — into HTML text; :func:`build_figures` draws
the figures (matplotlib, lazily) that the page embeds. Nothing here writes a file: the pipeline
writes the page atomically after everything succeeded (or, for a unit that failed its
acceptance test, writes the page that says why).

Sections: status (and the reason of a failure), inputs, plant identification (Bode plot of
measurement and fit with its 95 % band, parameter table with intervals), hysteresis (loops and
both models), the Table-1-style comparison of every controller, time responses per scenario
(tuned vs baselines), ILC error per trial and the lifted convergence norm, sensitivity with the
scenario frequencies marked, robustness variants, solver statistics, files written, and the
exact commands that reproduce the run.

The data classes are :mod:`fsmtune.report.html_data` and the sections
:mod:`fsmtune.report.html_sections`; this module owns the page (:func:`render_report`) and its
figures (:func:`build_figures`), and re-exports the data classes.
"""
from __future__ import annotations

import math

from .html_data import PAPER_TABLE1, ControllerRun, ReportData, outperformed_by, scenario_freqs_hz
from .html_sections import (_e, _section_comparison, _section_files, _section_firmware,
                            _section_hysteresis, _section_ilc, _section_inputs, _section_plant, _section_responses,
                            _section_robustness, _section_sensitivity, _section_solver,
                            _section_status)

__all__ = ["outperformed_by", "ControllerRun", "ReportData", "build_figures", "render_report", "PAPER_TABLE1"]


def build_figures(data: ReportData, dpi: int = 90, executor=None) -> dict:
    """Draw the report's figures for ``data``; returns ``{name: PNG bytes}``.

    Names: ``bode``, ``hysteresis``, ``responses``, ``ilc``, ``sensitivity`` (each only when
    its inputs exist; docs/formats.md#run-summary).

    Parameters
    ----------
    data : ReportData
        What the report shows (the fit, the hysteresis log and fit, the runs, the scenarios).
    dpi : int
        Resolution of every PNG (dots per inch; default 90).
    executor : concurrent.futures.Executor, optional
        Draws all figures but the last on it, in parallel, while this process draws the last
        (a unit's pool is idle by then); the same PNGs as drawn here. A figure whose task
        fails there (a lost worker) is drawn here.

    Returns
    -------
    dict
        ``{name: PNG bytes}``.
    """
    from . import figures as F

    jobs = []
    unit_out = (data.fit.plant.output_unit if data.fit is not None else "") or "µrad"
    if data.frf is not None and data.fit is not None:
        jobs.append(("bode", F.bode_figure, (data.frf, data.fit)))
    if data.ts is not None and data.hysteresis is not None:
        jobs.append(("hysteresis", F.hysteresis_figure, (data.ts, data.hysteresis)))
    with_sim = [(r.label, r.sim) for r in data.runs if r.sim is not None]
    if with_sim:
        windows = {sc.name: sc.metric_start_s for sc in data.scenarios}
        jobs.append(("responses", F.responses_figure, (with_sim, unit_out, windows)))
    # ILC runs with a learning curve to show (a run diverged from its first trial has none)
    ilc = [(lab, s) for lab, s in with_sim
           if any(x.trial_rmse and sum(math.isfinite(v) for v in x.trial_rmse) >= 2
                  for x in s.scenarios)]
    if ilc:
        jobs.append(("ilc", F.ilc_trials_figure, (ilc, unit_out)))
    loops = [(r.label, r.loop) for r in data.runs if r.loop is not None]
    if loops:
        jobs.append(("sensitivity", F.sensitivity_figure,
                     (loops, scenario_freqs_hz(data.scenarios), data.max_sensitivity)))
    futs = {}
    if executor is not None and len(jobs) > 1:
        for name, fn, args in jobs[:-1]:
            try:
                futs[name] = executor.submit(fn, *args, dpi=dpi)
            except Exception:  # noqa: BLE001 - a closed or broken pool: drawn here below
                break
    figs = {}
    for name, fn, args in reversed(jobs):  # the last one here first, while the others draw
        fut = futs.get(name)
        if fut is not None:
            try:
                figs[name] = fut.result()
                continue
            except Exception:  # noqa: BLE001 - the task failed there: drawn here (raises if it must)
                pass
        figs[name] = fn(*args, dpi=dpi)
    return {name: figs[name] for name, _, _ in jobs}


_CSS = """
body{font-family:system-ui,-apple-system,"Segoe UI",Roboto,sans-serif;max-width:1100px;
margin:1.5em auto;padding:0 1em;color:#222;line-height:1.4}
h1{font-size:1.6em;margin-bottom:.2em}h2{font-size:1.25em;border-bottom:1px solid #ccc;
padding-bottom:.2em;margin-top:1.6em}h3{font-size:1.05em}
table{border-collapse:collapse;margin:.6em 0;font-size:.9em}
th,td{border:1px solid #ccc;padding:.25em .5em;text-align:right}
th{background:#f2f2f2}td.l,th.l{text-align:left}
tr.tuned td{background:#fff6e8;font-weight:600}
.status{padding:.6em 1em;border-radius:4px;margin:1em 0;font-weight:600}
.ok{background:#e6f4ea;border:1px solid #8bc79a}.bad{background:#fdecea;border:1px solid #e08a80}
.warn{background:#fff4e5;border:1px solid #e0a050}
img{max-width:100%;border:1px solid #eee}
pre{background:#f6f8fa;padding:.7em;overflow-x:auto;font-size:.85em}
.muted{color:#666;font-size:.9em}.div{color:#b00020;font-weight:600}
"""


def render_report(data: ReportData) -> str:
    """The HTML page for ``data`` (figures taken from ``data.figures``)."""
    title = f"fsmtune report — {data.unit}"
    body = [f"<h1>{_e(title)}</h1>",
            f"<p class='muted'>fsmtune {_e(data.version)}</p>",
            _section_status(data), _section_inputs(data), _section_plant(data),
            _section_hysteresis(data) if data.fit is not None else "",
            _section_comparison(data), _section_responses(data), _section_ilc(data),
            _section_sensitivity(data), _section_robustness(data), _section_solver(data),
            _section_firmware(data), _section_files(data)]
    return ("<!DOCTYPE html>\n<html lang='en'><head><meta charset='utf-8'>"
            f"<title>{_e(title)}</title><style>{_CSS}</style></head><body>\n"
            + "\n".join(b for b in body if b) + "\n</body></html>\n")
