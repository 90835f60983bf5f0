"""The typed results of the stages of one unit, and the record of what a unit got to.

Each stage of :mod:`fsmtune.pipeline` returns a frozen result that knows its summary block and
its files (name -> bytes): :class:`PlantResult`, :class:`HysteresisResult`, :class:`LoopSetup`,
:class:`KindResult`, :class:`FirmwareResult`, :class:`ReportResult`; :class:`UnitOutput` is
what :func:`fsmtune.pipeline.compute_unit` returns. ``_Stages`` (internal) collects the results
a unit got to.
"""
from __future__ import annotations

from dataclasses import dataclass, field

__all__ = ["PlantResult", "HysteresisResult", "LoopSetup", "KindResult", "FirmwareResult",
           "ReportResult", "UnitOutput"]


def _plant_doc(plant, note: str, source=None) -> dict:
    from .._io import header

    doc = {**header("fsmtune.plant/1"), "k": plant.k, "wn_rad_s": plant.wn_rad_s,
           "zeta": plant.zeta, "delay_s": plant.delay_s, "a0": plant.a0, "a1": plant.a1,
           "b": plant.b, "units": {"input": plant.input_unit, "output": plant.output_unit},
           "source": source, "note": note}
    if plant.is_modal:
        # the loop's plant is the whole modal model; without these a reload is mode 1 alone
        pd = plant.to_dict()
        doc["modes"], doc["feedthrough"] = pd["modes"], pd["feedthrough"]
    return doc


def _json_bytes(obj) -> bytes:
    from .._io import dumps_json

    return dumps_json(obj).encode()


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
        from ..report import ControllerRun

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
    check: dict | None = None  # check_firmware: the C in the unit's loop against the prediction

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
