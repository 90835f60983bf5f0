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
import sys
from pathlib import Path

__all__ = ["add_arguments", "run", "options_from_args", "finish_unit"]


def add_arguments(parser) -> None:
    from ..controllers.base import KINDS

    parser.add_argument("frf", nargs="+", metavar="FRF.csv",
                        help="FRF log of the unit; several logs, a folder or a quoted glob run a batch")
    parser.add_argument("--hysteresis-log", default=None, metavar="LOG.csv",
                        help="time_s,input,output log of the hysteresis loop (a folder in batch "
                             "mode: <stem>.csv per unit)")
    parser.add_argument("--out", required=True, metavar="DIR", help="output directory")
    where = parser.add_mutually_exclusive_group()
    where.add_argument("--workers", type=int, default=1, metavar="N",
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
    parser.add_argument("--ts", type=float, default=1e-3, metavar="S", help="controller period (s)")
    parser.add_argument("--delay-frames", type=int, default=None, metavar="N",
                        help="camera delay in periods (default: the whole frames of the "
                             "identified delay)")
    parser.add_argument("--u-max", type=float, default=None, metavar="U", help="actuator limit")
    parser.add_argument("--noise-rms", type=float, default=None, metavar="Y",
                        help="camera noise (rms, output units) instead of the scenarios'")
    parser.add_argument("--seed", type=int, default=0, metavar="N", help="tuner and noise seed")
    parser.add_argument("--max-sensitivity", type=float, default=2.0, metavar="MS",
                        help="sensitivity peak bound of the tuning (default 2.0)")
    parser.add_argument("--no-robust", action="store_true", help="skip the robustness variants")
    parser.add_argument("--budget", default="default", choices=("default", "fast"),
                        help="tuner effort (default: default; fast for a quick look)")
    parser.add_argument("--hysteresis-model", default="bouc-wen", choices=("bouc-wen", "pi"),
                        help="hysteresis model in front of the plant (default bouc-wen)")
    parser.add_argument("--fmin", type=float, default=None, metavar="HZ", help="fit band, lower end")
    parser.add_argument("--fmax", type=float, default=None, metavar="HZ", help="fit band, upper end")
    parser.add_argument("--prefix", default="fsm", help="C file and identifier prefix (default fsm)")
    parser.add_argument("--ilc-trial-len", type=int, default=None, metavar="N",
                        help="the learning kind's trial in samples (default: the least common multiple "
                             "of the scenarios' periods, when at most 2000)")
    parser.add_argument("--json", action="store_true",
                        help="print the summary (a list of them in batch mode) to stdout")


def options_from_args(args):
    """:class:`~fsmtune.pipeline.RunOptions` from the parsed arguments (errors: exit 2)."""
    from ..errors import InputError
    from ..pipeline import RunOptions

    for name, v, ok in (("--ts", args.ts, args.ts > 0), ("--workers", args.workers, args.workers >= 1),
                        ("--max-sensitivity", args.max_sensitivity, args.max_sensitivity > 1),
                        ("--delay-frames", args.delay_frames,
                         args.delay_frames is None or args.delay_frames >= 0),
                        ("--u-max", args.u_max, args.u_max is None or args.u_max > 0),
                        ("--noise-rms", args.noise_rms, args.noise_rms is None or args.noise_rms >= 0)):
        if not ok:
            raise InputError(None, f"{name} {v} is out of range")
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
        raise exc
    return 0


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
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise InputError(out, "--out must be a directory")
    if args.hysteresis_log is not None and not Path(args.hysteresis_log).exists():
        raise InputError(args.hysteresis_log, "file not found")
    if not batch and args.hysteresis_log is not None and Path(args.hysteresis_log).is_dir():
        raise InputError(args.hysteresis_log, "a folder of logs needs a batch of FRF logs")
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
