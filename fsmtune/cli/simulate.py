"""``fsmtune simulate``: closed-loop metrics of a parameter set (docs/cli.md#simulate).

Reads the plant, parameter set, optional hysteresis model and scenarios, makes one library call
(:func:`fsmtune.sim.simulate.simulate`), prints a summary to stderr and, with ``--json``, the
simulation document (``fsmtune.simulation/1``) to stdout. ``--plot DIR`` writes the figures of
:func:`fsmtune.sim.plots.plot_simulation` after the simulation succeeded.
"""
from __future__ import annotations

import sys

__all__ = ["add_arguments", "run"]


def add_arguments(parser) -> None:
    from ._options import integer, number

    parser.add_argument("--plant", required=True, metavar="plant.json",
                        help="plant file, or 'paper' for the paper's identified plant")
    parser.add_argument("--params", required=True, metavar="params.json",
                        help="parameter file, or a preset: paper:improved-adrc, paper:improved-adrc-ilc")
    parser.add_argument("--hysteresis", default=None, metavar="hysteresis.json",
                        help="hysteresis model put in front of the plant")
    parser.add_argument("--scenarios", default="paper-table1", metavar="NAME|FILE",
                        help="scenario set (paper-table1, paper-sim) or a TOML/JSON file (default paper-table1)")
    parser.add_argument("--ts", type=number(limit="ts_s"), default=None, metavar="S",
                        help="controller period (s) for every scenario (default: the scenarios')")
    parser.add_argument("--delay-frames", type=integer(limit="delay_frames"), default=None, metavar="N",
                        help="camera delay (periods) for every scenario (default: the scenarios')")
    parser.add_argument("--noise-rms", type=number(limit="noise_rms"), default=None, metavar="Y",
                        help="measurement noise rms (output units) for every scenario (default: the scenarios')")
    parser.add_argument("--seed", type=integer(limit="seed"), default=0, help="noise seed (default 0)")
    parser.add_argument("--plot", default=None, metavar="DIR",
                        help="write time responses (and ILC error per trial) as PNG into DIR")
    parser.add_argument("--json", action="store_true", help="print the simulation document to stdout")


def run(args) -> int:
    from .._io import dumps_json
    from ..controllers.presets import load_params
    from ..errors import InputError
    from ..plant import load_plant
    from ..sim.scenarios import get_scenarios
    from ..sim.simulate import check_trials, simulate
    from ._options import check_outputs

    check_outputs([("--plot", args.plot, True)],
                  [args.plant, args.params, args.hysteresis, args.scenarios])
    plant = load_plant(args.plant)
    ps = load_params(args.params)
    scs = get_scenarios(args.scenarios, ts_s=args.ts, delay_frames=args.delay_frames,
                        noise_rms=args.noise_rms)
    hyst = None
    if args.hysteresis:
        from ..identify.hysteresis import load_hysteresis

        hyst = load_hysteresis(args.hysteresis)
    try:
        check_trials(ps, scs)
    except ValueError as exc:
        raise InputError(args.params, str(exc)) from None
    result = simulate(plant, ps, scs, hyst, seed=args.seed)
    if args.plot is not None:
        _write_plots(result, args.plot, ps, (plant.input_unit, plant.output_unit))
    print(f"fsmtune simulate: {ps.controller} on {args.scenarios}"
          f" ({'with' if hyst is not None else 'no'} hysteresis)", file=sys.stderr)
    print(result.summary(), file=sys.stderr)
    if args.json:
        sys.stdout.write(dumps_json(result.to_dict()))
    return 0


def _write_plots(result, out_dir, ps, units) -> None:
    """The figures drawn into a private temporary folder, then copied into ``out_dir`` all or
    nothing (so a failure leaves no partial set of figures)."""
    import tempfile
    from pathlib import Path

    from .._io import write_files
    from ..sim.plots import plot_simulation

    with tempfile.TemporaryDirectory(prefix="fsmtune-plots-") as tmp:
        drawn = plot_simulation(result, tmp, ps, units)
        write_files({Path(out_dir) / Path(p).name: Path(p).read_bytes() for p in drawn})
