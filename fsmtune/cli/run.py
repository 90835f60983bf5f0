"""``fsmtune run FRF.csv [--hysteresis-log LOG.csv] --out DIR``: the whole pipeline, with a report.

One unit: identify → hysteresis (with a log) → tune the delivered kind and the baselines → export
→ ``report.html``, everything in ``DIR`` (:func:`fsmtune.pipeline.run_unit`). Exit 0, or 2 (bad
input) / 3 (an acceptance test failed; ``DIR/report.html`` and ``DIR/summary.json`` say why).

Batch (a production line): several FRF logs, a folder, or a glob (quote it so the shell leaves
it alone: ``fsmtune run 'logs/*.csv' --out runs --workers 2``). Each unit runs in its own
directory ``DIR/<stem>/``; ``DIR/summary.csv`` has one row per unit, and a unit that fails is a
row with its status and reason, never the end of the batch. ``--workers N`` runs the units in a
process pool (``concurrent.futures``); the per-unit task is the picklable
:func:`fsmtune.pipeline.run_unit`, which ``docs/batch.md`` hands to Dask distributed. With
``--hysteresis-log`` a file applies to every unit; a directory holds one log per unit, named
like the unit's FRF (``<stem>.csv``). Exit status of a batch: 0 when every unit passed, else 3
when some unit failed an acceptance test, else 2.
"""
from __future__ import annotations

import glob
import os
import sys
import time
from pathlib import Path

__all__ = ["add_arguments", "run", "expand_inputs", "run_batch", "write_summary_csv",
           "options_from_args"]

_GLOB_CHARS = set("*?[")


def add_arguments(parser) -> None:
    from ..controllers.base import KINDS

    parser.add_argument("frf", nargs="+", metavar="FRF.csv",
                        help="FRF log of the unit; several logs, a folder or a quoted glob run a batch")
    parser.add_argument("--hysteresis-log", default=None, metavar="LOG.csv",
                        help="time_s,input,output log of the hysteresis loop (a folder in batch "
                             "mode: <stem>.csv per unit)")
    parser.add_argument("--out", required=True, metavar="DIR", help="output directory")
    parser.add_argument("--workers", type=int, default=1, metavar="N",
                        help="batch: units run in parallel in a process pool (default 1)")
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
                        ("--u-max", args.u_max, args.u_max is None or args.u_max > 0)):
        if not ok:
            raise InputError(None, f"{name} {v} is out of range")
    base = tuple(k.strip() for k in args.baselines.split(",") if k.strip())
    try:
        return RunOptions(kind=args.controller, baselines=base, scenarios=args.scenarios,
                          ts_s=args.ts, delay_frames=args.delay_frames, u_max=args.u_max,
                          noise_rms=args.noise_rms, seed=args.seed,
                          max_sensitivity=args.max_sensitivity, robust=not args.no_robust,
                          hysteresis_model=args.hysteresis_model, fmin_hz=args.fmin,
                          fmax_hz=args.fmax, prefix=args.prefix, budget=args.budget)
    except ValueError as exc:
        raise InputError(None, str(exc)) from None


def expand_inputs(specs) -> tuple[list, bool]:
    """The FRF logs named by ``specs`` (files, folders, globs) and whether this is a batch.

    Folders contribute their ``*.csv`` files (sorted); globs are expanded (sorted). A batch is
    more than one spec, a folder, or a glob. Raises InputError for a spec that names nothing."""
    from ..errors import InputError

    files, batch = [], len(specs) > 1
    for s in specs:
        p = Path(s)
        if p.is_dir():
            found = sorted(q for q in p.iterdir() if q.suffix.lower() == ".csv" and q.is_file())
            if not found:
                raise InputError(p, "folder holds no .csv FRF logs")
            files += found
            batch = True
        elif _GLOB_CHARS & set(str(s)) and not p.exists():
            found = sorted(Path(q) for q in glob.glob(str(s)) if Path(q).is_file())
            if not found:
                raise InputError(s, "glob matches no file")
            files += found
            batch = True
        elif p.is_file():
            files.append(p)
        else:
            raise InputError(p, "file not found")
    seen, out = set(), []
    for f in files:  # the same file named twice runs once
        r = f.resolve()
        if r not in seen:
            seen.add(r)
            out.append(f)
    return out, batch


def _unit_dirs(files, out: Path) -> list:
    """``out/<stem>``, made unique when two logs share a stem (``<stem>-2``, ...)."""
    dirs, used = [], {}
    for f in files:
        stem = f.stem
        n = used.get(stem, 0) + 1
        used[stem] = n
        dirs.append(out / (stem if n == 1 else f"{stem}-{n}"))
    return dirs


def _hysteresis_for(log, frf: Path):
    if log is None:
        return None
    p = Path(log)
    if p.is_dir():
        return p / f"{frf.stem}.csv"  # a missing one becomes that unit's input error
    return p


def _worker_init():
    # one BLAS thread per worker: the pool is the parallelism (2 workers on 2 cores must not
    # run 4 BLAS threads)
    for v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(v, "1")


def _error_summary(frf, out_dir, exc) -> dict:
    from ..pipeline import RUN_SCHEMA
    from .. import __version__

    return {"schema": RUN_SCHEMA, "version": __version__, "unit": Path(frf).stem,
            "frf": str(frf), "out_dir": str(out_dir), "status": "error", "exit_code": 1,
            "reason": f"internal error: {type(exc).__name__}: {exc}"}


def run_batch(files, out: Path, hysteresis_log, options, workers: int = 1,
              progress: bool = True) -> list:
    """Run :func:`~fsmtune.pipeline.run_unit` on every file; returns the summaries in input order.

    ``workers > 1``: a ``ProcessPoolExecutor`` of that size. An exception escaping a unit (a
    defect, not an input or acceptance failure, which ``run_unit`` reports itself) becomes that
    unit's summary with ``status = "error"``, ``exit_code = 1``."""
    from concurrent.futures import ProcessPoolExecutor, as_completed

    from ..pipeline import run_unit

    dirs = _unit_dirs(files, out)
    jobs = [(f, d, _hysteresis_for(hysteresis_log, f)) for f, d in zip(files, dirs)]
    results = [None] * len(jobs)
    t0 = time.perf_counter()

    def report(i, s):
        results[i] = s
        if progress:
            done = sum(r is not None for r in results)
            extra = f" — {s.get('reason')}" if s.get("status") != "ok" else ""
            print(f"fsmtune run: [{done}/{len(jobs)}] {s['unit']}: {s['status']} "
                  f"({s.get('wall_s', float('nan')):.1f} s){extra}", file=sys.stderr, flush=True)

    if workers <= 1:
        for i, (f, d, h) in enumerate(jobs):
            try:
                s = run_unit(f, d, h, options)
            except Exception as exc:  # noqa: BLE001 - a defect in one unit must not end the batch
                s = _error_summary(f, d, exc)
            report(i, s)
    else:
        with ProcessPoolExecutor(max_workers=workers, initializer=_worker_init) as pool:
            futs = {pool.submit(run_unit, f, d, h, options): i for i, (f, d, h) in enumerate(jobs)}
            for fut in as_completed(futs):
                i = futs[fut]
                try:
                    s = fut.result()
                except Exception as exc:  # noqa: BLE001
                    s = _error_summary(jobs[i][0], jobs[i][1], exc)
                report(i, s)
    if progress:
        print(f"fsmtune run: batch of {len(jobs)} unit(s) with {workers} worker(s) in "
              f"{time.perf_counter() - t0:.1f} s", file=sys.stderr)
    return results


def write_summary_csv(path, summaries) -> Path:
    """One row per unit (:func:`fsmtune.pipeline.summary_row`), columns the union in order."""
    import csv
    import io
    import math

    from .._io import atomic_write_text
    from ..pipeline import summary_row

    rows = [summary_row(s) for s in summaries]
    cols = []
    for r in rows:
        cols += [c for c in r if c not in cols]
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=cols, lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({c: ("" if r.get(c) is None else
                        ("inf" if isinstance(r.get(c), float) and math.isinf(r[c]) else
                         (f"{r[c]:.6g}" if isinstance(r.get(c), float) else r[c])))
                    for c in cols})
    return atomic_write_text(path, buf.getvalue())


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
    print(f"  wrote {len(s['files'])} files into {s['out_dir']} (report.html) in "
          f"{s['wall_s']:.1f} s", file=sys.stderr)


def run(args) -> int:
    from .._io import dumps_json
    from ..errors import FsmtuneError, InputError
    from ..pipeline import run_unit

    opts = options_from_args(args)
    files, batch = expand_inputs(args.frf)
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise InputError(out, "--out must be a directory")
    if args.hysteresis_log is not None and not Path(args.hysteresis_log).exists():
        raise InputError(args.hysteresis_log, "file not found")
    if not batch:
        if args.hysteresis_log is not None and Path(args.hysteresis_log).is_dir():
            raise InputError(args.hysteresis_log, "a folder of logs needs a batch of FRF logs")
        s = run_unit(files[0], out, args.hysteresis_log, opts, progress=True)
        return finish_unit(s, s if args.json else None)
    summaries = run_batch(files, out, args.hysteresis_log, opts, args.workers)
    csv_path = write_summary_csv(out / "summary.csv", summaries)
    n_ok = sum(s["status"] == "ok" for s in summaries)
    print(f"fsmtune run: {n_ok}/{len(summaries)} unit(s) ok; wrote {csv_path}", file=sys.stderr)
    if args.json:
        sys.stdout.write(dumps_json({"schema": "fsmtune.batch/1", "units": summaries}))
    codes = {s["exit_code"] for s in summaries}
    return 0 if codes <= {0} else (3 if 3 in codes else 2)
