"""The whole pipeline for one unit: identify → hysteresis → tune → export → report.

:func:`run_unit` is the per-unit task of ``fsmtune run`` and ``fsmtune demo``: a plain,
module-level function of picklable arguments (paths, a frozen :class:`RunOptions`) that returns a
plain ``dict`` (the unit's summary). It is a short composition of named stages, each returning a
frozen result:

=====================================  ===========================================
:func:`identify_plant`                 :class:`PlantResult` (``plant.json``)
:func:`identify_unit_hysteresis`       :class:`HysteresisResult` (``hysteresis.json``)
:func:`prepare_loop`                   :class:`LoopSetup` (``plant-loop.json``, the scenarios)
:func:`tune_delivered`                 :class:`KindResult` (``params.json``)
:func:`tune_baselines`                 tuple of :class:`KindResult` (``params-<kind>.json``)
:func:`export_firmware`                :class:`FirmwareResult` (the C files)
:func:`build_report`                   :class:`ReportResult` (``report.html``, ``figures/``)
=====================================  ===========================================

:func:`compute_unit` runs them and returns a :class:`UnitOutput` (the summary and every file as
bytes) without writing anything; :func:`write_unit_output` writes it; :func:`run_unit` is the
two. A batch (:mod:`fsmtune.batch`) computes units on workers and writes on the client.

The tunes of one unit (the delivered kind and each baseline kind) are independent: with an
``executor`` (any ``concurrent.futures.Executor``: a process pool, a Dask client's executor)
they run in parallel, with the same results as one after the other.

Failure discipline (docs/cli.md): a unit whose input is bad (exit 2) or that fails an acceptance
test (exit 3: the plant fit, the hysteresis fit, the tuning of the delivered controller, or the
export refusing the delivered set) does not raise; its summary has ``status`` ``"error"`` or
``"rejected"``, ``exit_code`` and ``reason``, and for a rejected unit ``report.html`` says why.
Bad input is recognised where it is read (:class:`~fsmtune.errors.InputError`); any other
exception is a defect and propagates. All computation happens before the first file is written;
then every file is written atomically. A unit that fails writes only ``report.html``,
``summary.json`` and the report's figures (no plant, parameter or C file of a run that did not
pass).

Files of a successful unit (in ``out_dir``): ``plant.json`` (the fit), ``plant-loop.json`` (the
plant the loop was tuned on: the identified delay less the whole camera frames, which the
controller models as ``delay_frames``), ``hysteresis.json`` (with a log), ``params.json`` (the
delivered kind, by default ``improved-adrc-ilc``), ``params-<kind>.json`` (each baseline kind,
tuned by the same tuner), ``fsm_gains.h``, ``fsm_ctrl.h``, ``fsm_ctrl.c``, ``figures/*.png``,
``report.html`` and ``summary.json``.
"""
from __future__ import annotations

import math
import re
import shlex
import sys
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

from . import __version__
from .errors import AcceptanceError, InputError

__all__ = ["RunOptions", "OptionError", "UnitFailed", "run_unit", "compute_unit",
           "write_unit_output", "UnitOutput", "identify_plant", "identify_unit_hysteresis",
           "prepare_loop", "learning_feedback_kind", "submit_tunes", "tune_delivered", "tune_baselines", "export_firmware",
           "build_report", "PlantResult", "HysteresisResult", "LoopSetup", "KindResult",
           "FirmwareResult", "ReportResult", "run_scenarios", "example_inputs", "split_delay",
           "summary_row", "DEFAULT_KIND", "BASELINE_KINDS", "PAPER_REFERENCE", "RUN_SCHEMA"]

RUN_SCHEMA = "fsmtune.run/1"
DEFAULT_KIND = "improved-adrc-ilc"
#: the kinds tuned beside the delivered one, for the comparison (docs/controllers.md).
BASELINE_KINDS = ("improved-adrc", "adrc", "pid", "integrator")
#: fixed reference sets simulated beside the tuned ones: the paper's gains.
PAPER_REFERENCE = {"improved-adrc-ilc": "paper:improved-adrc-ilc",
                   "improved-adrc": "paper:improved-adrc"}
_C_IDENTIFIER = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")  # the export's rule (docs/formats.md#prefix)


class OptionError(InputError, ValueError):
    """A :class:`RunOptions` value that cannot be run: bad input for the CLI (exit 2), and a
    ``ValueError`` for a library caller."""

    def __init__(self, message: str):
        super().__init__(None, message)


@dataclass(frozen=True)
class RunOptions:
    """Options of :func:`run_unit` (frozen and picklable: it travels to worker processes).

    Parameters
    ----------
    kind : str
        The delivered controller kind (``params.json``, the C files). Default
        ``improved-adrc-ilc``.
    baselines : tuple of str
        Kinds tuned for comparison (``params-<kind>.json``); their failures are reported, not
        fatal.
    scenarios : str
        Scenario set name (``paper-table1``, ``paper-sim``) or path of a TOML/JSON file.
    ts_s : float
        Controller period (s).
    delay_frames : int or None
        Camera delay the controller is designed for, in periods. ``None`` (default): taken from
        the identified delay, ``floor(tau/Ts)`` whole frames, the remainder staying in the plant
        (:func:`split_delay`). An explicit value keeps the whole identified delay in the plant.
    u_max : float or None
        Actuator limit (input units); ``None``: none.
    noise_rms : float or None
        Override of the scenarios' camera noise (output units, rms).
    seed : int
        Seed of the tuner and of the simulations' noise.
    max_sensitivity : float
        ``Ms`` bound of every tuning run (default 2.0).
    robust : bool
        Check the robustness variants (docs/tuning.md) when tuning.
    hysteresis_model : {"bouc-wen", "pi"}
        The hysteresis model put in front of the plant.
    fmin_hz, fmax_hz : float or None
        Band of the plant fit (Hz).
    prefix : str
        Prefix of the C files and identifiers (a C identifier).
    budget : str or tuple of (str, value)
        Solver effort of every tuning run: ``"default"``, ``"fast"`` (quick looks), or the
        entries of a budget dict as pairs (``fsmtune.tune.tuner.BUDGETS``; reduced tunes for
        tests), a tuple so the options stay hashable.
    tune_kw : tuple of (str, value)
        Further keyword arguments of :func:`fsmtune.tune.tuner.tune` (e.g. ``rate_weight``).
    tune : bool
        ``False``: skip tuning and simulate the paper presets / the kinds' default gains instead
        (a quick look; then no parameter or C file is written). With tuning, the report's
        reference row is the tuner's baseline of the delivered kind (the paper's gains).
    figures : bool
        Draw the report's figures (matplotlib).

    Raises
    ------
    OptionError
        (an :class:`~fsmtune.errors.InputError` and a ``ValueError``) for an unknown kind or
        hysteresis model, or a prefix that is not a C identifier.
    """

    kind: str = DEFAULT_KIND
    baselines: tuple = BASELINE_KINDS
    scenarios: str = "paper-table1"
    ts_s: float = 1e-3
    delay_frames: int | None = None
    u_max: float | None = None
    noise_rms: float | None = None
    seed: int = 0
    max_sensitivity: float = 2.0
    robust: bool = True
    hysteresis_model: str = "bouc-wen"
    fmin_hz: float | None = None
    fmax_hz: float | None = None
    prefix: str = "fsm"
    budget: object = "default"
    tune_kw: tuple = ()
    tune: bool = True
    figures: bool = True

    def __post_init__(self):
        from .controllers.base import KINDS

        for k in (self.kind, *self.baselines):
            if k not in KINDS:
                raise OptionError(f"unknown controller kind {k!r}; valid: {', '.join(sorted(KINDS))}")
        if self.hysteresis_model not in ("bouc-wen", "pi"):
            raise OptionError(f"hysteresis_model must be 'bouc-wen' or 'pi', got {self.hysteresis_model!r}")
        if not _C_IDENTIFIER.fullmatch(str(self.prefix)):
            raise OptionError(f"prefix {self.prefix!r} is not a C identifier")
        object.__setattr__(self, "baselines", tuple(k for k in self.baselines if k != self.kind))
        object.__setattr__(self, "tune_kw", tuple((str(k), v) for k, v in dict(self.tune_kw).items()))
        if not isinstance(self.budget, str):
            object.__setattr__(self, "budget", tuple((str(k), v) for k, v in dict(self.budget).items()))

    def to_dict(self) -> dict:
        """The options as JSON-ready values (the ``options`` block of ``summary.json``)."""
        d = asdict(self)
        d["baselines"] = list(self.baselines)
        d["tune_kw"] = dict(self.tune_kw)
        d["budget"] = self.budget if isinstance(self.budget, str) else dict(self.budget)
        return d


def example_inputs() -> tuple[Path, Path]:
    """The bundled example logs: ``(paper-plant FRF, hysteresis loop log)``."""
    from .data.frf import example_frf_path

    frf = example_frf_path("paper")
    return frf, frf.parent / "hysteresis_loop.csv"


def run_scenarios(options: RunOptions) -> tuple:
    """The scenarios of a run (``options.scenarios`` at ``ts_s``, with ``noise_rms``); the
    delay is set per unit by :func:`prepare_loop`. Raises InputError for a bad scenario file
    (docs/formats.md#scenario-files).

    Parameters
    ----------
    options : RunOptions
        The run's options; read here: ``scenarios`` (a set name, docs/model.md#scenario-sets,
        or a scenario file), ``ts_s`` (controller period, s, applied to every scenario) and
        ``noise_rms`` (camera noise override, output units rms; ``None``: the scenarios').

    Returns
    -------
    tuple of fsmtune.sim.scenarios.Scenario
    """
    from .sim.scenarios import get_scenarios

    return tuple(get_scenarios(options.scenarios, ts_s=options.ts_s, noise_rms=options.noise_rms))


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


# ------------------------------------------------------------------------------ small helpers

class _Progress:
    """Progress lines on stderr (``fsmtune run: [unit] step… done in 1.2 s``) and step times."""

    def __init__(self, enabled=False, unit=""):
        self.enabled = bool(enabled)
        self.unit = unit
        self.timings = {}

    def say(self, msg):
        if self.enabled:
            print(f"fsmtune run: [{self.unit}] {msg}", file=sys.stderr, flush=True)

    def step(self, name, msg):
        return _Step(self, name, msg)


class _Step:
    def __init__(self, prog, name, msg):
        self.prog, self.name, self.msg = prog, name, msg

    def __enter__(self):
        self.t0 = time.perf_counter()
        self.prog.say(f"{self.msg} ...")
        return self

    def __exit__(self, et, ev, tb):
        dt = time.perf_counter() - self.t0
        self.prog.timings[self.name] = self.prog.timings.get(self.name, 0.0) + dt
        self.prog.say(f"{self.msg}: {'done' if et is None else 'failed'} in {dt:.1f} s")
        return False


def _silent(prog):
    return prog if prog is not None else _Progress()


class UnitFailed(Exception):
    """A stage ended the unit: bad input (``status`` ``"error"``, exit 2) or a failed acceptance
    test (``"rejected"``, exit 3). ``partial`` is what the stage got to (for the report), e.g.
    the rejected plant fit."""

    def __init__(self, status: str, exit_code: int, reason: str, partial=None):
        super().__init__(reason)
        self.status, self.exit_code, self.reason, self.partial = status, exit_code, reason, partial


def _q(p) -> str:
    return shlex.quote(str(p))


def _shown_reason(exc: InputError, shown) -> str:
    """The message of ``exc`` with its file named as the caller knows it (``shown``: read path ->
    shown path; a batch worker reads copies of the client's files)."""
    if shown and exc.path in shown:
        return str(InputError(shown[exc.path], exc.message, exc.row, exc.column))
    return str(exc)


def _plant_doc(plant, note: str, source=None) -> dict:
    from ._io import header

    return {**header("fsmtune.plant/1"), "k": plant.k, "wn_rad_s": plant.wn_rad_s,
            "zeta": plant.zeta, "delay_s": plant.delay_s, "a0": plant.a0, "a1": plant.a1,
            "b": plant.b, "units": {"input": plant.input_unit, "output": plant.output_unit},
            "source": source, "note": note}


def _scenario_summary(s) -> dict:
    d = {"rmse": s.rmse, "max_abs": s.max_abs, "diverged": s.diverged}
    if s.trial_rmse:
        d["trials"] = len(s.trial_rmse)
        d["last_trial_rmse"] = s.trial_rmse[-1]
    if s.ilc_convergence_norm is not None:
        d["ilc_convergence_norm"] = s.ilc_convergence_norm
    return d


def _json_bytes(obj) -> bytes:
    from ._io import dumps_json

    return dumps_json(obj).encode()


# ------------------------------------------------------------------------------ stage results

@dataclass(frozen=True)
class PlantResult:
    """Stage 1, :func:`identify_plant`: the FRF as read, its fit and the log's ``source``
    block (file name, sha256)."""

    frf: object
    fit: object
    source: dict

    def summary(self) -> dict:
        p = self.fit.plant
        return {"k": p.k, "wn_rad_s": p.wn_rad_s, "zeta": p.zeta, "delay_s": p.delay_s,
                "rms_log_error": self.fit.metrics.get("rms_log_error"),
                "accepted": self.fit.accepted}

    def files(self) -> dict:
        return {"plant.json": _json_bytes(self.fit.to_dict())}


@dataclass(frozen=True)
class HysteresisResult:
    """Stage 2, :func:`identify_unit_hysteresis`: the loop log, its fit and ``source``.
    ``accepted`` False: the fit failed (``fit`` is then the rejected one, or ``None``)."""

    ts: object
    fit: object
    source: dict
    accepted: bool = True

    def model(self):
        """The model object put in front of the plant in the simulations."""
        return self.fit.simulator()

    def summary(self) -> dict:
        f = self.fit
        return {"max_width_pct": f.max_width_pct, "bouc_wen_nrmse_pct": f.bw_nrmse_pct,
                "pi_nrmse_pct": f.pi_nrmse_pct, "model": f.simulator_model}

    def files(self) -> dict:
        return {"hysteresis.json": _json_bytes(self.fit.to_dict())}


@dataclass(frozen=True)
class LoopSetup:
    """Stage 3, :func:`prepare_loop`: the plant of the sampled loop (the identified one less the
    whole camera frames), ``delay_frames``, the scenarios at that delay, and the kinds that
    cannot run on these scenarios with why (``problems``: ``(kind, message)`` pairs)."""

    plant: object
    delay_frames: int
    note: str
    scenarios: tuple
    source: object = None
    problems: tuple = ()

    def problem(self, kind: str):
        return dict(self.problems).get(kind)

    def files(self) -> dict:
        return {"plant-loop.json": _json_bytes(_plant_doc(self.plant, self.note, self.source))}


@dataclass(frozen=True)
class KindResult:
    """Stages 4 and 5: one controller kind, tuned (or, with ``RunOptions.tune`` False, simulated
    with its preset/default gains).

    ``error`` (no result at all) with ``error_code`` 2 (the kind cannot run on this input) or 3
    (the tuner found no set to judge; ``payload`` its document); else ``params``, its
    ``document``, the nominal simulation ``sim`` and linear analysis ``loop``; ``rejected`` the
    acceptance test's reasons. ``reference`` is the report row of the delivered kind's baseline
    (the paper's gains); ``seconds`` the wall time of the tune.
    """

    kind: str
    role: str
    params: object = None
    document: dict | None = None
    sim: object = None
    loop: object = None
    rejected: str | None = None
    error: str | None = None
    error_code: int = 0
    payload: dict | None = None
    reference: object = None
    tuned: bool = True
    seconds: float = 0.0

    @property
    def file_name(self) -> str:
        return "params.json" if self.role == "tuned" else f"params-{self.kind}.json"

    @property
    def written(self) -> bool:
        """Whether the set is delivered as a file (tuned, with a result, accepted)."""
        return self.tuned and self.error is None and not self.rejected

    def runs(self) -> tuple:
        """The report's rows of this kind (:class:`fsmtune.report.ControllerRun`)."""
        from .report import ControllerRun

        if self.error is not None:
            if self.error_code == 3:
                return (ControllerRun(self.kind, self.kind, self.role, self.payload, error=self.error),)
            if self.role == "tuned":
                return ()
            return (ControllerRun(self.kind, self.kind, self.role, None, error=self.error),)
        label = self.kind if self.tuned else f"{self.kind} (untuned)"
        run = ControllerRun(label, self.kind, self.role, self.document, self.sim, self.loop,
                            rejected=self.rejected, file=self.file_name if self.written else None)
        return (run,) if self.reference is None else (run, self.reference)

    def baseline_summary(self) -> dict:
        """The ``baselines`` entry of the summary: RMSE per scenario, or the error."""
        if self.error is not None:
            return {"error": self.error}
        if self.rejected:
            return {"error": f"not accepted: {self.rejected}"}
        return {s.name: s.rmse for s in self.sim.scenarios}


@dataclass(frozen=True)
class FirmwareResult:
    """Stage 6, :func:`export_firmware`: the C files (name -> text) and the ILC trial length
    given to the export (``None``: the set's own)."""

    c_files: dict
    ilc_trial_len: int | None = None

    def files(self) -> dict:
        return {name: text.encode() for name, text in self.c_files.items()}


@dataclass(frozen=True)
class ReportResult:
    """Stage 7, :func:`build_report`: ``report.html`` and the figures it embeds (name -> PNG)."""

    html: str
    figures: dict = field(default_factory=dict)

    def files(self) -> dict:
        return {f"figures/{name}.png": png for name, png in self.figures.items()}


@dataclass(frozen=True)
class UnitOutput:
    """What :func:`compute_unit` returns: the summary and every file of the unit (path relative
    to the unit's directory, bytes, in the order they are written)."""

    summary: dict
    files: tuple


# ------------------------------------------------------------------------------ the stages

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
    from ._io import source_info
    from .identify.files import identify_file

    frf_path = Path(frf_path)
    with _silent(prog).step("identify", f"identify {frf_path.name}"):
        try:
            frf, fit = identify_file(frf_path, options.fmin_hz, options.fmax_hz)
        except InputError as exc:
            raise UnitFailed("error", 2, _shown_reason(exc, shown)) from None
        res = PlantResult(frf, fit, source_info(frf_path))
        if not fit.accepted:
            raise UnitFailed("rejected", 3,
                             f"{frf_path.name}: plant fit not accepted (rms log error "
                             f"{fit.metrics.get('rms_log_error', float('nan')):.3g} > "
                             f"{fit.max_rms_log_error:g}, status {fit.metrics.get('status')}); "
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
    from ._io import source_info
    from .data.timeseries import read_timeseries
    from .identify.hysteresis import HysteresisFit, identify_hysteresis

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
        from .tune.tuner import ilc_trial_for

        try:
            ilc_trial_for(scenarios, dict(options.tune_kw).get("ilc_trial_len"))
        except ValueError as exc:
            return str(exc)
        return None
    from .sim.simulate import check_trials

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
    scs = tuple(replace(sc, delay_frames=D) for sc in scenarios)
    problems = tuple((k, p) for k in (options.kind, *options.baselines)
                     if (p := _kind_problem(k, scs, D, options)) is not None)
    return LoopSetup(loop_plant, D, note, scs, fit.source, problems)


def _tune(plant, kind, scenarios, hyst, ts_s, delay_frames, opts: RunOptions, say, feedback=None):
    """Tune one kind with the library tuner (:func:`fsmtune.tune.tuner.tune`); returns the
    :class:`~fsmtune.tune.tuner.TuneResult` whether accepted or not (the caller decides)."""
    from .tune.tuner import tune

    budget = opts.budget if isinstance(opts.budget, str) else dict(opts.budget)
    return tune(plant, kind, scenarios, hyst, ts_s=ts_s, delay_frames=delay_frames,
                u_max=opts.u_max, seed=opts.seed, max_sensitivity=opts.max_sensitivity,
                robust=opts.robust, budget=budget, progress=say, on_reject="return",
                feedback=feedback, **dict(opts.tune_kw))


def _untuned(kind, ts_s, delay_frames, opts):
    from .controllers.base import ParamSet
    from .controllers.presets import PRESETS, params_document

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


def _tune_or_simulate(kind, role, loop: LoopSetup, hysteresis, options, prog, feedback=None) -> _Outcome:
    """The expensive part of one kind; raises for the kind's own failures."""
    plant, D, scs = loop.plant, loop.delay_frames, loop.scenarios
    problem = loop.problem(kind)
    if problem is not None:
        raise InputError(None, problem)
    if not options.tune:
        from .sim.simulate import simulate

        ps, doc = _untuned(kind, options.ts_s, D, options)
        return _Outcome(kind, role, False, _ps_fields(ps), doc,
                        simulate(plant, ps, scs, hysteresis, seed=options.seed))
    tr = _tune(plant, kind, scs, hysteresis, options.ts_s, D, options,
               lambda line: prog.say(f"  {kind}: {line}"), feedback)
    return _Outcome(kind, role, True, _ps_fields(tr.params), tr.to_dict(), tr.predicted,
                    rejected=None if tr.accepted else "; ".join(tr.reasons),
                    baseline_sim=tr.baseline)


def _reference_run(kind, loop: LoopSetup, options, baseline_sim):
    """The report's row of the tuner's baseline of ``kind`` (the paper's gains or the law's
    defaults), with its linear analysis when it has one on these scenarios."""
    from .report import ControllerRun
    from .sim.analysis import analyse_loop
    from .sim.simulate import check_trials
    from .tune.tuner import baseline_params

    bps = baseline_params(kind, loop.plant, options.ts_s, loop.delay_frames,
                          math.inf if options.u_max is None else options.u_max)
    try:
        check_trials(bps, loop.scenarios)  # a learning set needs a trial on every scenario
        bloop = analyse_loop(loop.plant, bps, loop.scenarios)
    except ValueError:
        bloop = None
    label = f"paper gains ({kind})" if kind in PAPER_REFERENCE else f"untuned defaults ({kind})"
    return ControllerRun(label, kind, "reference", None, baseline_sim, bloop)


def _tune_kind(kind, role, index, count, loop: LoopSetup, hysteresis, options: RunOptions,
               progress=False, unit="", feedback=None) -> _Outcome:
    """Tune (or simulate) one kind: the task of one tune, in this process or on a worker.

    Its own failures (this input, the tuner giving up) are results; anything else raises."""
    prog = _Progress(progress, unit)
    name = f"tune {kind}"
    what = "tune" if options.tune else "simulate (untuned)"
    try:
        with prog.step(name, f"{what} {kind} ({index}/{count})"):
            out = _tune_or_simulate(kind, role, loop, hysteresis, options, prog, feedback)
    except AcceptanceError as exc:  # the tuner found no set to judge at all
        out = _Outcome(kind, role, options.tune, error=_tuning_message(kind, exc), error_code=3,
                       payload=exc.payload)
    except InputError as exc:
        out = _Outcome(kind, role, options.tune, error=_tuning_message(kind, exc), error_code=2)
    return replace(out, seconds=prog.timings[name])


def _complete(out: _Outcome, loop: LoopSetup, options: RunOptions) -> KindResult:
    """The :class:`KindResult` of a tune's outcome: its ParamSet, the linear analysis and, for
    the delivered kind, the reference row (the same here whichever worker tuned it)."""
    from .controllers.base import ParamSet
    from .sim.analysis import analyse_loop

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
    from .tune.space import FEEDBACK_KIND

    fb = FEEDBACK_KIND.get(options.kind)
    return fb if options.tune and fb in options.baselines else None


def submit_tunes(loop: LoopSetup, hysteresis, options: RunOptions, executor, *, progress=False,
                 unit="", kinds=None, feedback=None) -> dict:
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
                                    feedback if kind == options.kind else None)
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


def _ilc_trial_len(ps, scenarios) -> int | None:
    """A trial length for the firmware when the set says "the scenario's" (0): the least common
    multiple of the scenarios' trials (a whole number of every scenario's periods)."""
    from .controllers.ilc import ilc_enabled

    if not ilc_enabled(ps) or float(ps.gains.get("ilc_trial_len", 0.0)) > 0:
        return None
    n = 1
    for sc in scenarios:
        if sc.trial_len > 0:
            n = math.lcm(n, int(sc.trial_len))
    return n


def export_firmware(delivered: KindResult, loop: LoopSetup, options: RunOptions, *,
                    prog=None) -> FirmwareResult:
    """Stage 6: the C files of the delivered set, rendered from ``params.json`` read back as
    ``fsmtune export params.json`` reads it (so they are byte for byte what the reproduce
    command writes; docs/formats.md#firmware-c). Raises :class:`UnitFailed` (exit 3) when the
    export refuses the set.

    Parameters
    ----------
    delivered : KindResult
        The accepted delivered set (:func:`tune_delivered`); its ``document`` is the
        ``params.json`` exported.
    loop : LoopSetup
        The unit's sampled loop (:func:`prepare_loop`). When the delivered set leaves the ILC
        trial length to the scenario, the firmware's is the least common multiple of its
        scenarios' trials (samples).
    options : RunOptions
        The run's options; read here: ``prefix`` (of the C files and identifiers,
        docs/formats.md#prefix).
    prog : optional
        The unit's progress reporter (internal: :func:`compute_unit` makes it), which prints
        the step's start and end on stderr when enabled and records its wall time (s) in the
        summary's ``timings``; ``None``: silent, not timed.

    Returns
    -------
    FirmwareResult
    """
    import hashlib
    import json
    import tempfile

    from .export.firmware import render_c_files
    from .export.header import NonFiniteGain
    from .export.params_io import export_failures, load_params_document

    src = _json_bytes(delivered.document)
    tl = _ilc_trial_len(delivered.params, loop.scenarios)
    with _silent(prog).step("export", "export C"):
        bad = export_failures(json.loads(src))
        if bad:
            raise UnitFailed("rejected", 3, "export: params.json: refusing to export: "
                             + "; ".join(bad[:3]) + (f" (and {len(bad) - 3} more)" if len(bad) > 3 else ""))
        with tempfile.TemporaryDirectory(prefix="fsmtune-export-") as tmp:
            (Path(tmp) / "params.json").write_bytes(src)
            exp_ps, _doc, _p = load_params_document(Path(tmp) / "params.json")
        try:
            files, _layout = render_c_files(exp_ps, options.prefix, ilc_trial_len=tl,
                                            source_name="params.json",
                                            source_sha256=hashlib.sha256(src).hexdigest())
        except NonFiniteGain as exc:
            raise UnitFailed("rejected", 3, f"export: params.json: refusing to export: {exc}") from None
    return FirmwareResult(files, tl)


# ------------------------------------------------------------------------------ commands

#: How each option is written on a command line: :class:`RunOptions` field -> flag. The one
#: table the report's reproduce lines (the ``fsmtune run`` line and the step commands) are
#: written from; ``fsmtune.cli.run`` parses the same flags back.
_FLAGS = {"kind": "--controller", "baselines": "--baselines", "scenarios": "--scenarios",
          "ts_s": "--ts", "delay_frames": "--delay-frames", "u_max": "--u-max",
          "noise_rms": "--noise-rms", "seed": "--seed", "max_sensitivity": "--max-sensitivity",
          "hysteresis_model": "--hysteresis-model", "fmin_hz": "--fmin", "fmax_hz": "--fmax",
          "prefix": "--prefix", "robust": "--no-robust", "budget": "--budget"}
_RUN_FIELDS = ("kind", "baselines", "scenarios", "ts_s", "delay_frames", "u_max", "noise_rms",
               "seed", "max_sensitivity", "hysteresis_model", "fmin_hz", "fmax_hz", "prefix",
               "robust", "budget")
_TUNE_FIELDS = ("kind", "scenarios", "ts_s", "delay_frames", "seed", "max_sensitivity",
                "budget", "robust", "u_max", "noise_rms")


def _option_args(opts: RunOptions, fields, *, changed_only=False, **values) -> str:
    """`` --flag value`` for each of ``fields`` (in that order) of ``opts`` (``values``
    override them): every one that is set, or with ``changed_only`` those that differ from
    the defaults. ``robust`` False is ``--no-robust``; a budget dict has no flag."""
    d = RunOptions()
    out = ""
    for name in fields:
        v = values.get(name, getattr(opts, name))
        dv = getattr(d, name)
        if name == "robust":
            out += "" if v else " --no-robust"
            continue
        if name == "baselines":
            v, dv = ",".join(v), ",".join(dv)
        if v is None or (name == "budget" and not isinstance(v, str)) or (changed_only and v == dv):
            continue
        out += f" {_FLAGS[name]} {_q(f'{v:g}' if isinstance(v, float) else v)}"
    return out


def _run_command(frf_path, hysteresis_log, out, opts: RunOptions) -> str:
    """The ``fsmtune run`` command line of these arguments (non-default options only)."""
    cmd = f"fsmtune run {_q(frf_path)}"
    if hysteresis_log:
        cmd += f" --hysteresis-log {_q(hysteresis_log)}"
    return cmd + f" --out {_q(out)}" + _option_args(opts, _RUN_FIELDS, changed_only=True)


def _step_commands(frf, log, out: Path, opts, stages) -> list:
    """The commands that redo a successful run one step at a time."""
    cmds = [f"fsmtune identify {_q(frf)}{_option_args(opts, ('fmin_hz', 'fmax_hz'))} "
            f"--out {_q(out / 'plant.json')}"]
    if log is not None:
        cmds.append(f"fsmtune hysteresis {_q(log)} --model {opts.hysteresis_model} "
                    f"--out {_q(out / 'hysteresis.json')}")
    hyst = f" --hysteresis {_q(out / 'hysteresis.json')}" if log is not None else ""
    D = stages.loop.delay_frames
    for k in (stages.delivered, *stages.baselines):
        if k.written:
            cmds.append(f"fsmtune tune --plant {_q(out / 'plant-loop.json')}{hyst}"
                        + _option_args(opts, _TUNE_FIELDS, kind=k.kind, delay_frames=D)
                        + f" --out {_q(out / k.file_name)}")
    if stages.firmware is not None:
        tl = stages.firmware.ilc_trial_len
        cmds.append(f"fsmtune export {_q(out / 'params.json')} --c-dir {_q(out)}"
                    + _option_args(opts, ("prefix",)) + (f" --ilc-trial-len {tl}" if tl else ""))
        cmds.append(f"fsmtune simulate --plant {_q(out / 'plant-loop.json')} --params "
                    f"{_q(out / 'params.json')}{hyst}" + _option_args(opts, ("scenarios",))
                    + (f" --seed {opts.seed}" if opts.seed else ""))
    return cmds


def reproduce_commands(frf, log, out, opts: RunOptions, stages=None, run_line=None) -> tuple:
    """The report's "Reproduce" block: the ``fsmtune run`` line (``run_line``, default built
    from the options), a note of library options no flag carries, and — for a run that passed
    (``stages`` given) — the same run step by step."""
    lines = [run_line or _run_command(frf, log, out, opts)]
    if stages is None:
        return tuple(lines)
    if not isinstance(opts.budget, str) or opts.tune_kw or not opts.tune:
        lines.append(f"# library options not on the command line: budget={opts.to_dict()['budget']}"
                     f", tune_kw={dict(opts.tune_kw)}, tune={opts.tune}")
    return tuple(lines + ["", "# the same, step by step:"] + _step_commands(frf, log, Path(out),
                                                                           opts, stages))


# ------------------------------------------------------------------------------ report

@dataclass
class _Stages:
    """The results a unit got to (internal; the composition fills it)."""

    plant: PlantResult | None = None
    hysteresis: HysteresisResult | None = None
    loop: LoopSetup | None = None
    delivered: KindResult | None = None
    baselines: tuple = ()
    firmware: FirmwareResult | None = None

    def add(self, partial) -> None:
        for name, typ in (("plant", PlantResult), ("hysteresis", HysteresisResult),
                          ("loop", LoopSetup), ("delivered", KindResult),
                          ("firmware", FirmwareResult)):
            if isinstance(partial, typ):
                setattr(self, name, partial)

    def runs(self) -> tuple:
        out = self.delivered.runs() if self.delivered is not None else ()
        for b in self.baselines:
            out += b.runs()
        return out

    def inputs(self) -> dict:
        d = {}
        if self.plant is not None:
            d["frf"] = self.plant.source
        if self.hysteresis is not None and self.hysteresis.source is not None:
            d["hysteresis_log"] = self.hysteresis.source
        return d


def build_report(unit: str, stages: _Stages, options: RunOptions, *, status="ok", reason=None,
                 commands=(), files=(), prog=None, started=None) -> ReportResult:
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
    started : float, optional
        ``time.perf_counter()`` (s) at the start of the unit; the page's ``total`` time runs
        from it until the figures are drawn. ``None``: no total.

    Returns
    -------
    ReportResult
        ``report.html`` and its figures (name -> PNG bytes).
    """
    from .report import ReportData, build_figures, render_report

    h = stages.hysteresis
    data = ReportData(unit=unit, status=status, reason=reason,
                      frf=stages.plant.frf if stages.plant else None,
                      fit=stages.plant.fit if stages.plant else None,
                      ts=h.ts if h else None, hysteresis=h.fit if h else None,
                      scenarios=stages.loop.scenarios if stages.loop else (),
                      runs=stages.runs(), max_sensitivity=options.max_sensitivity,
                      commands=tuple(commands), timings={}, inputs=stages.inputs(),
                      version=__version__)
    prog = _silent(prog)
    figs = {}
    if options.figures:
        with prog.step("report", "draw the report's figures"):
            figs = build_figures(data)
    names = sorted([*files, *(f"figures/{n}.png" for n in figs)]) + ["report.html", "summary.json"]
    if started is not None:
        prog.timings["total"] = time.perf_counter() - started
    data = replace(data, figures=figs, files=tuple(names),
                   timings={k: round(v, 2) for k, v in prog.timings.items()})
    return ReportResult(render_report(data), figs)


# ------------------------------------------------------------------------------ the task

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
         "baselines": {b.kind: b.baseline_summary() for b in stages.baselines},
         "outperformed_by": _outperformed(stages), "files": [],
         "options": opts.to_dict()}
    if stages.loop is not None:
        s["delay_frames"] = stages.loop.delay_frames
        s["plant_loop_delay_s"] = stages.loop.plant.delay_s
    return s


def _outperformed(stages: _Stages) -> dict:
    """``{scenario: {kind: rmse}}`` of the tuned baselines that beat the delivered set."""
    from .report.html import outperformed_by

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


def _run_stages(frf, log, opts, stages: _Stages, prog, executor, scenarios, shown) -> None:
    """Stages 1–6 into ``stages``; raises UnitFailed (its partial result added first)."""
    pending = {}
    try:
        stages.plant = identify_plant(frf, opts, prog=prog, shown=shown)
        if log is not None:
            stages.hysteresis = identify_unit_hysteresis(log, opts, prog=prog, shown=shown)
        stages.loop = prepare_loop(stages.plant, opts, scenarios=scenarios, shown=shown)
        hyst = stages.hysteresis.model() if stages.hysteresis else None
        fb_kind = learning_feedback_kind(opts)
        others = [k for k in opts.baselines if k != fb_kind]
        # with a feedback to learn on: that tune and one other first, the learning as soon as
        # the feedback is there (ahead of the rest in the executor's queue), then the others
        first = [fb_kind, *others[:1]] if fb_kind else [opts.kind, *others]
        later = others[1:] if fb_kind else []
        kw = dict(progress=prog.enabled, unit=prog.unit)
        if executor is not None:
            pending = submit_tunes(stages.loop, hyst, opts, executor, kinds=first, **kw)
        known, feedback = {}, None
        if fb_kind:
            known[fb_kind] = fb = _kind_result(fb_kind, stages.loop, hyst, opts, prog, pending)
            feedback = fb.params if fb.error is None else None
            if executor is not None:
                pending.update(submit_tunes(stages.loop, hyst, opts, executor,
                                            kinds=[opts.kind, *later], feedback=feedback, **kw))
        stages.delivered = tune_delivered(stages.loop, hyst, opts, prog=prog, pending=pending,
                                          feedback=feedback)
        stages.baselines = tune_baselines(stages.loop, hyst, opts, prog=prog, pending=pending,
                                          known=known)
        if opts.tune:
            stages.firmware = export_firmware(stages.delivered, stages.loop, opts, prog=prog)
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
    from ._io import dumps_json

    t_start = time.perf_counter()
    opts = options or RunOptions()
    shown = {str(k): str(v) for k, v in (shown or {}).items()}
    frf_path = Path(frf_path)
    frf_s = shown.get(str(frf_path), str(frf_path))
    log_s = None if hysteresis_log is None else shown.get(str(hysteresis_log), str(hysteresis_log))
    prog = _Progress(progress, frf_path.stem)
    stages, failure = _Stages(), None
    try:
        _run_stages(frf_path, hysteresis_log, opts, stages, prog, executor, scenarios, shown)
    except UnitFailed as exc:
        failure = exc
        prog.say(f"{exc.status}: {exc.reason}")
    summary = _summary(frf_path.stem, frf_s, log_s, str(out_dir), opts, stages, failure)
    writes = _deliverables(stages, failure)
    commands = reproduce_commands(frf_s, log_s, out_dir, opts, None if failure else stages,
                                  commands_prefix)
    report = build_report(frf_path.stem, stages, opts, status=summary["status"],
                          reason=summary["reason"], commands=commands, files=tuple(writes),
                          prog=prog, started=t_start)
    writes.update(report.files())
    summary["files"] = sorted(writes) + ["report.html", "summary.json"]
    summary["timings"] = {k: round(v, 3) for k, v in prog.timings.items()}
    summary["wall_s"] = round(time.perf_counter() - t_start, 3)
    files = (*writes.items(), ("report.html", report.html.encode("utf-8")),
             ("summary.json", dumps_json(summary).encode("utf-8")))
    return UnitOutput(summary, files)


def write_unit_output(out_dir, output: UnitOutput) -> Path:
    """Write a unit's files into ``out_dir`` (created), each atomically, ``summary.json`` last.
    Paths must be relative and stay inside ``out_dir`` (docs/formats.md#conventions).

    Parameters
    ----------
    out_dir : str or Path
        The unit's directory (created with its parents).
    output : UnitOutput
        What :func:`compute_unit` (or :func:`fsmtune.batch.run_job` on a worker) returned:
        ``(relative path, bytes)`` pairs, written in their order.

    Returns
    -------
    Path
        ``out_dir``.

    Raises
    ------
    ValueError
        For a file path that is absolute, empty or leaves ``out_dir`` (``..``); the files
        before it are written.
    """
    from ._io import atomic_write_bytes

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    for name, blob in output.files:
        rel = Path(name)
        if rel.is_absolute() or ".." in rel.parts or not rel.parts:
            raise ValueError(f"unit file {name!r} is not a path inside the unit's directory")
        atomic_write_bytes(out / rel, blob)
    return out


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
