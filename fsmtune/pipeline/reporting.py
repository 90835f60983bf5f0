"""Stage 7 and the assembly of a unit's output: the report, the summary, the deliverables.

:func:`build_report` (``report.html`` and its figures) of whatever the unit got to; ``_summary``
(the content of ``summary.json``) and ``_deliverables`` (the files other than the report, none
for a unit that failed), used by :func:`fsmtune.pipeline.compute_unit`.
"""
from __future__ import annotations

import math
import time
from dataclasses import replace

from .. import __version__
from .options import RUN_SCHEMA, RunOptions
from .progress import _silent
from .results import ReportResult, _json_bytes, _Stages

__all__ = ["build_report"]


def build_report(unit: str, stages: _Stages, options: RunOptions, *, status="ok", reason=None,
                 commands=(), files=(), prog=None, started=None, executor=None) -> ReportResult:
    """Stage 7: the report of whatever the unit got to (figures with ``options.figures``).

    ``stages`` holds the results so far (the composition's record); ``files`` are the unit's
    other files (the figures and ``report.html``/``summary.json`` are added to the list it
    shows); the page shows the step times of ``prog`` and, with ``started`` (a
    ``time.perf_counter()``), the ``total`` until the figures are drawn.

    Parameters
    ----------
    unit : str
        The unit's name (the FRF log's stem), the report's title.
    stages : _Stages
        The stage results the unit got to (internal: :func:`compute_unit` fills it).
    options : RunOptions
        The run's options; read here: ``figures`` (draw the figures, matplotlib) and
        ``max_sensitivity`` (the ``Ms`` bound the report and its sensitivity plot show).
    status : {"ok", "rejected", "error"}
        The unit's status (docs/formats.md#run-summary); a failed unit's report says why.
    reason : str, optional
        Why the unit failed (``None`` for ``"ok"``).
    commands : sequence of str
        The "Reproduce" block's lines (:func:`reproduce_commands`).
    files : sequence of str
        The unit's other files (paths relative to its directory), listed on the page.
    prog : optional
        The unit's progress reporter (internal: :func:`compute_unit` makes it): its step times
        (s) are shown on the page, and drawing the figures is one more step; ``None``: silent,
        no step times.
    executor : concurrent.futures.Executor, optional
        The unit's pool: the figures are drawn on it in parallel (:func:`build_figures`).
    started : float, optional
        ``time.perf_counter()`` (s) at the start of the unit; the page's ``total`` time runs
        from it until the figures are drawn. ``None``: no total.

    Returns
    -------
    ReportResult
        ``report.html`` and its figures (name -> PNG bytes).
    """
    from ..report import ReportData, build_figures, render_report

    h = stages.hysteresis
    data = ReportData(unit=unit, status=status, reason=reason,
                      frf=stages.plant.frf if stages.plant else None,
                      fit=stages.plant.fit if stages.plant else None,
                      ts=h.ts if h else None, hysteresis=h.fit if h else None,
                      scenarios=stages.loop.scenarios if stages.loop else (),
                      runs=stages.runs(), max_sensitivity=options.max_sensitivity,
                      commands=tuple(commands), timings={}, inputs=stages.inputs(),
                      version=__version__,
                      firmware_check=stages.firmware.check if stages.firmware is not None else None)
    prog = _silent(prog)
    figs = {}
    if options.figures:
        with prog.step("report", "draw the report's figures"):
            figs = build_figures(data, executor=executor)
    names = sorted([*files, *(f"figures/{n}.png" for n in figs)]) + ["report.html", "summary.json"]
    if started is not None:
        prog.timings["total"] = time.perf_counter() - started
    data = replace(data, figures=figs, files=tuple(names),
                   timings={k: round(v, 2) for k, v in prog.timings.items()})
    return ReportResult(render_report(data), figs)


def _scenario_summary(s) -> dict:
    d = {"rmse": s.rmse, "max_abs": s.max_abs, "diverged": s.diverged}
    if s.trial_rmse:
        d["trials"] = len(s.trial_rmse)
        d["last_trial_rmse"] = s.trial_rmse[-1]
    if s.ilc_convergence_norm is not None:
        d["ilc_convergence_norm"] = s.ilc_convergence_norm
    return d


def _summary(unit, frf, log, out, opts, stages: _Stages, failure) -> dict:
    """The unit's ``summary.json`` without ``files``/``timings``/``wall_s`` (added last)."""
    d = stages.delivered
    ok_h = stages.hysteresis is not None and stages.hysteresis.accepted
    s = {"schema": RUN_SCHEMA, "version": __version__, "unit": unit, "frf": frf,
         "hysteresis_log": log, "out_dir": out,
         "status": failure.status if failure else "ok",
         "exit_code": failure.exit_code if failure else 0,
         "reason": failure.reason if failure else None, "controller": opts.kind,
         "plant": stages.plant.summary() if stages.plant else None,
         "hysteresis": stages.hysteresis.summary() if ok_h else None,
         "scenarios": ({sc.name: _scenario_summary(sc) for sc in d.sim.scenarios}
                       if d is not None and d.sim is not None else {}),
         "ms": (d.loop.ms if d.loop.stable else math.inf) if d is not None and d.loop else None,
         "ms_on_data": (d.loop.data.ms if d is not None and d.loop is not None
                        and getattr(d.loop, "data", None) is not None else None),
         "baselines": {b.kind: b.baseline_summary() for b in stages.baselines},
         "outperformed_by": _outperformed(stages),
         "firmware_check": stages.firmware.check if stages.firmware is not None else None,
         "files": [],
         "options": opts.to_dict()}
    if stages.loop is not None:
        s["delay_frames"] = stages.loop.delay_frames
        s["plant_loop_delay_s"] = stages.loop.plant.delay_s
    return s


def _outperformed(stages: _Stages) -> dict:
    """``{scenario: {kind: rmse}}`` of the tuned baselines that beat the delivered set."""
    from ..report.html import outperformed_by

    d = stages.delivered
    return outperformed_by(d.sim if d is not None else None,
                           [(b.kind, b.sim) for b in stages.baselines
                            if b.error is None and not b.rejected and b.tuned])


def _deliverables(stages: _Stages, failure) -> dict:
    """The files of the unit other than the report: none for a unit that failed."""
    if failure is not None:
        return {}
    out = {**stages.plant.files(), **(stages.hysteresis.files() if stages.hysteresis else {}),
           **stages.loop.files()}
    for k in (stages.delivered, *stages.baselines):
        if k.written:
            out[k.file_name] = _json_bytes(k.document)
    return {**out, **(stages.firmware.files() if stages.firmware else {})}
