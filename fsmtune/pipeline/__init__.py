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

The package's modules, by responsibility (everything public is re-exported here):

==========================================  =================================================
:mod:`~fsmtune.pipeline.options`            :class:`RunOptions`, constants, errors, inputs
:mod:`~fsmtune.pipeline.results`            the typed stage results, :class:`UnitOutput`
:mod:`~fsmtune.pipeline.identification`     stages 1–3 (plant, hysteresis, sampled loop)
:mod:`~fsmtune.pipeline.tuning`             stages 4–5 (the tunes, here or on an executor)
:mod:`~fsmtune.pipeline.tune_task`          the picklable task of one tune (internal)
:mod:`~fsmtune.pipeline.firmware`           stage 6 (the C files)
:mod:`~fsmtune.pipeline.reporting`          stage 7 and the summary's assembly
:mod:`~fsmtune.pipeline.commands`           the report's reproduce commands
:mod:`~fsmtune.pipeline.unit`               :func:`compute_unit`, :func:`write_unit_output`,
                                            :func:`run_unit`, :func:`summary_row`
:mod:`~fsmtune.pipeline.progress`           progress lines and step times (internal)
==========================================  =================================================
"""
from __future__ import annotations

from .commands import reproduce_commands  # noqa: F401 - public, not in __all__ (as before)
from .firmware import export_firmware
from .identification import identify_plant, identify_unit_hysteresis, prepare_loop, split_delay
from .options import (BASELINE_KINDS, DEFAULT_KIND, PAPER_REFERENCE, RUN_SCHEMA, OptionError,
                      RunOptions, UnitFailed, example_inputs, run_scenarios)
from .reporting import build_report
from .results import (FirmwareResult, HysteresisResult, KindResult, LoopSetup, PlantResult,
                      ReportResult, UnitOutput)
from .tuning import learning_feedback_kind, submit_tunes, tune_baselines, tune_delivered
from .unit import compute_unit, run_unit, summary_row, write_unit_output

__all__ = ["RunOptions", "OptionError", "UnitFailed", "run_unit", "compute_unit",
           "write_unit_output", "UnitOutput", "identify_plant", "identify_unit_hysteresis",
           "prepare_loop", "learning_feedback_kind", "submit_tunes", "tune_delivered", "tune_baselines", "export_firmware",
           "build_report", "PlantResult", "HysteresisResult", "LoopSetup", "KindResult",
           "FirmwareResult", "ReportResult", "run_scenarios", "example_inputs", "split_delay",
           "summary_row", "DEFAULT_KIND", "BASELINE_KINDS", "PAPER_REFERENCE", "RUN_SCHEMA"]
