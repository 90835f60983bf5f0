"""``fsmtune identify FRF.csv``: fit k, wn, zeta and the delay to an FRF (or time-series) log.

Checks the output paths first, reads the log and fits it with one library call
(:func:`fsmtune.identify.files.identify_file`), then writes ``plant.json`` and the plot of
``--plot`` together (all or nothing) only when the fit was accepted; a failed command (exit 2
or 3) writes nothing. matplotlib is imported only with ``--plot``.
"""
from __future__ import annotations

import math
import sys
from pathlib import Path

__all__ = ["add_arguments", "run", "describe_columns"]


def add_arguments(parser) -> None:
    from ._options import number

    freq = number(lo=0.0, hi=1e6, lo_open=True)
    parser.add_argument("frf", metavar="FRF.csv",
                        help="FRF log (freq_hz + mag_db/phase_deg, mag/phase or re/im) or a "
                             "time-series log (time_s, input, output)")
    parser.add_argument("--out", default="plant.json", metavar="plant.json",
                        help="plant file to write (default: plant.json)")
    parser.add_argument("--plot", default=None, metavar="fit.png",
                        help="write the fit plot (measured vs fitted, residuals) as PNG")
    parser.add_argument("--fmin", type=freq, default=None, metavar="HZ", help="lower end of the fit band (Hz)")
    parser.add_argument("--fmax", type=freq, default=None, metavar="HZ", help="upper end of the fit band (Hz)")
    parser.add_argument("--no-delay", action="store_true", help="fix the delay at 0 instead of fitting it")
    parser.add_argument("--modes", type=_modes, default="auto", metavar="auto|N",
                        help="number of resonant modes: auto (default: chosen by BIC and the "
                             "noise level; a single-mode log gives the single-mode plant) or 1-20")
    parser.add_argument("--weighting", default="auto", choices=("auto", "none", "coherence"),
                        help="residual weights (auto: by coherence when the log has it)")
    parser.add_argument("--max-rms-log-error", type=number(lo=0.0, lo_open=True), default=None, metavar="E",
                        help="acceptance limit on the rms complex log residual (default 0.3)")
    parser.add_argument("--json", action="store_true", help="print the plant document to stdout")


def _modes(text):
    """``--modes``: ``auto`` or an integer within ``LIMITS["modes"]``."""
    if text.strip().lower() == "auto":
        return "auto"
    from ._options import integer

    return integer(limit="modes")(text)


_modes.__name__ = "modes"


def describe_columns(frf) -> str:
    """One-line description of the columns/units the reader used (from ``FRF.summary``)."""
    s = frf.summary
    if s.get("method") and s.get("method") != "measured FRF":
        return f"{s['method']} ({s.get('detail', '')})".replace(" ()", "")
    r = s.get("response", {})
    if r.get("form") == "re/im":
        resp = f"{r['re']} + {r['im']} (real/imaginary)"
    else:
        resp = (f"{r.get('magnitude')} [{r.get('magnitude_unit')}] + {r.get('phase')} "
                f"[{r.get('phase_unit')}, {'wrapped' if r.get('phase_wrapped') else 'unwrapped'}]")
    coh = f", coherence {s['coherence']}" if s.get("coherence") else ""
    ign = f"; ignored {', '.join(s['ignored'])}" if s.get("ignored") else ""
    return f"{s.get('frequency')} [{s.get('frequency_unit')}], {resp}{coh}{ign}"


def run(args) -> int:
    from .._io import dumps_json, write_files
    from ..errors import AcceptanceError
    from ..identify.files import identify_file
    from ._options import check_outputs

    check_outputs([("--out", args.out, False), ("--plot", args.plot, False)], [args.frf])
    frf, fit = identify_file(args.frf, args.fmin, args.fmax, not args.no_delay, args.modes,
                             args.weighting, args.max_rms_log_error)
    doc = fit.to_dict()
    png = None
    if args.plot and fit.accepted:
        from ..identify.plots import fit_figure_png

        png = fit_figure_png(frf, fit)  # rendered before anything is written
    p = fit.plant
    name = Path(args.frf).name
    read_as = f" (read as: {'; '.join(frf.inferred)})" if getattr(frf, "inferred", ()) else ""
    print(f"fsmtune identify: {name}: {frf.n} points, {describe_columns(frf)}{read_as}", file=sys.stderr)
    print(f"  k = {p.k:.5g}, wn = {p.wn_rad_s:.5g} rad/s ({p.wn_rad_s / 2 / math.pi:.5g} Hz), "
          f"zeta = {p.zeta:.4g}, delay = {p.delay_s * 1e6:.2f} us; "
          f"rms log error {fit.metrics['rms_log_error']:.3g} over "
          f"{fit.metrics['freq_range_hz'][0]:.4g}-{fit.metrics['freq_range_hz'][1]:.4g} Hz",
          file=sys.stderr)
    for md in fit.extra_modes:
        print(f"  extra mode: k = {md['k']:.4g}, wn = {md['wn_rad_s'] / 2 / math.pi:.5g} Hz, "
              f"zeta = {md['zeta']:.3g}", file=sys.stderr)
    if not fit.accepted:
        raise AcceptanceError(
            f"{name}: fit not accepted ({'; '.join(fit.acceptance_issues)}); nothing "
            "written — change the band (--fmin/--fmax) or the number of modes (--modes)",
            payload=doc)
    outputs = {args.out: dumps_json(doc)}
    if png is not None:
        outputs[args.plot] = png
    write_files(outputs)
    print(f"  wrote {', '.join(map(str, outputs))}", file=sys.stderr)
    if args.json:
        sys.stdout.write(dumps_json(doc))
    return 0
