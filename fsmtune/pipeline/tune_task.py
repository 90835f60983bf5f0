"""The task of one tune: what runs in this process or on a worker of an executor.

:func:`_tune_kind` tunes (or, with ``RunOptions.tune`` False, simulates) one controller kind
and returns a picklable ``_Outcome``; it, its arguments and its result travel to process-pool
and Dask workers, so everything here is a module-level function or a frozen dataclass.
:mod:`fsmtune.pipeline.tuning` submits the tasks and completes their outcomes. Internal.
"""
from __future__ import annotations

from dataclasses import dataclass, replace

from ..errors import AcceptanceError, InputError
from .options import PAPER_REFERENCE, RunOptions
from .progress import _Progress
from .results import LoopSetup

__all__: list = []


def _tune(plant, kind, scenarios, hyst, ts_s, delay_frames, opts: RunOptions, say, feedback=None,
          executor=None):
    """Tune one kind with the library tuner (:func:`fsmtune.tune.tuner.tune`; its tasks on
    ``executor`` when given); returns the :class:`~fsmtune.tune.tuner.TuneResult` whether
    accepted or not (the caller decides)."""
    from ..tune.tuner import tune

    budget = opts.budget if isinstance(opts.budget, str) else dict(opts.budget)
    return tune(plant, kind, scenarios, hyst, ts_s=ts_s, delay_frames=delay_frames,
                u_max=opts.u_max, seed=opts.seed, max_sensitivity=opts.max_sensitivity,
                robust=opts.robust, budget=budget, progress=say, on_reject="return",
                feedback=feedback, ilc_trial_len=opts.ilc_trial_len, executor=executor,
                **dict(opts.tune_kw))


def _untuned(kind, ts_s, delay_frames, opts):
    from ..controllers.base import ParamSet
    from ..controllers.presets import PRESETS, params_document

    if kind in PAPER_REFERENCE:
        p = PRESETS[PAPER_REFERENCE[kind]]
        ps = ParamSet(p.controller, ts_s, delay_frames, p.u_max, p.gains, p.options)
    else:
        ps = ParamSet(kind, ts_s, delay_frames)
    if opts.u_max is not None:
        ps = ParamSet(ps.controller, ps.ts_s, ps.delay_frames, opts.u_max, ps.gains, ps.options)
    return ps, params_document(ps)


def _tuning_message(kind, exc) -> str:
    text = exc.message if isinstance(exc, InputError) and exc.path is None else str(exc)
    return text if text.startswith(f"tuning {kind}") else f"tuning {kind}: {text}"


@dataclass(frozen=True)
class _Outcome:
    """What one tune sends back from wherever it ran — picklable, so no ``ParamSet``
    (``params`` holds its fields) and no loop analysis (``control.StateSpace``): the caller
    completes it (:func:`_complete`)."""

    kind: str
    role: str
    tuned: bool
    params: tuple | None = None
    document: dict | None = None
    sim: object = None
    rejected: str | None = None
    error: str | None = None
    error_code: int = 0
    payload: dict | None = None
    baseline_sim: object = None
    seconds: float = 0.0


def _ps_fields(ps) -> tuple:
    return (ps.controller, ps.ts_s, ps.delay_frames, ps.u_max, dict(ps.gains), dict(ps.options))


def _tune_or_simulate(kind, role, loop: LoopSetup, hysteresis, options, prog, feedback=None,
                      executor=None) -> _Outcome:
    """The expensive part of one kind; raises for the kind's own failures."""
    plant, D, scs = loop.plant, loop.delay_frames, loop.scenarios
    problem = loop.problem(kind)
    if problem is not None:
        raise InputError(None, problem)
    if not options.tune:
        from ..sim.simulate import simulate

        ps, doc = _untuned(kind, options.ts_s, D, options)
        return _Outcome(kind, role, False, _ps_fields(ps), doc,
                        simulate(plant, ps, scs, hysteresis, seed=options.seed))
    tr = _tune(plant, kind, scs, hysteresis, options.ts_s, D, options,
               lambda line: prog.say(f"  {kind}: {line}"), feedback, executor)
    rejected = None
    if not tr.accepted:
        from ..tune.acceptance import rejection_text

        rejected = rejection_text(plant, tr.params, scs, tr.reasons)
    return _Outcome(kind, role, True, _ps_fields(tr.params), tr.to_dict(), tr.predicted,
                    rejected=rejected, baseline_sim=tr.baseline)


def _tune_kind(kind, role, index, count, loop: LoopSetup, hysteresis, options: RunOptions,
               progress=False, unit="", feedback=None, executor=None) -> _Outcome:
    """Tune (or simulate) one kind: the task of one tune, in this process or on a worker; with
    ``executor`` (this process only: it is not sent anywhere) the tuner's own tasks run there.

    Its own failures (this input, the tuner giving up) are results; anything else raises."""
    prog = _Progress(progress, unit)
    name = f"tune {kind}"
    what = "tune" if options.tune else "simulate (untuned)"
    try:
        with prog.step(name, f"{what} {kind} ({index}/{count})"):
            out = _tune_or_simulate(kind, role, loop, hysteresis, options, prog, feedback, executor)
    except AcceptanceError as exc:  # the tuner found no set to judge at all
        out = _Outcome(kind, role, options.tune, error=_tuning_message(kind, exc), error_code=3,
                       payload=exc.payload)
    except InputError as exc:
        out = _Outcome(kind, role, options.tune, error=_tuning_message(kind, exc), error_code=2)
    return replace(out, seconds=prog.timings[name])
