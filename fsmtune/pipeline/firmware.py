"""Stage 6 of a unit: the C files of the delivered set (:func:`export_firmware`).

The files are rendered from ``params.json`` read back as ``fsmtune export params.json`` reads it,
so they are byte for byte what the report's reproduce command writes.
"""
from __future__ import annotations

import math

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


def check_firmware(c_files: dict, delivered: KindResult, loop: LoopSetup, options: RunOptions,
                   hysteresis=None) -> dict:
    """The exported C in the unit's own sampled loop: compiled with the machine's C compiler,
    run against the unit's plant (the whole modal model, its delay, the camera frames, the
    scenarios' noise and seed, the hysteresis model) on every scenario, its RMSE beside the
    prediction of ``params.json`` (docs/cli.md#run).

    Parameters
    ----------
    c_files : dict
        The C files (name -> text) :func:`export_firmware` rendered.
    delivered : KindResult
        The delivered set; its simulation is the prediction.
    loop : LoopSetup
        The unit's sampled loop (plant and scenarios).
    options : RunOptions
        The run's options; read here: ``prefix``, ``seed``.
    hysteresis : optional
        The hysteresis model in front of the plant (as in the prediction).

    Returns
    -------
    dict
        ``{"compiler", "scenarios": {name: {"c_rmse", "predicted_rmse", "rel_diff"}},
        "max_rel_diff"}``, or ``{"skipped": why}`` without a C compiler.
    """
    import tempfile

    from ..export.cbuild import CController, build_shared, find_compiler, run_c_closed_loop
    from ..sim.loop import scenario_data
    from ..sim.simulate import _metrics

    cc = find_compiler()
    if cc is None:
        return {"skipped": "no C compiler (cc/gcc/clang) on this machine"}
    predicted = {s.name: s.rmse for s in delivered.sim.scenarios} if delivered.sim else {}
    out = {}
    with tempfile.TemporaryDirectory(prefix="fsmtune-fw-") as tmp:
        for name, text in c_files.items():
            (Path(tmp) / name).write_text(text)
        ctrl = CController(build_shared(tmp, options.prefix, cc=cc), options.prefix)
        for sc in loop.scenarios:
            sd = scenario_data(loop.plant, sc, options.seed)
            raw = run_c_closed_loop(loop.plant, ctrl, sd, hysteresis)
            c_rmse = _metrics(sc, raw.out, raw.diverged, sd.scale, 0, None).rmse
            pr = predicted.get(sc.name)
            rel = (c_rmse / pr - 1.0) if pr and math.isfinite(pr) and math.isfinite(c_rmse) else None
            out[sc.name] = {"c_rmse": c_rmse if math.isfinite(c_rmse) else None,
                            "predicted_rmse": pr, "rel_diff": rel}
    rels = [abs(v["rel_diff"]) for v in out.values() if v["rel_diff"] is not None]
    return {"compiler": Path(cc).name, "scenarios": out,
            "max_rel_diff": max(rels) if rels else None}


def export_firmware(delivered: KindResult, loop: LoopSetup, options: RunOptions, *,
                    prog=None, hysteresis=None) -> FirmwareResult:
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
    hysteresis : optional
        The hysteresis model of the loop, for the firmware check (:func:`check_firmware`).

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
    with _silent(prog).step("firmware", "check the C in the loop"):
        check = check_firmware(files, delivered, loop, options, hysteresis)
    return FirmwareResult(files, tl, check)
