"""The report's "Reproduce" block: the ``fsmtune run`` line and the same run step by step.

:func:`reproduce_commands` writes them from one table of option flags (``_FLAGS``), the flags
``fsmtune.cli.run`` parses back.
"""
from __future__ import annotations

import shlex
from pathlib import Path

from .options import RunOptions

__all__ = ["reproduce_commands"]


def _q(p) -> str:
    return shlex.quote(str(p))


#: How each option is written on a command line: :class:`RunOptions` field -> flag. The one
#: table the report's reproduce lines (the ``fsmtune run`` line and the step commands) are
#: written from; ``fsmtune.cli.run`` parses the same flags back.
_FLAGS = {"kind": "--controller", "baselines": "--baselines", "scenarios": "--scenarios",
          "ts_s": "--ts", "delay_frames": "--delay-frames", "u_max": "--u-max",
          "noise_rms": "--noise-rms", "seed": "--seed", "max_sensitivity": "--max-sensitivity",
          "hysteresis_model": "--hysteresis-model", "fmin_hz": "--fmin", "fmax_hz": "--fmax",
          "prefix": "--prefix", "robust": "--no-robust", "budget": "--budget",
          "ilc_trial_len": "--ilc-trial-len"}
_RUN_FIELDS = ("kind", "baselines", "scenarios", "ts_s", "delay_frames", "u_max", "noise_rms",
               "seed", "max_sensitivity", "hysteresis_model", "fmin_hz", "fmax_hz", "prefix",
               "robust", "budget", "ilc_trial_len")
_TUNE_FIELDS = ("kind", "scenarios", "ts_s", "delay_frames", "seed", "max_sensitivity",
                "budget", "robust", "u_max", "noise_rms", "ilc_trial_len")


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
                    f"{_q(out / 'params.json')}{hyst}"
                    + _option_args(opts, ("scenarios", "ts_s", "delay_frames", "noise_rms"),
                                   delay_frames=D)
                    + (f" --seed {opts.seed}" if opts.seed else ""))
    return cmds


def reproduce_commands(frf, log, out, opts: RunOptions, stages=None, run_line=None) -> tuple:
    """The report's "Reproduce" block: the ``fsmtune run`` line (``run_line``, default built
    from the options), a note of library options no flag carries, and — for a run that passed
    (``stages`` given) — the same run step by step.

    Parameters
    ----------
    frf : str or Path
        The unit's FRF log, as the commands name it (the client's path).
    log : str or Path or None
        The unit's hysteresis loop log, or ``None`` (a unit without one).
    out : str or Path
        The unit's directory (``--out``; the step commands write into it).
    opts : RunOptions
        The run's options; the ``fsmtune run`` line carries those that differ from the
        defaults, each step command those it reads (docs/cli.md#run).
    stages : optional
        The stage results of a unit that passed (internal:
        :func:`~fsmtune.pipeline.compute_unit` fills them); ``None``: only the ``fsmtune run``
        line.
    run_line : str, optional
        The ``fsmtune run`` line as the run was invoked (default built from the arguments).

    Returns
    -------
    tuple of str
        The block's lines.
    """
    lines = [run_line or _run_command(frf, log, out, opts)]
    if stages is None:
        return tuple(lines)
    if not isinstance(opts.budget, str) or opts.tune_kw or not opts.tune:
        lines.append(f"# library options not on the command line: budget={opts.to_dict()['budget']}"
                     f", tune_kw={dict(opts.tune_kw)}, tune={opts.tune}")
    return tuple(lines + ["", "# the same, step by step:"] + _step_commands(frf, log, Path(out),
                                                                           opts, stages))
