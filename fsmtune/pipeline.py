"""The whole pipeline for one unit: identify → hysteresis → tune → export → report.

:func:`run_unit` is the per-unit task of ``fsmtune run`` and ``fsmtune demo``. It is a plain,
module-level function of picklable arguments (paths, a frozen :class:`RunOptions`) that returns a
plain ``dict`` (the unit's summary), so the same call runs in the CLI, in a
``concurrent.futures.ProcessPoolExecutor`` (``fsmtune run --workers N``) or on a Dask
distributed cluster (``client.map(run_unit, ...)``, see ``docs/batch.md``) unchanged.

Failure discipline (SPEC.md): a unit whose input is bad (exit 2) or that fails an acceptance test
(exit 3: the plant fit, the hysteresis fit, or the tuning of the delivered controller) does not
raise; its summary has ``status`` ``"error"`` or ``"rejected"``, ``exit_code`` and ``reason``,
and for a rejected unit ``report.html`` says why. All computation happens before the first file
is written; then every file is written atomically. A unit that fails writes only
``report.html`` and ``summary.json`` (no plant, parameter or C file of a run that did not pass).

Files of a successful unit (in ``out_dir``): ``plant.json`` (the fit, SPEC.md),
``plant-loop.json`` (the plant the loop was tuned on: the identified delay less the whole camera
frames, which the controller models as ``delay_frames``), ``hysteresis.json`` (with a log),
``params.json`` (the delivered kind, by default ``improved-adrc-ilc``),
``params-<kind>.json`` (each baseline kind, tuned by the same tuner), ``fsm_gains.h``,
``fsm_ctrl.h``, ``fsm_ctrl.c``, ``figures/*.png``, ``report.html`` and ``summary.json``.
"""
from __future__ import annotations

import math
import shlex
import sys
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path

from . import __version__

__all__ = ["RunOptions", "run_unit", "example_inputs", "split_delay", "summary_row",
           "DEFAULT_KIND", "BASELINE_KINDS", "PAPER_REFERENCE", "RUN_SCHEMA"]

RUN_SCHEMA = "fsmtune.run/1"
DEFAULT_KIND = "improved-adrc-ilc"
#: the kinds tuned beside the delivered one, for the comparison (CONTROL.md "Baselines").
BASELINE_KINDS = ("improved-adrc", "adrc", "pid", "integrator")
#: fixed reference sets simulated beside the tuned ones: the paper's gains.
PAPER_REFERENCE = {"improved-adrc-ilc": "paper:improved-adrc-ilc",
                   "improved-adrc": "paper:improved-adrc"}


@dataclass(frozen=True)
class RunOptions:
    """Options of :func:`run_unit` (frozen and picklable: it travels to worker processes).

    Parameters
    ----------
    kind : str
        The delivered controller kind (``params.json``, the C files). Default
        ``improved-adrc-ilc``.
    baselines : tuple of str
        Kinds tuned for comparison (``params-<kind>.json``); their failures are reported, not
        fatal.
    scenarios : str
        Scenario set name (``paper-table1``, ``paper-sim``) or path of a TOML/JSON file.
    ts_s : float
        Controller period (s).
    delay_frames : int or None
        Camera delay the controller is designed for, in periods. ``None`` (default): taken from
        the identified delay, ``floor(tau/Ts)`` whole frames, the remainder staying in the plant
        (:func:`split_delay`). An explicit value keeps the whole identified delay in the plant.
    u_max : float or None
        Actuator limit (input units); ``None``: none.
    noise_rms : float or None
        Override of the scenarios' camera noise (output units, rms).
    seed : int
        Seed of the tuner and of the simulations' noise.
    max_sensitivity : float
        ``Ms`` bound of every tuning run (default 2.0).
    robust : bool
        Check the robustness variants (CONTROL.md) when tuning.
    hysteresis_model : {"bouc-wen", "pi"}
        The hysteresis model put in front of the plant.
    fmin_hz, fmax_hz : float or None
        Band of the plant fit (Hz).
    prefix : str
        Prefix of the C files and identifiers.
    budget : str or tuple of (str, value)
        Solver effort of every tuning run: ``"default"``, ``"fast"`` (quick looks), or the
        entries of a budget dict as pairs (``fsmtune.tune.tuner.BUDGETS``; reduced tunes for
        tests), a tuple so the options stay hashable.
    tune_kw : tuple of (str, value)
        Further keyword arguments of :func:`fsmtune.tune.tuner.tune` (e.g. ``rate_weight``).
    tune : bool
        ``False``: skip tuning and simulate the paper presets / the kinds' default gains instead
        (a quick look; then no parameter or C file is written). With tuning, the report's
        reference row is the tuner's baseline of the delivered kind (the paper's gains).
    figures : bool
        Draw the report's figures (matplotlib).
    """

    kind: str = DEFAULT_KIND
    baselines: tuple = BASELINE_KINDS
    scenarios: str = "paper-table1"
    ts_s: float = 1e-3
    delay_frames: int | None = None
    u_max: float | None = None
    noise_rms: float | None = None
    seed: int = 0
    max_sensitivity: float = 2.0
    robust: bool = True
    hysteresis_model: str = "bouc-wen"
    fmin_hz: float | None = None
    fmax_hz: float | None = None
    prefix: str = "fsm"
    budget: object = "default"
    tune_kw: tuple = ()
    tune: bool = True
    figures: bool = True

    def __post_init__(self):
        from .controllers.base import KINDS

        for k in (self.kind, *self.baselines):
            if k not in KINDS:
                raise ValueError(f"unknown controller kind {k!r}; valid: {', '.join(sorted(KINDS))}")
        if self.hysteresis_model not in ("bouc-wen", "pi"):
            raise ValueError(f"hysteresis_model must be 'bouc-wen' or 'pi', got {self.hysteresis_model!r}")
        object.__setattr__(self, "baselines", tuple(k for k in self.baselines if k != self.kind))
        object.__setattr__(self, "tune_kw", tuple((str(k), v) for k, v in dict(self.tune_kw).items()))
        if not isinstance(self.budget, str):
            object.__setattr__(self, "budget", tuple((str(k), v) for k, v in dict(self.budget).items()))

    def to_dict(self) -> dict:
        d = asdict(self)
        d["baselines"] = list(self.baselines)
        d["tune_kw"] = dict(self.tune_kw)
        d["budget"] = self.budget if isinstance(self.budget, str) else dict(self.budget)
        return d


def example_inputs() -> tuple[Path, Path]:
    """The bundled example logs: ``(paper-plant FRF, hysteresis loop log)``."""
    from .data.frf import example_frf_path

    frf = example_frf_path("paper")
    return frf, frf.parent / "hysteresis_loop.csv"


def split_delay(plant, ts_s: float, tol_s: float = 0.0) -> tuple:
    """Split an identified plant delay into whole controller periods and a remainder.

    The FRF of a camera loop contains the camera's frame delay; the sampled loop models it as
    ``delay_frames`` (the controller knows it: the ILC lead, the delay-compensated observer).
    ``D = floor(tau/Ts)`` (with a relative tolerance of 1e-3 of a frame, so 0.9999 ms at 1 ms is
    one frame) and the plant keeps ``tau − D·Ts``. A remainder the measurement cannot tell from
    a whole number of frames — within ``tol_s`` of ``D·Ts`` or of ``(D+1)·Ts``, e.g. the
    half-width of the delay's 95 % interval — is taken as whole frames (no plant delay).

    Parameters
    ----------
    plant : PlantModel
    ts_s : float
        Controller period (s).
    tol_s : float
        Delay resolution (s), >= 0.

    Returns
    -------
    (PlantModel, int)
        The plant with the remainder delay, and ``D``.
    """
    tau = float(plant.delay_s)
    D = int(math.floor(tau / ts_s + 1e-3))
    rest = max(tau - D * ts_s, 0.0)
    if rest <= tol_s:
        rest = 0.0
    elif (D + 1) * ts_s - tau <= tol_s:
        D, rest = D + 1, 0.0
    return replace(plant, delay_s=rest), D


# ------------------------------------------------------------------------------ small helpers

class _Progress:
    """Progress lines on stderr (``fsmtune run: [unit] step… done in 1.2 s``)."""

    def __init__(self, enabled, unit):
        self.enabled = bool(enabled)
        self.unit = unit
        self.timings = {}

    def say(self, msg):
        if self.enabled:
            print(f"fsmtune run: [{self.unit}] {msg}", file=sys.stderr, flush=True)

    def step(self, name, msg):
        return _Step(self, name, msg)


class _Step:
    def __init__(self, prog, name, msg):
        self.prog, self.name, self.msg = prog, name, msg

    def __enter__(self):
        self.t0 = time.perf_counter()
        self.prog.say(f"{self.msg} ...")
        return self

    def __exit__(self, et, ev, tb):
        dt = time.perf_counter() - self.t0
        self.prog.timings[self.name] = self.prog.timings.get(self.name, 0.0) + dt
        self.prog.say(f"{self.msg}: {'done' if et is None else 'failed'} in {dt:.1f} s")
        return False


class _Stop(Exception):
    """Internal: a step failed; carries the status for the summary."""

    def __init__(self, status, code, reason):
        super().__init__(reason)
        self.status, self.code, self.reason = status, code, reason


def _q(p) -> str:
    return shlex.quote(str(p))


def _run_command(frf_path, hysteresis_log, out, opts: RunOptions) -> str:
    """The ``fsmtune run`` command line of these arguments (non-default options only)."""
    d = RunOptions()
    cmd = f"fsmtune run {_q(frf_path)}"
    if hysteresis_log:
        cmd += f" --hysteresis-log {_q(hysteresis_log)}"
    cmd += f" --out {_q(out)}"
    flags = (("--controller", opts.kind, d.kind), ("--baselines", ",".join(opts.baselines),
                                                    ",".join(d.baselines)),
             ("--scenarios", opts.scenarios, d.scenarios), ("--ts", opts.ts_s, d.ts_s),
             ("--delay-frames", opts.delay_frames, d.delay_frames), ("--u-max", opts.u_max, d.u_max),
             ("--noise-rms", opts.noise_rms, d.noise_rms), ("--seed", opts.seed, d.seed),
             ("--max-sensitivity", opts.max_sensitivity, d.max_sensitivity),
             ("--hysteresis-model", opts.hysteresis_model, d.hysteresis_model),
             ("--fmin", opts.fmin_hz, d.fmin_hz), ("--fmax", opts.fmax_hz, d.fmax_hz),
             ("--prefix", opts.prefix, d.prefix))
    for flag, v, dv in flags:
        if v != dv and v is not None:
            cmd += f" {flag} {_q(f'{v:g}' if isinstance(v, float) else v)}"
    if not opts.robust:
        cmd += " --no-robust"
    if isinstance(opts.budget, str) and opts.budget != d.budget:
        cmd += f" --budget {opts.budget}"
    return cmd


def _plant_doc(plant, note: str, source=None) -> dict:
    from ._io import header

    return {**header("fsmtune.plant/1"), "k": plant.k, "wn_rad_s": plant.wn_rad_s,
            "zeta": plant.zeta, "delay_s": plant.delay_s, "a0": plant.a0, "a1": plant.a1,
            "b": plant.b, "units": {"input": plant.input_unit, "output": plant.output_unit},
            "source": source, "note": note}


def _scenario_summary(s) -> dict:
    d = {"rmse": s.rmse, "max_abs": s.max_abs, "diverged": s.diverged}
    if s.trial_rmse:
        d["trials"] = len(s.trial_rmse)
        d["last_trial_rmse"] = s.trial_rmse[-1]
    if s.ilc_convergence_norm is not None:
        d["ilc_convergence_norm"] = s.ilc_convergence_norm
    return d


# ------------------------------------------------------------------------------ tuning adapter

def _tune(plant, kind, scenarios, hyst, ts_s, delay_frames, opts: RunOptions, say):
    """Tune one kind with the library tuner (:func:`fsmtune.tune.tuner.tune`); returns the
    :class:`~fsmtune.tune.tuner.TuneResult` whether accepted or not (the caller decides)."""
    from .tune.tuner import tune

    budget = opts.budget if isinstance(opts.budget, str) else dict(opts.budget)
    return tune(plant, kind, scenarios, hyst, ts_s=ts_s, delay_frames=delay_frames,
                u_max=opts.u_max, seed=opts.seed, max_sensitivity=opts.max_sensitivity,
                robust=opts.robust, budget=budget, progress=say, on_reject="return",
                **dict(opts.tune_kw))


def _untuned(kind, ts_s, delay_frames, opts):
    from .controllers.base import ParamSet
    from .controllers.presets import PRESETS, params_document

    if kind in PAPER_REFERENCE:
        p = PRESETS[PAPER_REFERENCE[kind]]
        ps = ParamSet(p.controller, ts_s, delay_frames, p.u_max, p.gains, p.options)
    else:
        ps = ParamSet(kind, ts_s, delay_frames)
    if opts.u_max is not None:
        ps = ParamSet(ps.controller, ps.ts_s, ps.delay_frames, opts.u_max, ps.gains, ps.options)
    return ps, params_document(ps)


def _ilc_trial_len(ps, scenarios) -> int | None:
    """A trial length for the firmware when the set says "the scenario's" (0): the least common
    multiple of the scenarios' trials (a whole number of every scenario's periods)."""
    from .controllers.ilc import ilc_enabled

    if not ilc_enabled(ps) or float(ps.gains.get("ilc_trial_len", 0.0)) > 0:
        return None
    n = 1
    for sc in scenarios:
        if sc.trial_len > 0:
            n = math.lcm(n, int(sc.trial_len))
    return n


# ------------------------------------------------------------------------------ the task

def run_unit(frf_path, out_dir, hysteresis_log=None, options: RunOptions | None = None,
             progress: bool = False, commands_prefix: str | None = None) -> dict:
    """Run the whole pipeline on one unit; returns its summary (``schema: fsmtune.run/1``).

    Parameters
    ----------
    frf_path : str or Path
        FRF log of the unit (SPEC.md "Input files"; a time-series log also works, as for
        ``fsmtune identify``).
    out_dir : str or Path
        Output directory (created); see the module docstring for the files.
    hysteresis_log : str or Path, optional
        ``time_s,input,output`` log of the actuator's hysteresis loop.
    options : RunOptions, optional
    progress : bool
        Print progress of the long steps on stderr.
    commands_prefix : str, optional
        How the run itself is invoked, for the report's "Reproduce" block (default a
        ``fsmtune run`` command built from the arguments).

    Returns
    -------
    dict
        ``schema``, ``version``, ``unit``, ``status`` (``ok``/``rejected``/``error``),
        ``exit_code`` (0/3/2), ``reason``, ``controller``, ``plant``, ``hysteresis``,
        ``scenarios`` (per scenario ``rmse``, ``max_abs``, ``diverged``, ``ilc_convergence_norm``
        of the delivered set), ``ms``, ``baselines`` (per kind: per-scenario RMSE or the error),
        ``timings`` (s), ``wall_s``, ``files``, ``out_dir``, ``options``.
    """
    from ._io import atomic_write_bytes, atomic_write_text, dumps_json, source_info
    from .errors import AcceptanceError, FsmtuneError, InputError
    from .report import ControllerRun, ReportData, build_figures, render_report

    t_start = time.perf_counter()
    opts = options or RunOptions()
    frf_path = Path(frf_path)
    out = Path(out_dir)
    unit = frf_path.stem
    prog = _Progress(progress, unit)
    summary = {"schema": RUN_SCHEMA, "version": __version__, "unit": unit,
               "frf": str(frf_path), "hysteresis_log": None if hysteresis_log is None
               else str(hysteresis_log), "out_dir": str(out), "status": "ok", "exit_code": 0,
               "reason": None, "controller": opts.kind, "plant": None, "hysteresis": None,
               "scenarios": {}, "ms": None, "baselines": {}, "files": [],
               "options": opts.to_dict()}
    st = {"frf": None, "fit": None, "ts": None, "hfit": None, "scs": (), "runs": [],
          "inputs": {}}
    writes = {}  # file name -> bytes, written only at the end
    commands = [commands_prefix or _run_command(frf_path, hysteresis_log, out, opts)]
    if not isinstance(opts.budget, str) or opts.tune_kw or not opts.tune:
        commands.append(f"# library options not on the command line: budget={opts.to_dict()['budget']}"
                        f", tune_kw={dict(opts.tune_kw)}, tune={opts.tune}")
    commands += ["", "# the same, step by step:"]

    try:
        # ---------------------------------------------------------------- 1. identification
        with prog.step("identify", f"identify {frf_path.name}"):
            from .cli.identify import identify_file

            try:
                frf, fit = identify_file(frf_path, opts.fmin_hz, opts.fmax_hz)
            except InputError as exc:
                raise _Stop("error", 2, str(exc)) from None
            st["frf"], st["fit"] = frf, fit
            st["inputs"]["frf"] = source_info(frf_path)
            p = fit.plant
            summary["plant"] = {"k": p.k, "wn_rad_s": p.wn_rad_s, "zeta": p.zeta,
                                "delay_s": p.delay_s,
                                "rms_log_error": fit.metrics.get("rms_log_error"),
                                "accepted": fit.accepted}
            band = "".join(f" --{n} {v:g}" for n, v in (("fmin", opts.fmin_hz), ("fmax", opts.fmax_hz))
                           if v is not None)
            commands.append(f"fsmtune identify {_q(frf_path)}{band} --out {_q(out / 'plant.json')}")
            if not fit.accepted:
                raise _Stop("rejected", 3,
                            f"{frf_path.name}: plant fit not accepted (rms log error "
                            f"{fit.metrics.get('rms_log_error', float('nan')):.3g} > "
                            f"{fit.max_rms_log_error:g}, status {fit.metrics.get('status')}); "
                            "narrow the band (--fmin/--fmax)")
            writes["plant.json"] = dumps_json(fit.to_dict()).encode()

        # ---------------------------------------------------------------- 2. hysteresis
        hyst_model = None
        if hysteresis_log is not None:
            with prog.step("hysteresis", f"hysteresis {Path(hysteresis_log).name}"):
                from .data.timeseries import read_timeseries
                from .identify.hysteresis import HysteresisFit, identify_hysteresis

                try:
                    ts = read_timeseries(hysteresis_log)
                    st["ts"] = ts
                    st["inputs"]["hysteresis_log"] = source_info(hysteresis_log)
                    hfit = identify_hysteresis(ts, model=opts.hysteresis_model)
                except InputError as exc:
                    raise _Stop("error", 2, str(exc)) from None
                except AcceptanceError as exc:
                    if exc.payload:
                        st["hfit"] = HysteresisFit.from_dict(exc.payload)
                    raise _Stop("rejected", 3, f"{Path(hysteresis_log).name}: {exc}") from None
                st["hfit"] = hfit
                summary["hysteresis"] = {"max_width_pct": hfit.max_width_pct,
                                         "bouc_wen_nrmse_pct": hfit.bw_nrmse_pct,
                                         "pi_nrmse_pct": hfit.pi_nrmse_pct,
                                         "model": hfit.simulator_model}
                hyst_model = hfit.simulator()
                writes["hysteresis.json"] = dumps_json(hfit.to_dict()).encode()
                commands.append(f"fsmtune hysteresis {_q(hysteresis_log)} --model "
                                f"{opts.hysteresis_model} --out {_q(out / 'hysteresis.json')}")

        # ---------------------------------------------------------------- 3. the loop
        from .sim.scenarios import get_scenarios

        try:
            scs = get_scenarios(opts.scenarios, ts_s=opts.ts_s, noise_rms=opts.noise_rms)
        except InputError as exc:
            raise _Stop("error", 2, str(exc)) from None
        if opts.delay_frames is None:
            ci = fit.ci95.get("delay_s")
            tol = 0.0 if ci is None else max(0.5 * (ci[1] - ci[0]), 0.0)
            plant, D = split_delay(fit.plant, opts.ts_s, tol)
            note = (f"the identified plant with {D} whole frame(s) of {opts.ts_s:g} s taken out of "
                    f"its delay ({fit.plant.delay_s * 1e6:.2f} us): the controller models them as "
                    "delay_frames")
        else:
            plant, D = fit.plant, int(opts.delay_frames)
            note = "the identified plant, whole delay kept in the plant"
        scs = tuple(replace(sc, delay_frames=D) for sc in scs)
        st["scs"] = scs
        summary["delay_frames"] = D
        summary["plant_loop_delay_s"] = plant.delay_s
        writes["plant-loop.json"] = dumps_json(_plant_doc(plant, note, fit.source)).encode()
        hyst_arg = f" --hysteresis {_q(out / 'hysteresis.json')}" if hyst_model is not None else ""
        scen_arg = f" --scenarios {_q(opts.scenarios)}"

        # ---------------------------------------------------------------- 4. tune every kind
        from .sim.analysis import analyse_loop
        from .sim.simulate import simulate

        kinds = (opts.kind, *opts.baselines)
        budget_arg = f" --budget {opts.budget}" if isinstance(opts.budget, str) else ""
        for i, kind in enumerate(kinds):
            fname = "params.json" if kind == opts.kind else f"params-{kind}.json"
            role = "tuned" if kind == opts.kind else "baseline"
            what = "tune" if opts.tune else "simulate (untuned)"
            res = None
            try:
                with prog.step(f"tune {kind}", f"{what} {kind} ({i + 1}/{len(kinds)})"):
                    if opts.tune:
                        res = _tune(plant, kind, scs, hyst_model, opts.ts_s, D, opts,
                                    lambda line, k=kind: prog.say(f"  {k}: {line}"))
                        ps, doc, sim = res.params, res.to_dict(), res.predicted
                    else:
                        ps, doc = _untuned(kind, opts.ts_s, D, opts)
                        sim = simulate(plant, ps, scs, hyst_model, seed=opts.seed)
                    loop = analyse_loop(plant, ps, scs)
            except AcceptanceError as exc:  # the tuner found no set to judge at all
                msg = str(exc) if str(exc).startswith(f"tuning {kind}") else f"tuning {kind}: {exc}"
                st["runs"].append(ControllerRun(kind, kind, role, exc.payload, error=msg))
                if kind == opts.kind:
                    raise _Stop("rejected", 3, msg) from None
                summary["baselines"][kind] = {"error": msg}
                continue
            except (FsmtuneError, ValueError) as exc:
                msg = str(exc) if str(exc).startswith(f"tuning {kind}") else f"tuning {kind}: {exc}"
                if kind == opts.kind:
                    raise _Stop("error", 2, msg) from None
                st["runs"].append(ControllerRun(kind, kind, role, None, error=msg))
                summary["baselines"][kind] = {"error": msg}
                continue
            rejected = None if res is None or res.accepted else "; ".join(res.reasons)
            label = kind if opts.tune else f"{kind} (untuned)"
            st["runs"].append(ControllerRun(label, kind, role, doc, sim, loop, rejected=rejected,
                                            file=fname if opts.tune and not rejected else None))
            if kind == opts.kind:
                summary["scenarios"] = {s.name: _scenario_summary(s) for s in sim.scenarios}
                summary["ms"] = loop.ms if loop.stable else math.inf
                main_ps = ps
            else:
                summary["baselines"][kind] = ({s.name: s.rmse for s in sim.scenarios}
                                              if not rejected else {"error": f"not accepted: {rejected}"})
            if res is not None and res.baseline is not None and kind == opts.kind:
                from .tune.tuner import baseline_params

                bps = baseline_params(kind, plant, opts.ts_s, D,
                                      math.inf if opts.u_max is None else opts.u_max)
                try:
                    bloop = analyse_loop(plant, bps, scs)
                except ValueError:
                    bloop = None
                base_label = (f"paper gains ({kind})" if kind in PAPER_REFERENCE
                              else f"untuned defaults ({kind})")
                st["runs"].append(ControllerRun(base_label, kind, "reference", None, res.baseline,
                                                bloop))
            if rejected and kind == opts.kind:
                raise _Stop("rejected", 3, f"tuned {kind} not accepted: {rejected}")
            if opts.tune and not rejected:
                writes[fname] = dumps_json(doc).encode()
                commands.append(
                    f"fsmtune tune --plant {_q(out / 'plant-loop.json')}{hyst_arg} --controller {kind}"
                    f"{scen_arg} --ts {opts.ts_s:g} --delay-frames {D} --seed {opts.seed} "
                    f"--max-sensitivity {opts.max_sensitivity:g}{budget_arg}"
                    + ("" if opts.robust else " --no-robust")
                    + (f" --u-max {opts.u_max:g}" if opts.u_max is not None else "")
                    + (f" --noise-rms {opts.noise_rms:g}" if opts.noise_rms is not None else "")
                    + f" --out {_q(out / fname)}")

        # ---------------------------------------------------------------- 6. export
        if opts.tune:
            with prog.step("export", "export C"):
                import hashlib

                from .export.firmware import render_c_files

                import tempfile

                from .export.params_io import load_params_document

                src = writes["params.json"]
                # the set as `fsmtune export params.json` reads it back, so the files here are
                # byte for byte what the reproduce command writes
                with tempfile.TemporaryDirectory(prefix="fsmtune-export-") as tmp:
                    (Path(tmp) / "params.json").write_bytes(src)
                    try:
                        exp_ps, _doc, _p = load_params_document(Path(tmp) / "params.json")
                        files, _layout = render_c_files(
                            exp_ps, opts.prefix, ilc_trial_len=_ilc_trial_len(main_ps, scs),
                            source_name="params.json",
                            source_sha256=hashlib.sha256(src).hexdigest())
                    except (FsmtuneError, ValueError) as exc:
                        raise _Stop("error", 2, f"export: {exc}") from None
                for name, text in files.items():
                    writes[name] = text.encode()
                tl = _ilc_trial_len(main_ps, scs)
                commands.append(f"fsmtune export {_q(out / 'params.json')} --c-dir {_q(out)} "
                                f"--prefix {opts.prefix}"
                                + (f" --ilc-trial-len {tl}" if tl else ""))
                commands.append(f"fsmtune simulate --plant {_q(out / 'plant-loop.json')} --params "
                                f"{_q(out / 'params.json')}{hyst_arg}{scen_arg}")
    except _Stop as stop:
        summary.update(status=stop.status, exit_code=stop.code, reason=stop.reason)
        prog.say(f"{stop.status}: {stop.reason}")
        writes = {}  # nothing of a failed run but its report and summary
        commands = commands[:1]

    # -------------------------------------------------------------------- 7. report + write
    data = ReportData(unit=unit, status=summary["status"], reason=summary["reason"],
                      frf=st["frf"], fit=st["fit"], ts=st["ts"], hysteresis=st["hfit"],
                      scenarios=st["scs"], runs=tuple(st["runs"]),
                      max_sensitivity=opts.max_sensitivity, commands=tuple(commands),
                      timings={}, inputs=st["inputs"], version=__version__)
    figs = {}
    if opts.figures:
        with prog.step("report", "draw the report's figures"):
            figs = build_figures(data)
        for name, png in figs.items():
            writes[f"figures/{name}.png"] = png
    names = sorted(writes) + ["report.html", "summary.json"]
    prog.timings["total"] = time.perf_counter() - t_start
    data = replace(data, figures=figs, files=tuple(names),
                   timings={k: round(v, 2) for k, v in prog.timings.items()})
    html = render_report(data)
    summary["files"] = names
    summary["timings"] = {k: round(v, 3) for k, v in prog.timings.items()}
    summary["wall_s"] = round(time.perf_counter() - t_start, 3)
    out.mkdir(parents=True, exist_ok=True)
    for name, blob in writes.items():
        atomic_write_bytes(out / name, blob)
    atomic_write_text(out / "report.html", html)
    atomic_write_text(out / "summary.json", dumps_json(summary))
    return summary


def summary_row(summary: dict) -> dict:
    """One flat row of the batch CSV from a unit's summary (see ``fsmtune run`` batch mode)."""
    row = {"unit": summary.get("unit"), "status": summary.get("status"),
           "exit_code": summary.get("exit_code"), "reason": summary.get("reason") or "",
           "wall_s": summary.get("wall_s"), "controller": summary.get("controller")}
    p = summary.get("plant") or {}
    row.update(k=p.get("k"), fn_hz=None if p.get("wn_rad_s") is None else p["wn_rad_s"] / (2 * math.pi),
               zeta=p.get("zeta"), delay_us=None if p.get("delay_s") is None else p["delay_s"] * 1e6,
               rms_log_error=p.get("rms_log_error"))
    h = summary.get("hysteresis") or {}
    row["hysteresis_max_width_pct"] = h.get("max_width_pct")
    row["ms"] = summary.get("ms")
    norms = [s.get("ilc_convergence_norm") for s in (summary.get("scenarios") or {}).values()
             if s.get("ilc_convergence_norm") is not None]
    row["ilc_norm_max"] = max(norms) if norms else None
    for name, s in (summary.get("scenarios") or {}).items():
        row[f"rmse_{name}"] = s.get("rmse")
        row[f"max_{name}"] = s.get("max_abs")
    for kind, b in (summary.get("baselines") or {}).items():
        vals = [v for k, v in b.items() if k != "error" and v is not None]
        row[f"rmse_mean_{kind}"] = (sum(vals) / len(vals)) if vals and all(
            math.isfinite(v) for v in vals) else ("error" if "error" in b else math.inf)
    row["out_dir"] = summary.get("out_dir")
    return row
