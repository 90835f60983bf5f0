"""One unit from end to end: the composition of the stages and its output.

:func:`compute_unit` runs the stages and returns a :class:`~fsmtune.pipeline.UnitOutput`
(summary and files as bytes) without writing; :func:`write_unit_output` writes it;
:func:`run_unit` is the two (the per-unit task of ``fsmtune run``); :func:`summary_row` is a
unit's row of the batch table.
"""
from __future__ import annotations

import math
import time
from pathlib import Path

from .commands import reproduce_commands
from .firmware import export_firmware
from .identification import identify_plant, identify_unit_hysteresis, prepare_loop
from .options import RUN_SCHEMA, RunOptions, UnitFailed
from .progress import _Progress
from .reporting import _deliverables, _summary, build_report
from .results import UnitOutput, _Stages
from .tuning import (_kind_result, learning_feedback_kind, submit_tunes, tune_baselines,
                     tune_delivered)

__all__ = ["compute_unit", "write_unit_output", "run_unit", "summary_row", "check_unit_dir"]


def _is_run_folder(d: Path) -> bool:
    """Whether ``d`` holds an earlier unit's output (a ``summary.json`` of a run)."""
    import json

    try:
        doc = json.loads((d / "summary.json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return False
    return isinstance(doc, dict) and doc.get("schema") == RUN_SCHEMA


def check_unit_dir(out_dir, option: str = "--out", inputs=()) -> Path:
    """Check, before anything is computed, that a unit's directory may be replaced as a whole
    (docs/cli.md#output-files): a writable place for a directory
    (:func:`fsmtune._io.check_output_path`), missing, empty or holding an earlier run's
    output (its ``summary.json``), and holding none of the unit's inputs.

    Parameters
    ----------
    out_dir : str or Path
        The unit's directory (``fsmtune run --out DIR``, or ``DIR/<stem>`` in a batch).
    option : str
        The option that named it, for the message.
    inputs : iterable of str or Path or None
        The unit's input files (FRF log, hysteresis log, scenario file); ``None`` or a name
        that is not a file is skipped.

    Returns
    -------
    Path
        ``out_dir``.

    Raises
    ------
    InputError
        Naming ``out_dir`` and ``option`` (exit 2).
    """
    import os

    from .._io import check_output_path
    from ..errors import InputError

    out = check_output_path(out_dir, option, directory=True)
    if not out.is_dir():
        return out
    real = Path(os.path.realpath(out))
    for inp in inputs:
        if inp is not None and Path(inp).is_file():
            r = Path(os.path.realpath(inp))
            if real in r.parents:
                raise InputError(out, f"{option}: holds the input {inp}; the folder is replaced "
                                      "as a whole, give another directory")
    if any(out.iterdir()) and not _is_run_folder(out):
        raise InputError(out, f"{option}: the directory is not empty and holds no earlier run "
                              "(no summary.json); give a new or empty directory")
    return out


#: failures of the numerical libraries that mean "this input cannot be computed": the unit's
#: bad input (exit 2, docs/cli.md#exit-statuses), named by the file of the stage
_NUMERIC_FAILURES = (ValueError, FloatingPointError, OverflowError, MemoryError, RecursionError)


def _numeric_failure(exc, path, shown) -> UnitFailed:
    what = " ".join(str(exc).split()) or type(exc).__name__
    if isinstance(exc, MemoryError):
        what = "out of memory (the input is too large)"
    name = (shown or {}).get(str(path), str(path))
    return UnitFailed("error", 2, f"{name}: {what[:300]}")


def _run_stages(frf, log, opts, stages: _Stages, prog, executor, scenarios, shown) -> None:
    """Stages 1–6 into ``stages``; raises UnitFailed (its partial result added first)."""
    pending = {}
    try:
        try:  # numpy's LinAlgError is a ValueError
            stages.plant = identify_plant(frf, opts, prog=prog, shown=shown)
        except _NUMERIC_FAILURES as exc:
            raise _numeric_failure(exc, frf, shown) from None
        if log is not None:
            try:
                stages.hysteresis = identify_unit_hysteresis(log, opts, prog=prog, shown=shown)
            except _NUMERIC_FAILURES as exc:
                raise _numeric_failure(exc, log, shown) from None
        stages.loop = prepare_loop(stages.plant, opts, scenarios=scenarios, shown=shown)
        prog.release()  # the input is good: the long stages report as they go
        hyst = stages.hysteresis.model() if stages.hysteresis else None
        fb_kind = learning_feedback_kind(opts)
        others = [k for k in opts.baselines if k != fb_kind]
        # with a feedback to learn on: that tune and one other first, the learning as soon as
        # the feedback is there (ahead of the rest in the executor's queue), then the others
        first = [fb_kind, *others[:1]] if fb_kind else [opts.kind, *others]
        later = others[1:] if fb_kind else []
        kw = dict(progress=prog.enabled, unit=prog.unit)
        drivers = None
        if executor is not None:
            # each tune is a driver thread here whose own tasks (spaces, starts, candidates)
            # share the executor: the cores stay busy to the end, not one kind per core
            from concurrent.futures import ThreadPoolExecutor

            from ..batch_workers import _Workers
            from ..tune.tasks import Lanes

            drivers = ThreadPoolExecutor(max_workers=1 + len(opts.baselines))
            lanes = Lanes(executor, _Workers(executor).slots())
            kw["executor"] = drivers

        order = [*first, *([opts.kind] if fb_kind else []), *later]

        def submit(kinds, **more):
            # the feedback kind and the delivered kind (the critical path) go first; among the
            # baselines, the one started first
            for k in kinds:
                lane = lanes.lane(0 if k in (fb_kind, opts.kind) else 1, order.index(k))
                pending.update(submit_tunes(stages.loop, hyst, opts, kinds=[k],
                                            tune_executor=lane, **kw, **more))
        try:
            if drivers is not None:
                submit(first)
            known, feedback = {}, None
            if fb_kind:
                known[fb_kind] = fb = _kind_result(fb_kind, stages.loop, hyst, opts, prog, pending)
                feedback = fb.params if fb.error is None else None
                if drivers is not None:
                    submit([opts.kind, *later], feedback=feedback)
            try:
                stages.delivered = tune_delivered(stages.loop, hyst, opts, prog=prog,
                                                  pending=pending, feedback=feedback)
            finally:
                if drivers is not None:
                    lanes.release()
            stages.baselines = tune_baselines(stages.loop, hyst, opts, prog=prog, pending=pending,
                                              known=known)
        finally:
            if drivers is not None:
                drivers.shutdown(wait=True, cancel_futures=True)
        if opts.tune:
            stages.firmware = export_firmware(stages.delivered, stages.loop, opts, prog=prog,
                                              hysteresis=hyst)
    except UnitFailed as failure:
        stages.add(failure.partial)
        raise
    finally:
        for fut in pending.values():
            fut.cancel()  # the baselines of a unit whose delivered tune failed


def compute_unit(frf_path, hysteresis_log=None, options: RunOptions | None = None, *, out_dir,
                 progress: bool = False, commands_prefix: str | None = None, executor=None,
                 scenarios=None, shown=None) -> UnitOutput:
    """Run the pipeline on one unit and return its summary and files, writing nothing.

    Parameters are those of :func:`run_unit`; ``out_dir`` is only named (in the summary and
    the reproduce commands). ``scenarios``: the run's scenarios as :func:`run_scenarios` gives
    them (read once for a batch; default read here). ``shown``: ``{path read: path shown}`` for
    inputs read from a copy (a batch worker), so messages and the summary name the originals.

    Parameters
    ----------
    frf_path : str or Path
        FRF log of the unit (docs/formats.md#frf-csv; a time-series log also works).
    hysteresis_log : str or Path, optional
        ``time_s,input,output`` log of the actuator's hysteresis loop
        (docs/formats.md#time-series-csv); ``None``: no hysteresis in the loop.
    options : RunOptions, optional
        Default ``RunOptions()``, the defaults of ``fsmtune run`` (docs/cli.md#run).
    out_dir : str or Path
        The unit's directory, only named (nothing is written).
    progress : bool
        Print progress of the long steps on stderr (default ``False``).
    commands_prefix : str, optional
        How the run itself is invoked, for the report's "Reproduce" block (default a
        ``fsmtune run`` command built from the arguments).
    executor : concurrent.futures.Executor, optional
        Runs the tunes of the delivered kind and the baselines in parallel (:func:`submit_tunes`);
        the results are those of the serial run. Default: one after the other here.
    scenarios : tuple of fsmtune.sim.scenarios.Scenario, optional
        The run's scenarios (:func:`run_scenarios`); default read here.
    shown : dict, optional
        ``{path read: path shown}`` (str or Path): the names messages and the summary give the
        inputs.

    Returns
    -------
    UnitOutput
        The summary (docs/formats.md#run-summary) and every file as bytes, for
        :func:`write_unit_output`. A bad input or a failed acceptance test is a result
        (``status``, ``exit_code``, ``reason``), not an exception.
    """
    from .._io import dumps_json

    t_start = time.perf_counter()
    opts = options or RunOptions()
    shown = {str(k): str(v) for k, v in (shown or {}).items()}
    frf_path = Path(frf_path)
    frf_s = shown.get(str(frf_path), str(frf_path))
    log_s = None if hysteresis_log is None else shown.get(str(hysteresis_log), str(hysteresis_log))
    prog = _Progress(progress, frf_path.stem, hold=True)
    stages, failure = _Stages(), None
    try:
        _run_stages(frf_path, hysteresis_log, opts, stages, prog, executor, scenarios, shown)
    except UnitFailed as exc:
        failure = exc
        if exc.exit_code == 2:
            prog.discard()  # bad input: the command's one error line says it all
        else:
            prog.release()
            prog.say(f"{exc.status}: {exc.reason}")
    summary = _summary(frf_path.stem, frf_s, log_s, str(out_dir), opts, stages, failure)
    writes = _deliverables(stages, failure)
    commands = reproduce_commands(frf_s, log_s, out_dir, opts, None if failure else stages,
                                  commands_prefix)
    report = build_report(frf_path.stem, stages, opts, status=summary["status"],
                          reason=summary["reason"], commands=commands, files=tuple(writes),
                          prog=prog, started=t_start, executor=executor)
    writes.update(report.files())
    prog.release()
    summary["files"] = sorted(writes) + ["report.html", "summary.json"]
    summary["timings"] = {k: round(v, 3) for k, v in prog.timings.items()}
    summary["wall_s"] = round(time.perf_counter() - t_start, 3)
    files = (*writes.items(), ("report.html", report.html.encode("utf-8")),
             ("summary.json", dumps_json(summary).encode("utf-8")))
    return UnitOutput(summary, files)


def write_unit_output(out_dir, output: UnitOutput) -> Path:
    """Replace the unit's directory ``out_dir`` as a whole by one holding its files: built in a
    temporary sibling directory, then renamed into place (:func:`fsmtune._io.replace_dir`), so
    it never mixes an earlier run's files (firmware, parameter sets) with this one's — a unit
    that failed leaves its report and summary only (docs/cli.md#output-files). Paths must be
    relative and stay inside ``out_dir`` (docs/formats.md#conventions).

    Parameters
    ----------
    out_dir : str or Path
        The unit's directory (created with its parents; an existing one is replaced, with
        everything in it: :func:`check_unit_dir` says whether that is safe).
    output : UnitOutput
        What :func:`compute_unit` (or :func:`fsmtune.batch.run_job` on a worker) returned:
        ``(relative path, bytes)`` pairs.

    Returns
    -------
    Path
        ``out_dir``.

    Raises
    ------
    ValueError
        For a file path that is absolute, empty or leaves ``out_dir`` (``..``); nothing is
        written then.
    InputError
        The directory cannot be written; the old one is left as it was.
    """
    from .._io import replace_dir

    return replace_dir(out_dir, output.files)


def run_unit(frf_path, out_dir, hysteresis_log=None, options: RunOptions | None = None,
             progress: bool = False, commands_prefix: str | None = None,
             executor=None) -> dict:
    """Run the whole pipeline on one unit and write its files; returns its summary
    (``schema: fsmtune.run/1``).

    Parameters
    ----------
    frf_path : str or Path
        FRF log of the unit (docs/formats.md; a time-series log also works, as for
        ``fsmtune identify``).
    out_dir : str or Path
        Output directory (created); see the module docstring for the files.
    hysteresis_log : str or Path, optional
        ``time_s,input,output`` log of the actuator's hysteresis loop.
    options : RunOptions, optional
    progress : bool
        Print progress of the long steps on stderr.
    commands_prefix : str, optional
        How the run itself is invoked, for the report's "Reproduce" block (default a
        ``fsmtune run`` command built from the arguments).
    executor : concurrent.futures.Executor, optional
        Runs the tunes of the delivered kind and the baselines in parallel (a
        ``ProcessPoolExecutor``, ``dask.distributed.Client.get_executor()``); the results are
        those of the serial run. Default: one after the other in this process.

    Returns
    -------
    dict
        ``schema``, ``version``, ``unit``, ``status`` (``ok``/``rejected``/``error``),
        ``exit_code`` (0/3/2), ``reason``, ``controller``, ``plant``, ``hysteresis``,
        ``scenarios`` (per scenario ``rmse``, ``max_abs``, ``diverged``, ``ilc_convergence_norm``
        of the delivered set), ``ms``, ``baselines`` (per kind: per-scenario RMSE or the error),
        ``timings`` (s), ``wall_s``, ``files``, ``out_dir``, ``options``.
    """
    output = compute_unit(frf_path, hysteresis_log, options, out_dir=Path(out_dir),
                          progress=progress, commands_prefix=commands_prefix, executor=executor)
    write_unit_output(out_dir, output)
    return output.summary


def summary_row(summary: dict) -> dict:
    """One flat row of the batch CSV from a unit's summary (see ``fsmtune run`` batch mode,
    docs/formats.md#batch-table).

    Parameters
    ----------
    summary : dict
        A unit's summary (``summary.json``, docs/formats.md#run-summary), as :func:`run_unit`
        returns it; the blocks a failed unit lacks give ``None`` values.

    Returns
    -------
    dict
        ``unit``, ``status``, ``exit_code``, ``reason``, ``wall_s`` (s), ``controller``, ``k``
        (output units per input unit), ``fn_hz`` (Hz), ``zeta``, ``delay_us`` (µs),
        ``rms_log_error``, ``hysteresis_max_width_pct`` (% of the loop's peak-to-peak),
        ``ms`` (``Ms`` of the delivered set's linear loop, infinity if unstable),
        ``ilc_norm_max`` (the largest ILC convergence norm over the scenarios),
        ``rmse_<scenario>`` and ``max_<scenario>`` of the delivered set (output units),
        ``rmse_mean_<kind>`` per baseline kind (the mean of its scenario RMSEs, output
        units; ``"error"`` when it failed, infinity when one of its RMSEs is missing or not
        finite, e.g. diverged), ``out_dir``. A value that is not known is ``None`` (``reason``
        ``""``).
    """
    row = {"unit": summary.get("unit"), "status": summary.get("status"),
           "exit_code": summary.get("exit_code"), "reason": summary.get("reason") or "",
           "wall_s": summary.get("wall_s"), "controller": summary.get("controller")}
    p = summary.get("plant") or {}
    row.update(k=p.get("k"), fn_hz=None if p.get("wn_rad_s") is None else p["wn_rad_s"] / (2 * math.pi),
               zeta=p.get("zeta"), delay_us=None if p.get("delay_s") is None else p["delay_s"] * 1e6,
               rms_log_error=p.get("rms_log_error"))
    h = summary.get("hysteresis") or {}
    row["hysteresis_max_width_pct"] = h.get("max_width_pct")
    row["ms"] = summary.get("ms")
    norms = [s.get("ilc_convergence_norm") for s in (summary.get("scenarios") or {}).values()
             if s.get("ilc_convergence_norm") is not None]
    row["ilc_norm_max"] = max(norms) if norms else None
    for name, s in (summary.get("scenarios") or {}).items():
        row[f"rmse_{name}"] = s.get("rmse")
        row[f"max_{name}"] = s.get("max_abs")
    for kind, b in (summary.get("baselines") or {}).items():
        vals = [v for k, v in b.items() if k != "error" and v is not None]
        row[f"rmse_mean_{kind}"] = (sum(vals) / len(vals)) if vals and all(
            math.isfinite(v) for v in vals) else ("error" if "error" in b else math.inf)
    row["out_dir"] = summary.get("out_dir")
    return row
