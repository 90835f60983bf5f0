"""The run's options and constants, the errors that end a unit, and its inputs.

Owns :class:`RunOptions` (frozen, picklable: it travels to worker processes), the constants of a
run (:data:`RUN_SCHEMA`, :data:`DEFAULT_KIND`, :data:`BASELINE_KINDS`, :data:`PAPER_REFERENCE`),
:class:`OptionError` (a bad option), :class:`UnitFailed` (a stage ended the unit), and the
run's inputs: :func:`example_inputs` (the bundled logs) and :func:`run_scenarios`.
"""
from __future__ import annotations

import re
from dataclasses import asdict, dataclass
from pathlib import Path

from ..errors import InputError

__all__ = ["RunOptions", "OptionError", "UnitFailed", "example_inputs", "run_scenarios",
           "DEFAULT_KIND", "BASELINE_KINDS", "PAPER_REFERENCE", "RUN_SCHEMA"]


RUN_SCHEMA = "fsmtune.run/1"
DEFAULT_KIND = "improved-adrc-ilc"
#: the kinds tuned beside the delivered one, for the comparison (docs/controllers.md).
BASELINE_KINDS = ("improved-adrc", "adrc", "pid", "integrator")
#: fixed reference sets simulated beside the tuned ones: the paper's gains.
PAPER_REFERENCE = {"improved-adrc-ilc": "paper:improved-adrc-ilc",
                   "improved-adrc": "paper:improved-adrc"}
_C_IDENTIFIER = re.compile(r"[A-Za-z_][A-Za-z0-9_]{0,63}")  # the export's rule (docs/formats.md#prefix)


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
    ilc_trial_len : int or None
        The learning kind's trial (samples; ``--ilc-trial-len``); ``None``: the lcm of the
        scenarios' periods when at most 2000 samples (docs/tuning.md#ilc-stage).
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
    ilc_trial_len: int | None = None
    tune_kw: tuple = ()
    tune: bool = True
    figures: bool = True

    def __post_init__(self):
        from ..controllers.base import KINDS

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
    from ..data.frf import example_frf_path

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
    from ..sim.scenarios import get_scenarios

    return tuple(get_scenarios(options.scenarios, ts_s=options.ts_s, noise_rms=options.noise_rms))


class UnitFailed(Exception):
    """A stage ended the unit: bad input (``status`` ``"error"``, exit 2) or a failed acceptance
    test (``"rejected"``, exit 3). ``partial`` is what the stage got to (for the report), e.g.
    the rejected plant fit."""

    def __init__(self, status: str, exit_code: int, reason: str, partial=None):
        super().__init__(reason)
        self.status, self.exit_code, self.reason, self.partial = status, exit_code, reason, partial


def _shown_reason(exc: InputError, shown) -> str:
    """The message of ``exc`` with its file named as the caller knows it (``shown``: read path ->
    shown path; a batch worker reads copies of the client's files)."""
    if shown and exc.path in shown:
        return str(InputError(shown[exc.path], exc.message, exc.row, exc.column))
    return str(exc)
