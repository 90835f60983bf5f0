"""``fsmtune hysteresis LOG.csv [--model bouc-wen|pi] [--out hysteresis.json] [--plot loop.png]
[--json]`` — loop metrics, Bouc–Wen and Prandtl–Ishlinskii models (docs/cli.md#hysteresis)."""
from __future__ import annotations

import sys

__all__ = ["add_arguments", "run"]


def add_arguments(parser) -> None:
    from ..validate import LIMITS
    from ._options import integer

    parser.add_argument("log", metavar="LOG.csv", help="time_s,input,output log (docs/formats.md#time-series-csv)")
    parser.add_argument("--model", choices=("bouc-wen", "pi"), default="bouc-wen",
                        help="the model hysteresis.json marks for the simulator (both are "
                             "always fitted and reported; default bouc-wen)")
    parser.add_argument("--out", metavar="hysteresis.json", help="write the result here")
    parser.add_argument("--plot", metavar="loop.png", help="plot the measured loops and models")
    parser.add_argument("--output-lag", type=integer(lo=0, hi=LIMITS["samples"][1]), default=0, metavar="N",
                        help="samples by which the output sensor reads late (removed first; "
                             "default 0)")
    parser.add_argument("--operators", type=integer(lo=2, hi=LIMITS["operators"][1]), default=12, metavar="N",
                        help="play operators of the Prandtl–Ishlinskii model (default 12)")
    parser.add_argument("--json", action="store_true", help="print the result as JSON")


def _summary(fit, path, inferred=()) -> str:
    lines = [f"fsmtune hysteresis: {path}: {fit.n_samples} samples"
             + (f", output lag {fit.output_lag_samples}" if fit.output_lag_samples else "")
             + (f" (read as: {'; '.join(inferred)})" if inferred else "")]
    iu, ou = fit.input_unit or "input units", fit.output_unit or "output units"
    for l in fit.loops:
        lines.append(f"  loop amplitude {l.amplitude:.4g} {iu}: width {l.width_pct:.2f} % of "
                     f"{l.output_pp:.4g} {ou} p-p, area {l.area:.4g} ({l.n_cycles} cycles)")
    bw = fit.bouc_wen
    lines.append(f"  max width {fit.max_width_pct:.2f} %")
    lines.append(f"  Bouc–Wen: d_p={bw.d_p:.4g} alpha={bw.alpha:.3g} beta={bw.beta:.3g} "
                 f"gamma={bw.gamma:.3g} n={bw.n:.3g}; NRMSE {fit.bw_nrmse_pct:.2f} % "
                 f"(RMSE {fit.bw_rmse:.3g} {ou})")
    lines.append(f"  Prandtl–Ishlinskii: {len(fit.pi.weights)} play operators; NRMSE "
                 f"{fit.pi_nrmse_pct:.2f} % (RMSE {fit.pi_rmse:.3g} {ou})")
    lines.append(f"  simulator model: {fit.simulator_model} (normalised to unit mean slope)")
    masked = list(getattr(fit, "masked_rows", ()))
    if masked:
        shown = ", ".join(f"sample {m['sample']} {m['column']}="
                          + ("non-finite" if m["value"] is None else f"{m['value']:.3g}") for m in masked[:3])
        lines.append(f"  masked {len(masked)} glitch sample(s): {shown}" + (", …" if len(masked) > 3 else ""))
    return "\n".join(lines)


def run(args) -> int:
    from .._io import dumps_json, write_files
    from ..data.timeseries import read_timeseries
    from ..errors import InputError
    from ..identify.hysteresis import identify_hysteresis
    from ..identify.hysteresis_plot import plot_loops
    from ._options import check_outputs

    check_outputs([("--out", args.out, False), ("--plot", args.plot, False)], [args.log])
    ts = read_timeseries(args.log)
    if args.output_lag >= ts.n - 16:
        raise InputError(args.log, f"--output-lag {args.output_lag} leaves too few samples")
    fit = identify_hysteresis(ts, model=args.model, n_operators=args.operators,
                              output_lag=args.output_lag, path=args.log)
    png = plot_loops(ts, fit, args.output_lag) if args.plot is not None else None
    # every computation done: only now write the outputs, all or nothing
    outputs = {}
    if args.out is not None:
        outputs[args.out] = dumps_json(fit)
    if png is not None:
        outputs[args.plot] = png
    write_files(outputs)
    print(_summary(fit, args.log, ts.inferred), file=sys.stderr)
    if args.json:
        sys.stdout.write(dumps_json(fit))
    return 0
