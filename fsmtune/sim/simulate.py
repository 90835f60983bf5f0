"""``simulate``: closed-loop metrics of a parameter set over a scenario set (docs/cli.md#simulate).

The result serialises to the simulation JSON (``schema: fsmtune.simulation/1``,
docs/formats.md#simulation-json); the time series stay on the object (for plots) and are not
written.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Literal

import numpy as np

from ..controllers.base import ParamSet
from ..controllers.ilc import learning_arch
from .graph import build_closed_loop
from .oracle import run_numpy
from .loop import DIVERGENCE_FACTOR, OUTPUTS, scenario_data, trial_length
from .scenarios import get_scenarios

__all__ = ["SIM_SCHEMA", "ScenarioResult", "SimResult", "simulate", "check_trials"]

SIM_SCHEMA = "fsmtune.simulation/1"


def _f(x):
    """JSON number, or ``None`` for a missing or non-finite value (JSON has no inf/NaN)."""
    return None if x is None or not math.isfinite(float(x)) else float(x)


@dataclass(frozen=True)
class ScenarioResult:
    """Metrics of one scenario.

    Attributes
    ----------
    name : str
    rmse, max_abs : float
        RMS and largest |e| over the metric window (output unit; ``inf`` when diverged).
        ``e = r − x`` (tracking) or the residual ``x + w`` (ccd), at the sample instants,
        without measurement noise.
    diverged : bool
        The run left the finite range or exceeded ``DIVERGENCE_FACTOR`` × the signal scale.
    trial_rmse : tuple of float or None
        ILC only: RMS of ``e`` over each whole trial.
    ilc_convergence_norm : float or None
        ILC only: ``‖Q·(I − L·G)‖₂`` of the linear part on this scenario's trial (< 1:
        monotone convergence of the trials).
    t, e, u, y_seen, x_ctrl : numpy arrays (not serialised)
        Sample times (s), error, saturated command, delayed measurement, controller state
        (rows) — for plots.
    """

    name: str
    rmse: float
    max_abs: float
    diverged: bool
    trial_rmse: tuple | None = None
    ilc_convergence_norm: float | None = None
    t: np.ndarray | None = field(default=None, compare=False, repr=False)
    e: np.ndarray | None = field(default=None, compare=False, repr=False)
    u: np.ndarray | None = field(default=None, compare=False, repr=False)
    y_seen: np.ndarray | None = field(default=None, compare=False, repr=False)
    x_ctrl: np.ndarray | None = field(default=None, compare=False, repr=False)

    def to_dict(self) -> dict:
        d = {"name": self.name, "rmse": _f(self.rmse), "max_abs": _f(self.max_abs),
             "diverged": bool(self.diverged)}
        if self.trial_rmse is not None:
            d["trial_rmse"] = [_f(v) for v in self.trial_rmse]
        if self.ilc_convergence_norm is not None:
            d["ilc_convergence_norm"] = _f(self.ilc_convergence_norm)
        return d

    @classmethod
    def from_dict(cls, d) -> "ScenarioResult":
        def num(v):
            return math.inf if v is None else float(v)

        tr = d.get("trial_rmse")
        return cls(name=str(d["name"]), rmse=num(d["rmse"]), max_abs=num(d["max_abs"]),
                   diverged=bool(d["diverged"]),
                   trial_rmse=None if tr is None else tuple(num(v) for v in tr),
                   ilc_convergence_norm=None if "ilc_convergence_norm" not in d
                   else num(d["ilc_convergence_norm"]))


@dataclass(frozen=True)
class SimResult:
    """Per-scenario results of one :func:`simulate` call; ``to_dict`` is the simulation JSON
    (docs/formats.md#simulation-json)."""

    scenarios: tuple
    controller: str = field(default="", compare=False)
    engine: str = field(default="", compare=False)
    #: the linear analysis of the loop (``stable``, ``sensitivity_peak``, ``gain_margin``,
    #: ``phase_margin_deg``; :meth:`fsmtune.sim.analysis.LoopAnalysis.summary`), or ``None``
    analysis: dict | None = None

    def __getitem__(self, name) -> ScenarioResult:
        for s in self.scenarios:
            if s.name == name:
                return s
        raise KeyError(name)

    @property
    def diverged(self) -> bool:
        return any(s.diverged for s in self.scenarios)

    def to_dict(self) -> dict:
        d = {"schema": SIM_SCHEMA, "scenarios": [s.to_dict() for s in self.scenarios]}
        if self.analysis is not None:
            d["analysis"] = dict(self.analysis)
        return d

    @classmethod
    def from_dict(cls, d) -> "SimResult":
        if d.get("schema") != SIM_SCHEMA:
            raise ValueError(f"not a simulation result (schema {d.get('schema')!r})")
        return cls(tuple(ScenarioResult.from_dict(s) for s in d["scenarios"]),
                   analysis=dict(d["analysis"]) if d.get("analysis") is not None else None)

    def summary(self) -> str:
        """A short human table (one line per scenario)."""
        lines = []
        for s in self.scenarios:
            if s.diverged:
                lines.append(f"{s.name:>12}: diverged")
                continue
            line = f"{s.name:>12}: rmse {s.rmse:.4g}  max {s.max_abs:.4g}"
            if s.trial_rmse:
                line += f"  trials {len(s.trial_rmse)} (last {s.trial_rmse[-1]:.4g})"
            if s.ilc_convergence_norm is not None:
                line += f"  ilc norm {s.ilc_convergence_norm:.3g}"
            lines.append(line)
        return "\n".join(lines)


def _metrics(sc, out, diverged, scale, N, c_norm):
    e = out[0]
    mask = sc.metric_mask
    bad = diverged or not np.all(np.abs(e) <= DIVERGENCE_FACTOR * scale)
    rmse = math.inf if bad else float(np.sqrt(np.mean(e[mask] ** 2)))
    mx = math.inf if bad else float(np.max(np.abs(e[mask])))
    trial = None
    if N:
        nt = len(e) // N
        with np.errstate(all="ignore"):
            tr = np.sqrt(np.mean(e[:nt * N].reshape(nt, N) ** 2, axis=1))
        trial = tuple(float(v) if np.isfinite(v) and v <= DIVERGENCE_FACTOR * scale
                      else math.inf for v in tr)
    nl = len(OUTPUTS)
    return ScenarioResult(sc.name, rmse, mx, bool(bad), trial, c_norm, t=sc.time, e=out[0].copy(),
                          u=out[2].copy(), y_seen=out[3].copy(), x_ctrl=out[nl:].copy())


def simulate(plant, params, scenarios="paper-table1", hysteresis=None, *, seed: int = 0,
             engine: Literal["auto", "numpy", "casadi"] = "auto", trials: int | None = None,
             ts_s: float | None = None, delay_frames: int | None = None,
             noise_rms: float | None = None, jit: bool = False, analysis: bool = True) -> SimResult:
    """Simulate the sampled closed loop (docs/model.md#the-sampled-loop) for a parameter set.

    Parameters
    ----------
    plant : PlantModel, ``'paper'`` or path of a plant.json
        The plant (:func:`fsmtune.plant.load_plant`).
    params : ParamSet, preset name (``paper:improved-adrc``) or path of a params.json
        The controller (:func:`fsmtune.controllers.presets.load_params`).
    scenarios : set name, scenario file, Scenario or sequence of them (default ``paper-table1``)
        See :func:`~fsmtune.sim.scenarios.get_scenarios`.
    hysteresis : object, optional
        Hysteresis model in front of the plant (``init_state()``, ``step(ops, state, u)``; see
        :func:`fsmtune.sim.loop.step`).
    seed : int
        Run seed for the noise (combined with each scenario's own seed).
    engine : {'auto', 'numpy', 'casadi'}
        ``numpy``: the plain Python loop (the oracle); ``casadi``: the compiled-graph fast path;
        ``auto``: ``casadi``.
    trials : int, optional
        ILC only: run this many trials per scenario instead of ``duration_s``; the metric
        window is then the last trial.
    ts_s : float, optional
        Controller period (s) for every scenario instead of its own.
    delay_frames : int, optional
        Camera delay (periods) for every scenario instead of its own.
    noise_rms : float, optional
        Measurement noise rms (output unit) for every scenario instead of its own.
    jit : bool
        Compile the CasADi path with gcc (worth it for repeated calls, not for one).
    analysis : bool
        Add the linear analysis of the loop (stability, ``Ms``, margins) to the result
        (:attr:`SimResult.analysis`); the tuner, which checks them itself, turns it off.

    Returns
    -------
    SimResult
    """
    from ..plant import load_plant

    plant = load_plant(plant)
    ps = params if isinstance(params, ParamSet) else _load_params(params)
    scs = get_scenarios(scenarios, ts_s=ts_s, delay_frames=delay_frames, noise_rms=noise_rms)
    ilc = learning_arch(ps) is not None
    check_trials(ps, scs)
    if trials is not None:
        if not ilc:
            raise ValueError("trials= applies to ILC parameter sets only")
        scs = tuple(replace(sc, duration_s=trials * trial_length(ps, sc) * sc.ts_s,
                            metric_start_s=(trials - 1) * trial_length(ps, sc) * sc.ts_s) for sc in scs)
    if engine not in ("auto", "numpy", "casadi"):
        raise ValueError(f"engine must be 'auto', 'numpy' or 'casadi', got {engine!r}")
    eng = "casadi" if engine == "auto" else engine
    if hysteresis is not None:
        from ..validate import check_samples

        # the hysteresis model's own sub-steps multiply the work of every sample
        hs = int(getattr(hysteresis, "substeps", 1) or 1)
        for sc in scs:
            check_samples(sc.n_samples * sc.n_substeps * hs,
                          key=f"scenario {sc.name!r}: duration_s/ts_s x substeps x hysteresis substeps")
    norms = [None] * len(scs)
    if ilc:
        from .analysis import ilc_norm

        norms = [ilc_norm(plant, ps, sc) for sc in scs]
    results = _run(eng, plant, ps, scs, hysteresis, seed, jit, norms, ilc)
    summary = None
    if analysis:
        from .analysis import analyse_loop

        summary = analyse_loop(plant, ps, scs).summary()
    return SimResult(tuple(results), ps.controller, eng, summary)


def _run(eng, plant, ps, scs, hysteresis, seed, jit, norms, ilc) -> list:
    """The :class:`ScenarioResult` of each scenario from the engine ``eng``: the oracle loop
    per scenario (``numpy``) or one evaluation of the closed-loop graph of all of them
    (``casadi``); ``norms`` are the scenarios' ILC norms (``None`` without learning)."""
    def trials_of(sc):
        return trial_length(ps, sc) if ilc else 0

    results = []
    if eng == "numpy":
        for sc, nrm in zip(scs, norms):
            sd = scenario_data(plant, sc, seed)
            run = run_numpy(plant, ps, sd, hysteresis)
            results.append(_metrics(sc, run.out, run.diverged, sd.scale, trials_of(sc), nrm))
    else:
        cl = build_closed_loop(plant, ps, scs, hysteresis=hysteresis, free=(), jit=jit,
                               seed=seed, outputs="all")
        with np.errstate(all="ignore"):
            res = cl.function(np.zeros(0))
        S = len(scs)
        for i, (sc, nrm) in enumerate(zip(scs, norms)):
            out = np.asarray(res[2 * S + i], dtype=float)
            results.append(_metrics(sc, out, False, cl.scales[i], trials_of(sc), nrm))
    return results


def check_trials(ps: ParamSet, scenarios) -> None:
    """``ValueError`` when ``ps`` learns and has no trial on one of ``scenarios`` (neither its
    own ``ilc_trial_len`` nor a whole number of samples per period of the scenario)."""
    if learning_arch(ps) is None:
        return
    bad = [sc.name for sc in scenarios if trial_length(ps, sc) <= 0]
    if bad:
        raise ValueError(f"ILC needs a trial length: scenario(s) {', '.join(bad)} are not periodic "
                         "in samples; give the parameter set an ilc_trial_len")


def _load_params(spec) -> ParamSet:
    from ..controllers.presets import load_params

    return load_params(spec)
