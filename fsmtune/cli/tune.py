"""``fsmtune tune``: a tuned parameter set (docs/cli.md#tune).

Reads the plant (``paper`` or a plant.json), optional hysteresis model and scenarios, makes one
library call (:func:`fsmtune.tune.tuner.tune`), prints a progress line per start and stage and a
summary on stderr and, with ``--json``, the params document on stdout. ``--out`` is written
(atomically) only when the tuned set passed its acceptance test; otherwise the exit status is 3
and ``--json`` prints the document with ``solver.acceptance`` saying why.
"""
from __future__ import annotations

import sys

__all__ = ["add_arguments", "run"]


def add_arguments(parser) -> None:
    from ..controllers.registry import KIND_NAMES
    from ..validate import LIMITS
    from ._options import integer, number

    parser.add_argument("--plant", required=True, metavar="plant.json",
                        help="plant file, or 'paper' for the paper's identified plant")
    parser.add_argument("--hysteresis", default=None, metavar="hysteresis.json",
                        help="hysteresis model put in front of the plant")
    parser.add_argument("--controller", default="improved-adrc-ilc", choices=KIND_NAMES, metavar="KIND",
                        help=f"controller kind: {', '.join(KIND_NAMES)} (default improved-adrc-ilc)")
    parser.add_argument("--scenarios", default="paper-table1", metavar="NAME|FILE",
                        help="scenario set (paper-table1, paper-sim) or a TOML/JSON file (default paper-table1)")
    parser.add_argument("--ts", type=number(limit="ts_s"), default=None, metavar="S",
                        help="controller period in s (default: the scenarios', 1e-3)")
    parser.add_argument("--delay-frames", type=integer(limit="delay_frames"), default=None, metavar="N",
                        help="camera delay in frames (default: the scenarios', 1)")
    parser.add_argument("--u-max", type=number(lo=0.0, lo_open=True), default=None, metavar="U",
                        help="actuator limit |u| <= U (default: none)")
    parser.add_argument("--noise-rms", type=number(limit="noise_rms"), default=None, metavar="Y",
                        help="measurement noise rms (default: the scenarios')")
    parser.add_argument("--seed", type=integer(limit="seed"), default=0, help="seed of the noise and the solver (default 0)")
    parser.add_argument("--max-sensitivity", type=number(lo=1.0, lo_open=True), default=2.0, metavar="MS",
                        help="bound on the sensitivity peak of the linear part (default 2.0)")
    parser.add_argument("--no-robust", action="store_true", help="skip the robustness variants")
    parser.add_argument("--budget", default="default", choices=("default", "fast"),
                        help="solver effort (default: the full tune). 'fast' is a test-size budget for "
                             "tiny scenario sets: on paper-table1 it is 3-4x slower than default for "
                             "the ADRC kinds, the ILC kind's result far worse (docs/tuning.md#budgets)")
    parser.add_argument("--ilc-trial-len", type=integer(lo=1, hi=LIMITS["ilc_trial_len"][1]), default=None, metavar="N",
                        help="ILC kinds: trial length in samples (default: the least common multiple of "
                             "the scenarios' periods in samples, when at most 2000)")
    parser.add_argument("--workers", type=integer(limit="workers"), default=None, metavar="N",
                        help="processes for the tune's independent work (spaces, starts); default: "
                             "2 on a multi-core machine for the kinds that simulate, else 1")
    parser.add_argument("--out", default=None, metavar="params.json", help="write the tuned parameter set")
    parser.add_argument("--json", action="store_true", help="print the params document to stdout")


def _workers(args, scs, hyst) -> int:
    """The processes of a tune: ``--workers``, else 2 where there are two cores and the loop is
    simulated (a linear loop's analytic cost is faster than starting a process)."""
    import math
    import os

    from ..tune.analytic import is_linear_loop
    from ..tune.space import FEEDBACK_KIND

    if args.workers is not None:
        return args.workers
    kind = FEEDBACK_KIND.get(args.controller, args.controller)
    u_max = math.inf if args.u_max is None else args.u_max
    return 1 if is_linear_loop(kind, u_max, scs, hyst) else min(2, os.cpu_count() or 1)


def run(args) -> int:
    from .._io import dumps_json, write_files
    from ..errors import AcceptanceError, InputError
    from ..plant import load_plant
    from ..sim.scenarios import get_scenarios
    from ..tune.tuner import ilc_trial_for, tune
    from ._options import check_outputs

    # the numeric options were checked as they were parsed (their type= functions)
    check_outputs([("--out", args.out, False)], [args.plant, args.hysteresis, args.scenarios])
    plant = load_plant(args.plant)
    try:
        scs = get_scenarios(args.scenarios, ts_s=args.ts, delay_frames=args.delay_frames,
                            noise_rms=args.noise_rms)
    except ValueError as exc:
        raise InputError(args.scenarios, str(exc)) from None
    hyst = None
    if args.hysteresis:
        from ..identify.hysteresis import load_hysteresis

        hyst = load_hysteresis(args.hysteresis)

    def progress(line):
        print(f"fsmtune tune: {line}", file=sys.stderr, flush=True)

    n_trial = None
    if args.controller == "improved-adrc-ilc":
        try:
            n_trial = ilc_trial_for(scs, args.ilc_trial_len)
        except ValueError as exc:
            raise InputError(args.scenarios, str(exc)) from None
    kw = dict(u_max=args.u_max, seed=args.seed, max_sensitivity=args.max_sensitivity,
              robust=not args.no_robust, budget=args.budget, progress=progress, on_reject="return",
              ilc_trial_len=n_trial)
    n = _workers(args, scs, hyst)
    if n > 1:
        from ..batch import local_pool

        # one tune: its last task (the best space's polish) leaves a core to the other
        # worker's threads; a run's or a batch's pool keeps every worker busy, one thread each
        with local_pool(n, threads=2)() as pool:
            result = tune(plant, args.controller, scs, hyst, executor=pool, **kw)
    else:
        result = tune(plant, args.controller, scs, hyst, **kw)
    doc = result.to_dict()
    print(result.summary(), file=sys.stderr)
    if not result.accepted:
        raise AcceptanceError(f"tuned set not accepted: {'; '.join(result.reasons)}", doc)
    if args.out is not None:
        write_files({args.out: dumps_json(doc)})
        print(f"fsmtune tune: wrote {args.out}", file=sys.stderr)
    if args.json:
        sys.stdout.write(dumps_json(doc))
    return 0
