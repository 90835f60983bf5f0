"""``fsmtune run FRF.csv [--hysteresis-log LOG.csv] --out DIR``: the whole pipeline, with a report.

One unit: identify → hysteresis (with a log) → tune the delivered kind and the baselines → export
→ ``report.html``, everything in ``DIR`` (:func:`fsmtune.pipeline.run_unit`). Exit 0, or 2 (bad
input) / 3 (an acceptance test failed; ``DIR/report.html`` and ``DIR/summary.json`` say why).
``--workers N`` / ``--scheduler ADDRESS`` run its tunes in parallel.

Batch (a production line): several FRF logs, a folder, or a glob (quote it so the shell leaves
it alone: ``fsmtune run 'logs/*.csv' --out runs --workers 2``): :func:`fsmtune.batch.run_batch`.
Each unit runs in its own directory ``DIR/<stem>/``; ``DIR/summary.csv`` has one row per unit,
and a unit that fails is a row with its status and reason, never the end of the batch.
``--workers N`` runs the units in a local process pool, ``--scheduler ADDRESS`` on a Dask
distributed cluster (``pip install 'fsmtune[dask]'``; docs/batch.md). With ``--hysteresis-log``
a file applies to every unit; a directory holds one log per unit, named like the unit's FRF
(``<stem>.csv``). Exit status of a batch: 0 when every unit passed, else 3 when some unit failed
an acceptance test, else 2.

This module only parses the arguments, calls the library and prints.
"""
from __future__ import annotations

import contextlib
import os
import sys
from pathlib import Path

__all__ = ["add_arguments", "run", "options_from_args", "finish_unit", "check_run_outputs"]


def add_arguments(parser) -> None:
    from ..controllers.base import KINDS
    from ..validate import LIMITS
    from ._options import c_prefix, integer, number

    freq = number(lo=0.0, hi=LIMITS["freq_hz"][1], lo_open=True)

    parser.add_argument("frf", nargs="+", metavar="FRF.csv",
                        help="FRF log of the unit; several logs, a folder or a quoted glob run a batch")
    parser.add_argument("--hysteresis-log", default=None, metavar="LOG.csv",
                        help="time_s,input,output log of the hysteresis loop (a folder in batch "
                             "mode: <stem>.csv per unit)")
    parser.add_argument("--out", required=True, metavar="DIR", help="output directory")
    where = parser.add_mutually_exclusive_group()
    where.add_argument("--workers", type=integer(limit="workers"), default=1, metavar="N",
                       help="run the units of a batch (or the tunes of one unit) in a local "
                            "pool of N processes (default 1: one after the other)")
    where.add_argument("--scheduler", default=None, metavar="ADDRESS",
                       help="run them on the Dask distributed cluster of this scheduler, e.g. "
                            "tcp://host:8786 (needs pip install 'fsmtune[dask]')")
    parser.add_argument("--controller", default="improved-adrc-ilc", choices=sorted(KINDS),
                        metavar="KIND", help="delivered controller kind (default improved-adrc-ilc)")
    parser.add_argument("--baselines", default="improved-adrc,adrc,pid,integrator", metavar="K,K",
                        help="kinds tuned for comparison, comma-separated ('' for none)")
    parser.add_argument("--scenarios", default="paper-table1", metavar="NAME|FILE",
                        help="scenario set (paper-table1, paper-sim) or a TOML/JSON file")
    parser.add_argument("--ts", type=number(limit="ts_s"), default=1e-3, metavar="S", help="controller period (s)")
    parser.add_argument("--delay-frames", type=integer(limit="delay_frames"), default=None, metavar="N",
                        help="camera delay in periods (default: the whole frames of the "
                             "identified delay)")
    parser.add_argument("--u-max", type=number(lo=0.0, lo_open=True), default=None, metavar="U", help="actuator limit")
    parser.add_argument("--noise-rms", type=number(limit="noise_rms"), default=None, metavar="Y",
                        help="camera noise (rms, output units) instead of the scenarios'")
    parser.add_argument("--seed", type=integer(limit="seed"), default=0, metavar="N", help="tuner and noise seed")
    parser.add_argument("--max-sensitivity", type=number(lo=1.0, lo_open=True), default=2.0, metavar="MS",
                        help="sensitivity peak bound of the tuning (default 2.0)")
    parser.add_argument("--no-robust", action="store_true", help="skip the robustness variants")
    parser.add_argument("--budget", default="default", choices=("default", "fast"),
                        help="solver effort (default: the full tune). 'fast' is a test-size budget for "
                             "tiny scenario sets: on paper-table1 it is slower than default for the "
                             "ADRC kinds and worse for every kind (docs/tuning.md#budgets)")
    parser.add_argument("--hysteresis-model", default="bouc-wen", choices=("bouc-wen", "pi"),
                        help="hysteresis model in front of the plant (default bouc-wen)")
    parser.add_argument("--fmin", type=freq, default=None, metavar="HZ", help="fit band, lower end")
    parser.add_argument("--fmax", type=freq, default=None, metavar="HZ", help="fit band, upper end")
    parser.add_argument("--prefix", default="fsm", type=c_prefix, help="C file and identifier prefix (default fsm)")
    parser.add_argument("--ilc-trial-len", type=integer(lo=1, hi=LIMITS["ilc_trial_len"][1]), default=None, metavar="N",
                        help="the learning kind's trial in samples (default: the least common multiple "
                             "of the scenarios' periods, when at most 2000)")
    parser.add_argument("--json", action="store_true",
                        help="print the summary (a list of them in batch mode) to stdout")


def options_from_args(args):
    """:class:`~fsmtune.pipeline.RunOptions` from the parsed arguments (errors: exit 2)."""
    from ..pipeline import RunOptions

    # the numeric options were checked as they were parsed (their type= functions); a
    # library caller's Namespace is checked again here
    from .. import validate

    for name, v, kw in (("--ts", args.ts, dict(limit="ts_s")),
                        ("--max-sensitivity", args.max_sensitivity, dict(lo=1.0, lo_open=True)),
                        ("--u-max", args.u_max, dict(lo=0.0, lo_open=True)),
                        ("--noise-rms", args.noise_rms, dict(limit="noise_rms"))):
        if v is not None:
            lim = kw.pop("limit", None)
            if lim:
                kw["lo"], kw["hi"] = validate.LIMITS[lim]
            validate.number(v, key=name, **kw)
    for name, v, lim in (("--workers", args.workers, "workers"), ("--seed", args.seed, "seed"),
                         ("--delay-frames", args.delay_frames, "delay_frames")):
        if v is not None:
            validate.integer(v, key=name, lo=validate.LIMITS[lim][0], hi=validate.LIMITS[lim][1])
    base = tuple(k.strip() for k in args.baselines.split(",") if k.strip())
    # RunOptions rejects unknown kinds and a bad prefix as bad input (OptionError, exit 2)
    return RunOptions(kind=args.controller, baselines=base, scenarios=args.scenarios,
                      ts_s=args.ts, delay_frames=args.delay_frames, u_max=args.u_max,
                      noise_rms=args.noise_rms, seed=args.seed,
                      max_sensitivity=args.max_sensitivity, robust=not args.no_robust,
                      hysteresis_model=args.hysteresis_model, fmin_hz=args.fmin,
                      fmax_hz=args.fmax, prefix=args.prefix, budget=args.budget,
                      ilc_trial_len=args.ilc_trial_len)


def finish_unit(summary, doc=None, extra_lines=()) -> int:
    """Print a unit's summary (and ``extra_lines``) on stderr, ``doc`` as JSON on stdout, and
    turn a failed unit into the exit status it carries (2 bad input, 3 failed acceptance)."""
    from .._io import dumps_json
    from ..errors import FsmtuneError

    _print_unit(summary)
    for line in extra_lines:
        print(line, file=sys.stderr)
    if doc is not None:
        sys.stdout.write(dumps_json(doc))
    if summary["exit_code"]:
        exc = FsmtuneError(summary["reason"])
        exc.exit_code = summary["exit_code"]
        exc.json_printed = doc is not None  # the document already says why
        raise exc
    return 0


def check_run_outputs(out, files, batch: bool, hysteresis_log=None, scenarios=None) -> None:
    """Check the outputs of ``fsmtune run`` before anything is computed (exit 2 naming
    ``--out``): one unit's directory is replaced as a whole
    (:func:`fsmtune.pipeline.unit.check_unit_dir`); a batch's directory gets ``summary.csv``
    and one such directory per unit.

    Parameters
    ----------
    out : str or Path
        ``--out DIR``.
    files : list of Path
        The FRF logs (:func:`fsmtune.batch.expand_inputs`).
    batch : bool
        Whether this is a batch.
    hysteresis_log : str or Path, optional
        ``--hysteresis-log`` (a file, or in a batch a folder of ``<stem>.csv``).
    scenarios : str, optional
        ``--scenarios`` (a set name or a file).
    """
    from .._io import check_output_path
    from ..batch import hysteresis_log_for, unit_dirs
    from ..pipeline.unit import check_unit_dir

    if not batch:
        check_unit_dir(out, "--out", [*files, hysteresis_log, scenarios])
        return
    inputs = [*files, scenarios]
    if hysteresis_log is not None:
        inputs += [hysteresis_log_for(hysteresis_log, f) for f in files]
    check_output_path(out, "--out", directory=True)
    check_output_path(Path(out) / "summary.csv", "--out", inputs=inputs)
    for d in unit_dirs(files, out):
        check_unit_dir(d, "--out", inputs)


def _print_unit(s) -> None:
    if s["status"] != "ok":
        return
    p = s["plant"]
    print(f"fsmtune run: {s['unit']}: k = {p['k']:.4g}, wn = {p['wn_rad_s']:.5g} rad/s, "
          f"zeta = {p['zeta']:.3g}, delay = {p['delay_s'] * 1e6:.1f} us; {s['controller']}, "
          f"Ms = {s['ms']:.3g}", file=sys.stderr)
    for name, sc in s["scenarios"].items():
        r = "diverged" if sc["diverged"] else f"rmse {sc['rmse']:.4g}, max {sc['max_abs']:.4g}"
        print(f"  {name}: {r}", file=sys.stderr)
    for name, kinds in (s.get("outperformed_by") or {}).items():
        mine = s["scenarios"].get(name, {}).get("rmse")
        better = ", ".join(f"{k} {v:.4g}" for k, v in kinds.items())
        print(f"  note: on {name} a baseline beats the delivered set ({better} against {mine:.4g})",
              file=sys.stderr)
    print(f"  wrote {len(s['files'])} files into {s['out_dir']} (report.html) in "
          f"{s['wall_s']:.1f} s", file=sys.stderr)


@contextlib.contextmanager
def _executor(args, batch: bool):
    """Where the work runs: ``None`` (here), a local pool (a factory for a batch, so that a
    broken pool is replaced; a pool for one unit's tunes) or a Dask client's executor."""
    from ..batch import dask_executor, local_pool

    if args.scheduler:
        client, ex = dask_executor(args.scheduler)
        print(f"fsmtune run: Dask scheduler {args.scheduler}: "
              f"{len(client.nthreads())} worker(s), {sum(client.nthreads().values())} thread(s)",
              file=sys.stderr)
        try:
            yield ex
        finally:
            client.close()
    elif args.workers > 1:
        # the pool keeps every core busy: no OpenMP threads here either (docs/tuning.md)
        os.environ.setdefault("OMP_NUM_THREADS", "1")
        factory = local_pool(args.workers)
        if batch:
            yield factory
        else:
            with factory() as pool:
                yield pool
    else:
        yield None


def run(args) -> int:
    from .._io import dumps_json
    from ..batch import expand_inputs, run_batch, write_summary_csv
    from ..errors import InputError
    from ..pipeline import run_unit

    opts = options_from_args(args)
    files, batch = expand_inputs(args.frf)
    if args.hysteresis_log is not None and not Path(args.hysteresis_log).exists():
        raise InputError(args.hysteresis_log, "file not found")
    if not batch and args.hysteresis_log is not None and Path(args.hysteresis_log).is_dir():
        raise InputError(args.hysteresis_log, "a folder of logs needs a batch of FRF logs")
    check_run_outputs(args.out, files, batch, args.hysteresis_log, args.scenarios)
    out = Path(args.out)
    with _executor(args, batch) as ex:
        if not batch:
            s = run_unit(files[0], out, args.hysteresis_log, opts, progress=True, executor=ex)
            return finish_unit(s, s if args.json else None)
        summaries = run_batch(files, out, args.hysteresis_log, opts, ex)
    csv_path = write_summary_csv(out / "summary.csv", summaries)
    n_ok = sum(s["status"] == "ok" for s in summaries)
    print(f"fsmtune run: {n_ok}/{len(summaries)} unit(s) ok; wrote {csv_path}", file=sys.stderr)
    if args.json:
        sys.stdout.write(dumps_json({"schema": "fsmtune.batch/1", "units": summaries}))
    codes = {s["exit_code"] for s in summaries}
    return 0 if codes <= {0} else (3 if 3 in codes else 2)
