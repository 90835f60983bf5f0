"""Stage 6 of a unit: the C files of the delivered set (:func:`export_firmware`).

The files are rendered from ``params.json`` read back as ``fsmtune export params.json`` reads it,
so they are byte for byte what the report's reproduce command writes.
"""
from __future__ import annotations

from pathlib import Path

from .options import RunOptions, UnitFailed
from .progress import _silent
from .results import FirmwareResult, KindResult, LoopSetup, _json_bytes

__all__ = ["export_firmware"]


def _ilc_trial_len(ps, scenarios, given=None) -> int | None:
    """A trial length for the firmware when the set says "the scenario's" (0): the trial the
    tuner would give it (:func:`fsmtune.tune.tuner.ilc_trial_for`: ``given``, else the least
    common multiple of the scenarios' trials); ``None`` when the set has its own or none fits."""
    from ..controllers.ilc import ilc_enabled
    from ..tune.tuner import ilc_trial_for

    if not ilc_enabled(ps) or float(ps.gains.get("ilc_trial_len", 0.0)) > 0:
        return None
    try:
        return ilc_trial_for(scenarios, given)
    except ValueError:
        return None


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

    from ..export.firmware import render_c_files
    from ..export.header import NonFiniteGain
    from ..export.params_io import export_failures, load_params_document

    src = _json_bytes(delivered.document)
    tl = _ilc_trial_len(delivered.params, loop.scenarios, options.ilc_trial_len)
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
