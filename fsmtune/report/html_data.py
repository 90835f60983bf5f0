"""What a unit's report shows: :class:`ReportData` and :class:`ControllerRun`, and the
comparisons the page and the summary draw from them.

:data:`PAPER_TABLE1` (the paper's hardware results), :func:`outperformed_by` (the baselines
that beat the delivered set, for the banner and ``summary.json``) and ``scenario_freqs_hz``
(the frequencies the sensitivity plot and table mark). Re-exported by
:mod:`fsmtune.report.html`.
"""
from __future__ import annotations

from dataclasses import dataclass, field

__all__ = ["outperformed_by", "ControllerRun", "ReportData", "PAPER_TABLE1"]

#: The paper's Table 1 (hardware, µrad): kind -> {scenario: (rmse, max)} (docs/model.md#reference-results).
PAPER_TABLE1 = {
    "adrc": {"ccd-5hz": (0.75, 1.54), "ccd-10hz": (1.50, 2.24), "ccd-15hz": (2.45, 3.95),
             "ccd-20hz": (3.96, 6.03)},
    "improved-adrc": {"ccd-5hz": (0.57, 1.22), "ccd-10hz": (0.91, 1.75),
                      "ccd-15hz": (1.31, 2.41), "ccd-20hz": (1.73, 2.99)},
    "improved-adrc-ilc": {"ccd-5hz": (0.37, 0.91), "ccd-10hz": (0.60, 1.06),
                          "ccd-15hz": (0.84, 1.50), "ccd-20hz": (1.14, 1.93)},
}


@dataclass(frozen=True)
class ControllerRun:
    """One controller's results, as the report shows them.

    Attributes
    ----------
    label : str
        Row/legend label, e.g. ``"improved-adrc-ilc"`` or ``"paper gains (improved-adrc-ilc)"``.
    kind : str
        Controller kind.
    role : {"tuned", "baseline", "reference"}
        ``tuned``: the default kind the run delivers; ``baseline``: another kind tuned by the same
        tuner for comparison; ``reference``: a fixed set (the paper's gains), not tuned.
    params_doc : dict or None
        Its ``params.json`` document (``predicted``, ``robustness``, ``solver`` when tuned).
    sim : SimResult or None
        The simulation with time series (for the figures).
    loop : LoopAnalysis or None
        Linear analysis (``Ms``, margins, ``|S|``).
    error : str or None
        Why this controller has no result at all (bad option, tuner error, ...).
    rejected : str or None
        The result exists but failed its acceptance test: the reasons (shown beside it).
    file : str or None
        The parameter file written for it (name in the output directory).
    """

    label: str
    kind: str
    role: str = "tuned"
    params_doc: dict | None = None
    sim: object = None
    loop: object = None
    error: str | None = None
    rejected: str | None = None
    file: str | None = None


@dataclass(frozen=True)
class ReportData:
    """Everything a unit's report shows; every result field may be ``None``.

    Attributes
    ----------
    unit : str
        Name of the unit (the FRF log's stem).
    status : {"ok", "rejected", "error"}
        ``rejected``: a step failed its acceptance test (exit 3); ``error``: bad input (exit 2).
    reason : str or None
        Why, when not ``ok``.
    frf, fit : FRF and PlantFit, optional
    ts, hysteresis : TimeSeries and HysteresisFit, optional
    scenarios : tuple of Scenario
    runs : tuple of ControllerRun
        The delivered (``tuned``) set first, then baselines and references.
    max_sensitivity : float or None
        The tuner's ``Ms`` bound (drawn on the sensitivity plot).
    commands : tuple of str
        Shell commands that reproduce the run.
    files : tuple of str
        Files the run writes (names relative to the output directory).
    timings : dict
        Wall time of each step (s).
    inputs : dict
        ``{"frf": {"file", "sha256"}, "hysteresis_log": {...}}``.
    version : str
    figures : dict
        Name -> PNG bytes (from :func:`build_figures`).
    firmware_check : dict or None
        The exported C run in the unit's loop against the prediction
        (:func:`fsmtune.pipeline.firmware.check_firmware`).
    """

    unit: str
    status: str = "ok"
    reason: str | None = None
    frf: object = None
    fit: object = None
    ts: object = None
    hysteresis: object = None
    scenarios: tuple = ()
    runs: tuple = ()
    max_sensitivity: float | None = 2.0
    commands: tuple = ()
    files: tuple = ()
    timings: dict = field(default_factory=dict)
    inputs: dict = field(default_factory=dict)
    version: str = ""
    figures: dict = field(default_factory=dict)
    firmware_check: dict | None = None


def scenario_freqs_hz(scenarios) -> list:
    """The beam (ccd) or reference (tracking) frequencies of the scenarios, in Hz."""
    out = []
    for sc in scenarios:
        sines = sc.beam if sc.topology == "ccd" else sc.reference
        out += [float(s.freq_hz) for s in sines if s.freq_hz > 0]
    return sorted(set(out))


def outperformed_by(delivered_sim, baselines) -> dict:
    """``{scenario: {kind: rmse}}``: the baselines whose RMSE is lower than the delivered set's
    on a scenario (empty when the delivered set is at least as good everywhere).

    Parameters
    ----------
    delivered_sim : SimResult or None
        The delivered set's simulation.
    baselines : iterable of (str, SimResult or None)
        Each tuned baseline's kind and simulation (``None`` for one without a result).
    """
    out = {}
    if delivered_sim is None:
        return out
    mine = {s.name: s.rmse for s in delivered_sim.scenarios}
    for kind, sim in baselines:
        for s in (sim.scenarios if sim is not None else ()):
            if s.name in mine and not s.diverged and s.rmse < mine[s.name]:
                out.setdefault(s.name, {})[kind] = float(s.rmse)
    return out
