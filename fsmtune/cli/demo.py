"""``fsmtune demo --out DIR``: the main job on the bundled example logs.

For now this is plant identification of the bundled example FRF (the paper's plant with a 1 ms
delay and measurement noise): it writes ``DIR/plant.json`` and ``DIR/fit.png``. Later stages of
the pipeline (hysteresis, tuning, export) add their steps to :func:`run_demo`.
"""
from __future__ import annotations

import sys
from pathlib import Path

__all__ = ["add_arguments", "run", "run_demo"]


def add_arguments(parser) -> None:
    parser.add_argument("--out", required=True, metavar="DIR", help="directory for the results")
    parser.add_argument("--json", action="store_true", help="print a summary document to stdout")


def run_demo(out_dir, plot: bool = True) -> dict:
    """Run the demo pipeline into ``out_dir``; returns ``{"files": {...}, "plant": {...}}``.

    Parameters
    ----------
    out_dir : str or Path
        Created if missing. Files written (atomically, after each step succeeded):
        ``plant.json`` (schema ``fsmtune.plant/1``) and, with ``plot``, ``fit.png``.
    plot : bool
        Also draw the fit figure (imports matplotlib).
    """
    from .._io import write_json
    from ..data.frf import example_frf_path, read_frf
    from ..errors import AcceptanceError
    from ..identify.plant_fit import fit_plant

    out = Path(out_dir)
    frf_path = example_frf_path("paper")
    frf = read_frf(frf_path)
    fit = fit_plant(frf)
    doc = fit.to_dict()
    if not fit.accepted:  # the bundled example must fit; anything else is a defect worth exit 3
        raise AcceptanceError(f"demo: fit of {frf_path.name} not accepted", payload=doc)
    files = {}
    if plot:
        from ..identify.plots import plot_fit

        files["fit_plot"] = str(plot_fit(frf, fit, out / "fit.png"))
    files["plant"] = str(write_json(out / "plant.json", doc))
    return {"schema": "fsmtune.demo/1", "input": frf_path.name, "files": files, "plant": doc}


def run(args) -> int:
    from .._io import dumps_json

    res = run_demo(args.out)
    p = res["plant"]
    print(f"fsmtune demo: identified {res['input']}: k = {p['k']:.4g}, wn = {p['wn_rad_s']:.5g} "
          f"rad/s, zeta = {p['zeta']:.3g}, delay = {p['delay_s'] * 1e6:.1f} us", file=sys.stderr)
    for f in res["files"].values():
        print(f"  wrote {f}", file=sys.stderr)
    if args.json:
        sys.stdout.write(dumps_json(res))
    return 0
