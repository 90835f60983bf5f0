"""Stages 4 and 5 of a unit: the delivered kind and the baseline kinds, tuned.

:func:`tune_delivered` (``params.json``) and :func:`tune_baselines` (``params-<kind>.json``),
each tune run here or on an executor (:func:`submit_tunes`; the task itself is
:mod:`fsmtune.pipeline.tune_task`), and :func:`learning_feedback_kind`, the baseline the
delivered learning kind learns on. A tune's outcome is completed here into a
:class:`~fsmtune.pipeline.KindResult` (its linear analysis, the reference row).
"""
from __future__ import annotations

import math

from .options import PAPER_REFERENCE, RunOptions, UnitFailed
from .progress import _silent
from .results import KindResult, LoopSetup
from .tune_task import _Outcome, _tune_kind

__all__ = ["learning_feedback_kind", "submit_tunes", "tune_delivered", "tune_baselines"]


def _reference_run(kind, loop: LoopSetup, options, baseline_sim):
    """The report's row of the tuner's baseline of ``kind`` (the paper's gains or the law's
    defaults), with its linear analysis when it has one on these scenarios."""
    from ..report import ControllerRun
    from ..sim.analysis import analyse_loop
    from ..sim.simulate import check_trials
    from ..tune.tuner import baseline_params

    bps = baseline_params(kind, loop.plant, options.ts_s, loop.delay_frames,
                          math.inf if options.u_max is None else options.u_max)
    try:
        check_trials(bps, loop.scenarios)  # a learning set needs a trial on every scenario
        bloop = analyse_loop(loop.plant, bps, loop.scenarios)
    except ValueError:
        bloop = None
    label = f"paper gains ({kind})" if kind in PAPER_REFERENCE else f"untuned defaults ({kind})"
    return ControllerRun(label, kind, "reference", None, baseline_sim, bloop)


def _complete(out: _Outcome, loop: LoopSetup, options: RunOptions) -> KindResult:
    """The :class:`KindResult` of a tune's outcome: its ParamSet, the linear analysis and, for
    the delivered kind, the reference row (the same here whichever worker tuned it)."""
    from ..controllers.base import ParamSet
    from ..sim.analysis import analyse_loop

    if out.error is not None:
        return KindResult(out.kind, out.role, error=out.error, error_code=out.error_code,
                          payload=out.payload, tuned=out.tuned, seconds=out.seconds)
    ps = ParamSet(*out.params)
    reference = None
    if out.role == "tuned" and out.baseline_sim is not None:
        reference = _reference_run(out.kind, loop, options, out.baseline_sim)
    return KindResult(out.kind, out.role, ps, out.document, out.sim,
                      analyse_loop(loop.plant, ps, loop.scenarios), rejected=out.rejected,
                      reference=reference, tuned=out.tuned, seconds=out.seconds)


def learning_feedback_kind(options: RunOptions) -> str | None:
    """The baseline kind whose tuned set the delivered kind learns on, or ``None``.

    ``improved-adrc-ilc`` learns on the ``improved-adrc`` set of the same run when that is one
    of the baselines: the tuner's ``improved-adrc`` problem is the ILC kind's feedback problem,
    so the feedback is tuned once and the delivered set is exactly what ``fsmtune tune
    --controller improved-adrc-ilc`` gives (docs/tuning.md#ilc-stage).

    Parameters
    ----------
    options : RunOptions
        The run's options: the delivered ``kind``, the ``baselines`` and ``tune``.
    """
    from ..tune.space import FEEDBACK_KIND

    fb = FEEDBACK_KIND.get(options.kind)
    return fb if options.tune and fb in options.baselines else None


def submit_tunes(loop: LoopSetup, hysteresis, options: RunOptions, executor, *, progress=False,
                 unit="", kinds=None, feedback=None, tune_executor=None) -> dict:
    """Start the tunes of ``kinds`` (default the delivered kind, then the baselines) on
    ``executor``; returns ``{kind: future}`` for :func:`tune_delivered` and
    :func:`tune_baselines`. The task and its arguments and result are picklable (a process
    pool, Dask; docs/batch.md#on-this-machine---workers-n).

    Parameters
    ----------
    loop : LoopSetup
        The unit's sampled loop (:func:`prepare_loop`): the plant, ``delay_frames``, the
        scenarios.
    hysteresis : object or None
        The hysteresis model put in front of the plant (:meth:`HysteresisResult.model`,
        normalised, input units), or ``None`` (a unit without a hysteresis log).
    options : RunOptions
        The run's options: the delivered ``kind``, the ``baselines`` and every tuning option.
    executor : concurrent.futures.Executor
        Where the tunes run (a process pool, ``dask.distributed.Client.get_executor()``).
    progress : bool
        Each tune prints its progress lines on the stderr of the process it runs in (default
        ``False``).
    unit : str
        The unit's name in those lines (the FRF log's stem).
    kinds : sequence of str, optional
        The kinds to start (each ``options.kind`` or one of ``options.baselines``); default
        all of them, the delivered kind first.
    feedback : ParamSet, optional
        The feedback set the delivered (learning) kind learns on (``tune(feedback=…)``).
    tune_executor : concurrent.futures.Executor, optional
        Where each tune's own tasks run (``tune(executor=…)``); then ``executor`` must run its
        tasks in this process (a thread pool: the tunes are drivers that wait on
        ``tune_executor``).

    Returns
    -------
    dict
        ``{kind: concurrent.futures.Future}``, each of the tune's (picklable) outcome.
    """
    all_kinds = (options.kind, *options.baselines)
    out = {}
    for kind in kinds or all_kinds:
        role = "tuned" if kind == options.kind else "baseline"
        out[kind] = executor.submit(_tune_kind, kind, role, all_kinds.index(kind) + 1,
                                    len(all_kinds), loop, hysteresis, options, progress, unit,
                                    feedback if kind == options.kind else None, tune_executor)
    return out


def _kind_result(kind, loop, hysteresis, options, prog, pending, feedback=None) -> KindResult:
    """The result of one kind: from its future in ``pending``, else tuned here."""
    prog = _silent(prog)
    fut = (pending or {}).get(kind)
    if fut is not None:
        out = fut.result()
    else:
        all_kinds = (options.kind, *options.baselines)
        out = _tune_kind(kind, "tuned" if kind == options.kind else "baseline",
                         all_kinds.index(kind) + 1, len(all_kinds), loop, hysteresis, options,
                         prog.enabled, prog.unit, feedback)
    prog.timings[f"tune {kind}"] = out.seconds
    return _complete(out, loop, options)


def tune_delivered(loop: LoopSetup, hysteresis, options: RunOptions, *, prog=None,
                   pending=None, feedback=None) -> KindResult:
    """Stage 4: tune the delivered kind (``options.kind``) on the unit's loop.

    ``hysteresis`` is the model in front of the plant (:meth:`HysteresisResult.model`) or
    ``None``; ``pending`` the futures of :func:`submit_tunes` (else the tune runs here).
    Raises :class:`UnitFailed` when there is no accepted set (``partial`` the result): exit 2
    when the kind cannot run on this input, else exit 3 (docs/tuning.md#acceptance).

    Parameters
    ----------
    loop : LoopSetup
        The unit's sampled loop (:func:`prepare_loop`): the plant, ``delay_frames``, the
        scenarios.
    hysteresis : object or None
        The hysteresis model put in front of the plant (:meth:`HysteresisResult.model`,
        normalised, input units), or ``None`` (a unit without a hysteresis log).
    options : RunOptions
        The run's options: ``kind`` (the delivered kind) and every tuning option (``ts_s``,
        ``u_max``, ``seed``, ``max_sensitivity``, ``robust``, ``budget``, ``tune_kw``;
        ``tune`` False: simulate its preset/default gains instead).
    prog : optional
        The unit's progress reporter (internal: :func:`compute_unit` makes it), which prints
        the step's start and end on stderr when enabled and records its wall time (s) in the
        summary's ``timings``; ``None``: silent, not timed.
    pending : dict, optional
        ``{kind: future}`` of :func:`submit_tunes`; the delivered kind's is waited for.
    feedback : ParamSet, optional
        A tuned feedback set (the run's ``improved-adrc``) the learning kind learns on instead
        of tuning its feedback part again (:func:`learning_feedback_kind`).

    Returns
    -------
    KindResult
        The accepted set, its simulation and linear analysis, and the reference row.
    """
    res = _kind_result(options.kind, loop, hysteresis, options, prog, pending, feedback)
    if res.error is not None:
        raise UnitFailed("rejected" if res.error_code == 3 else "error", res.error_code,
                         res.error, partial=res)
    if res.rejected:
        raise UnitFailed("rejected", 3, f"tuned {options.kind} not accepted: {res.rejected}",
                         partial=res)
    return res


def tune_baselines(loop: LoopSetup, hysteresis, options: RunOptions, *, prog=None,
                   pending=None, executor=None, known=None) -> tuple:
    """Stage 5: tune every baseline kind (``options.baselines``); their failures are results
    (:attr:`KindResult.error`, ``rejected``), never the end of the unit.

    ``pending``: futures of :func:`submit_tunes`; else with ``executor`` they are submitted
    here, all at once, else they run here one after the other.

    Parameters
    ----------
    loop : LoopSetup
        The unit's sampled loop (:func:`prepare_loop`): the plant, ``delay_frames``, the
        scenarios.
    hysteresis : object or None
        The hysteresis model put in front of the plant (:meth:`HysteresisResult.model`,
        normalised, input units), or ``None`` (a unit without a hysteresis log).
    options : RunOptions
        The run's options: ``baselines`` (the kinds) and every tuning option, as for
        :func:`tune_delivered`.
    prog : optional
        The unit's progress reporter (internal: :func:`compute_unit` makes it), which prints
        the step's start and end on stderr when enabled and records its wall time (s) in the
        summary's ``timings``; ``None``: silent, not timed.
    pending : dict, optional
        ``{kind: future}`` of :func:`submit_tunes`; a kind without one is tuned here.
    executor : concurrent.futures.Executor, optional
        Used only without ``pending``: the baselines are submitted to it.
    known : dict, optional
        ``{kind: KindResult}`` of baselines already tuned in this run (the feedback the
        delivered kind learned on), used as they are.

    Returns
    -------
    tuple of KindResult
        One per baseline kind, in the order of ``options.baselines``.
    """
    if pending is None and executor is not None:
        pending = submit_tunes(loop, hysteresis, options, executor, kinds=options.baselines,
                               progress=_silent(prog).enabled, unit=_silent(prog).unit)
    known = known or {}
    return tuple(known[k] if k in known else _kind_result(k, loop, hysteresis, options, prog, pending)
                 for k in options.baselines)
