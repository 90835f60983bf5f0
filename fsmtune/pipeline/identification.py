"""Stages 1–3 of a unit: the plant fit, the hysteresis fit and the sampled loop.

:func:`identify_plant` (``plant.json``), :func:`identify_unit_hysteresis`
(``hysteresis.json``) and :func:`prepare_loop` (``plant-loop.json``, the scenarios at the
unit's camera delay, the kinds that cannot run on them), with :func:`split_delay`, the split
of an identified delay into whole camera frames and a remainder.
"""
from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

from ..errors import AcceptanceError, InputError
from .options import RunOptions, UnitFailed, _shown_reason, run_scenarios
from .progress import _silent
from .results import HysteresisResult, LoopSetup, PlantResult
from .tune_task import _untuned

__all__ = ["identify_plant", "identify_unit_hysteresis", "prepare_loop", "split_delay"]


def split_delay(plant, ts_s: float, tol_s: float = 0.0) -> tuple:
    """Split an identified plant delay into whole controller periods and a remainder.

    The FRF of a camera loop contains the camera's frame delay; the sampled loop models it as
    ``delay_frames`` (the controller knows it: the ILC lead, the delay-compensated observer).
    ``D = floor(tau/Ts)`` (with a relative tolerance of 1e-3 of a frame, so 0.9999 ms at 1 ms is
    one frame) and the plant keeps ``tau − D·Ts``. A remainder the measurement cannot tell from
    a whole number of frames — within ``tol_s`` of ``D·Ts`` or of ``(D+1)·Ts``, e.g. the
    half-width of the delay's 95 % interval — is taken as whole frames (no plant delay).

    Parameters
    ----------
    plant : PlantModel
    ts_s : float
        Controller period (s).
    tol_s : float
        Delay resolution (s), >= 0.

    Returns
    -------
    (PlantModel, int)
        The plant with the remainder delay, and ``D``.
    """
    tau = float(plant.delay_s)
    D = int(math.floor(tau / ts_s + 1e-3))
    rest = max(tau - D * ts_s, 0.0)
    if rest <= tol_s:
        rest = 0.0
    elif (D + 1) * ts_s - tau <= tol_s:
        D, rest = D + 1, 0.0
    return replace(plant, delay_s=rest), D


def identify_plant(frf_path, options: RunOptions, *, prog=None, shown=None) -> PlantResult:
    """Stage 1: read the FRF log and fit the plant (:func:`fsmtune.identify.files.identify_file`).

    Raises :class:`UnitFailed`: bad input (exit 2), or a fit that is not accepted (exit 3,
    ``partial`` the result, for the report's Bode plot).

    Parameters
    ----------
    frf_path : str or Path
        The unit's FRF log (docs/formats.md#frf-csv; a time-series log also works, as for
        ``fsmtune identify``).
    options : RunOptions
        The run's options; read here: ``fmin_hz``, ``fmax_hz`` (the fit band, Hz; ``None``:
        the whole log).
    prog : optional
        The unit's progress reporter (internal: :func:`compute_unit` makes it), which prints
        the step's start and end on stderr when enabled and records its wall time (s) in the
        summary's ``timings``; ``None``: silent, not timed.
    shown : dict, optional
        ``{path read: path shown}`` (str -> str): the inputs were read from copies (a batch
        worker), so messages name the client's originals instead.

    Returns
    -------
    PlantResult
        The accepted fit.
    """
    from .._io import source_info
    from ..identify.files import identify_file

    frf_path = Path(frf_path)
    with _silent(prog).step("identify", f"identify {frf_path.name}"):
        try:
            frf, fit = identify_file(frf_path, options.fmin_hz, options.fmax_hz)
        except InputError as exc:
            raise UnitFailed("error", 2, _shown_reason(exc, shown)) from None
        res = PlantResult(frf, fit, source_info(frf_path))
        if not fit.accepted:
            # the fit's own reasons: the rms bound is only one of them (an undetermined
            # damping of the dominant mode was reported as "rms 0.132 > 0.3")
            raise UnitFailed("rejected", 3,
                             f"{frf_path.name}: plant fit not accepted "
                             f"({'; '.join(fit.acceptance_issues)}); "
                             "narrow the band (--fmin/--fmax)", partial=res)
    return res


def identify_unit_hysteresis(log_path, options: RunOptions, *, prog=None,
                             shown=None) -> HysteresisResult:
    """Stage 2: read the ``time_s,input,output`` loop log and fit both hysteresis models
    (:func:`fsmtune.identify.hysteresis.identify_hysteresis`, docs/model.md#hysteresis).

    Raises :class:`UnitFailed`: bad input (exit 2) or a fit that failed its test (exit 3); the
    ``partial`` result holds what was read (and the rejected fit) for the report.

    Parameters
    ----------
    log_path : str or Path
        The unit's hysteresis loop log (docs/formats.md#time-series-csv).
    options : RunOptions
        The run's options; read here: ``hysteresis_model`` (``"bouc-wen"`` or ``"pi"``, the
        model the fit marks for the simulator; both are fitted).
    prog : optional
        The unit's progress reporter (internal: :func:`compute_unit` makes it), which prints
        the step's start and end on stderr when enabled and records its wall time (s) in the
        summary's ``timings``; ``None``: silent, not timed.
    shown : dict, optional
        ``{path read: path shown}`` (str -> str): the inputs were read from copies (a batch
        worker), so messages name the client's originals instead.

    Returns
    -------
    HysteresisResult
        The accepted fit.
    """
    from .._io import source_info
    from ..data.timeseries import read_timeseries
    from ..identify.hysteresis import HysteresisFit, identify_hysteresis

    name = Path(log_path).name
    ts = source = None
    with _silent(prog).step("hysteresis", f"hysteresis {name}"):
        try:
            ts = read_timeseries(log_path)
            source = source_info(log_path)
            fit = identify_hysteresis(ts, model=options.hysteresis_model)
        except InputError as exc:
            raise UnitFailed("error", 2, _shown_reason(exc, shown),
                             partial=HysteresisResult(ts, None, source, accepted=False)) from None
        except AcceptanceError as exc:
            fit = HysteresisFit.from_dict(exc.payload) if exc.payload else None
            raise UnitFailed("rejected", 3, f"{name}: {exc}",
                             partial=HysteresisResult(ts, fit, source, accepted=False)) from None
    return HysteresisResult(ts, fit, source)


def _kind_problem(kind: str, scenarios, delay_frames: int, options: RunOptions):
    """Why ``kind`` cannot run on ``scenarios`` (a learning kind needs a trial length), or
    ``None``: the check the tuner (``tune.tuner.ilc_trial_for``) or the simulator
    (``sim.simulate.check_trials``) makes, made here where the scenarios are read."""
    if options.tune:
        if kind != "improved-adrc-ilc":  # the tuner's learning kind
            return None
        from ..tune.tuner import ilc_trial_for

        try:
            ilc_trial_for(scenarios, options.ilc_trial_len)
        except ValueError as exc:
            return str(exc)
        return None
    from ..sim.simulate import check_trials

    ps, _ = _untuned(kind, options.ts_s, delay_frames, options)
    try:
        check_trials(ps, scenarios)
    except ValueError as exc:
        return str(exc)
    return None


def prepare_loop(plant: PlantResult, options: RunOptions, *, scenarios=None,
                 shown=None) -> LoopSetup:
    """Stage 3: the sampled loop of the unit — the scenarios (``scenarios``, as
    :func:`run_scenarios` gives them, or read here) at the unit's camera delay, and the plant
    the loop is tuned on (:func:`split_delay` of the fit, or the whole delay in the plant when
    ``options.delay_frames`` is given; docs/cli.md#run). Raises :class:`UnitFailed` for a bad
    scenario file.

    Parameters
    ----------
    plant : PlantResult
        The unit's plant fit (:func:`identify_plant`). Without ``options.delay_frames`` its
        delay (s) and the half-width of the delay's 95 % interval give the camera frames.
    options : RunOptions
        The run's options; read here: ``delay_frames`` (camera delay in controller periods;
        ``None``: from the identified delay), ``ts_s`` (controller period, s), ``kind`` and
        ``baselines`` (the kinds checked against the scenarios), and through them ``tune``,
        ``tune_kw`` and ``u_max``; ``scenarios``, ``noise_rms`` when ``scenarios`` is not
        given.
    scenarios : tuple of fsmtune.sim.scenarios.Scenario, optional
        The run's scenarios as :func:`run_scenarios` gives them (a batch reads them once);
        default: read here.
    shown : dict, optional
        ``{path read: path shown}`` (str -> str): the inputs were read from copies (a batch
        worker), so messages name the client's originals instead.

    Returns
    -------
    LoopSetup
        With ``problems``: the kinds that cannot run on these scenarios, and why.
    """
    if scenarios is None:
        try:
            scenarios = run_scenarios(options)
        except InputError as exc:
            raise UnitFailed("error", 2, _shown_reason(exc, shown)) from None
    fit = plant.fit
    if options.delay_frames is None:
        ci = fit.ci95.get("delay_s")
        tol = 0.0 if ci is None else max(0.5 * (ci[1] - ci[0]), 0.0)
        loop_plant, D = split_delay(fit.plant, options.ts_s, tol)
        note = (f"the identified plant with {D} whole frame(s) of {options.ts_s:g} s taken out "
                f"of its delay ({fit.plant.delay_s * 1e6:.2f} us): the controller models them as "
                "delay_frames")
    else:
        loop_plant, D = fit.plant, int(options.delay_frames)
        note = "the identified plant, whole delay kept in the plant"
    if getattr(plant, "frf", None) is not None:
        # the loop is checked on the measurement too (docs/model.md#robustness-on-the-data);
        # the frames the loop models as delay_frames come out of the data as out of the model
        loop_plant = loop_plant.with_measurement(plant.frf.w_rad_s, plant.frf.H,
                                                 fit.plant.delay_s - loop_plant.delay_s)
    scs = tuple(replace(sc, delay_frames=D) for sc in scenarios)
    problems = tuple((k, p) for k in (options.kind, *options.baselines)
                     if (p := _kind_problem(k, scs, D, options)) is not None)
    return LoopSetup(loop_plant, D, note, scs, fit.source, problems)
