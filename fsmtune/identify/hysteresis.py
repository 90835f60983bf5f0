"""Hysteresis identification from an input/output log (``fsmtune hysteresis``,
docs/cli.md#hysteresis; definitions in docs/model.md#hysteresis-identification).

Three steps, each usable alone:

:func:`analyze_loops` (:mod:`.hysteresis_loops`)
    splits the log into excitation cycles at the input's turning points, groups consecutive
    cycles of equal amplitude into blocks, and measures the last full cycle of each block:
    ``width_pct`` (largest vertical gap between the ascending and descending branches at equal
    input, in % of that loop's output peak-to-peak), ``area`` (∮ y du, input·output units) and
    the input ``amplitude``. Both are measured on *smoothed branches* (local quadratic regression
    of output on input along each branch), so output noise does not inflate the width.
:func:`fit_bouc_wen` (:mod:`.hysteresis_fit`)
    Bouc–Wen (docs/model.md#bouc-wen) fitted as ``y = offset + d_p·u − h``: the linear pair
    ``(d_p, offset)`` is solved exactly for each shape ``(alpha, beta, gamma, n)`` (variable
    projection); the shape comes from a global grid start and a bounded trust-region refinement.
:func:`fit_prandtl_ishlinskii` (:mod:`.hysteresis_fit`)
    ``y = offset + Σ w_i·F_{r_i}[u]`` with equally spaced thresholds and non-negative weights
    (NNLS); its exact inverse is :meth:`PrandtlIshlinskii.inverse`.

:func:`identify_hysteresis` runs all three and returns a frozen :class:`HysteresisFit`
(``to_dict()`` is ``hysteresis.json``); :func:`load_hysteresis` gives the model object the
closed-loop simulator puts in front of the linear plant (protocol in
:mod:`fsmtune.identify.hysteresis_models`), normalised to unit mean slope.

``fit_nrmse_pct`` = 100 · rms(y − ŷ) / (max y − min y), over the whole log but its glitch
samples: a sample that is an overload marker or lies orders of magnitude outside its column's
range (:func:`~fsmtune.identify.hysteresis_fit.glitch_mask`) is left out of the loop analysis
and both fits and listed in ``masked_rows``; a log with more than
:data:`MAX_MASKED_FRACTION` of them is refused (docs/limits.md#glitch-samples). A fit whose
residual is not finite is never accepted.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

from .. import validate as _v
from .._io import header
from ..errors import AcceptanceError, InputError
from .hysteresis_fit import (BoucWenFit, PrandtlIshlinskiiFit, fit_bouc_wen, fit_prandtl_ishlinskii,
                             glitch_mask)
# the loop analysis' tolerances stay importable from this module too
from .hysteresis_loops import (BLOCK_RTOL, CLOSURE_RTOL, REVERSAL_FRACTION,  # noqa: F401
                               SMOOTH_BANDWIDTH, LoopMetrics, analyze_loops, branch_width,
                               turning_points)
from .hysteresis_models import BoucWen, PrandtlIshlinskii, mean_slope

__all__ = ["LoopMetrics", "HysteresisFit", "BoucWenFit", "PrandtlIshlinskiiFit",
           "analyze_loops", "fit_bouc_wen",
           "fit_prandtl_ishlinskii", "identify_hysteresis", "load_hysteresis",
           "read_hysteresis_fit", "turning_points", "branch_width", "SCHEMA", "MODELS",
           "MAX_ACCEPTED_NRMSE_PCT", "MAX_MASKED_FRACTION"]

SCHEMA = "fsmtune.hysteresis/1"
MODELS = ("bouc-wen", "pi")
#: acceptance test: the model marked for the simulator must fit the log to this NRMSE (%).
MAX_ACCEPTED_NRMSE_PCT = 10.0
#: at most this fraction of a log's samples (and at least one) may be glitches left out of the
#: fit; more, and the log is refused: it is not a few instrument faults any more
MAX_MASKED_FRACTION = 0.01

ModelName = Literal["bouc-wen", "pi"]


@dataclass(frozen=True)
class HysteresisFit:
    """Everything ``fsmtune hysteresis`` finds; ``to_dict()`` is ``hysteresis.json``.

    Attributes
    ----------
    loops : tuple of LoopMetrics
        One per excitation amplitude (``metrics.loops`` of docs/formats.md#hysteresis-file).
    bouc_wen : BoucWen
        Fitted in log units (``v`` in output units).
    bw_offset, bw_nrmse_pct, bw_rmse : float
        Output offset, NRMSE (%) and RMSE (output units) of ``y ≈ bw_offset + v_BW(u)``.
    pi : PrandtlIshlinskii
        Fitted in log units.
    pi_offset, pi_nrmse_pct, pi_rmse : float
        The same for Prandtl–Ishlinskii.
    simulator_model : {"bouc-wen", "pi"}
        Which model :meth:`simulator` (and :func:`load_hysteresis`) returns.
    bw_gain, pi_gain : float
        Mean slope (output per input unit; LS slope of the model output on the log input) that
        the simulator form divides out.
    input_unit, output_unit : str
    source : dict or None
        ``{"file", "sha256"}`` of the log.
    output_lag_samples : int
        Sensor lag removed before the analysis.
    n_samples : int
        Samples in the log (glitch samples included).
    masked_rows : tuple of dict
        The glitch samples left out of the analysis and the fits, in log order:
        ``{"sample": k, "column": "input"|"output", "value": x}`` with ``k`` the 1-based number
        of the sample in the log (its data row, comment and header lines not counted) and ``x``
        the value read (``None`` in JSON when it is not finite).
    """

    loops: tuple
    bouc_wen: BoucWen
    bw_offset: float
    bw_nrmse_pct: float
    bw_rmse: float
    pi: PrandtlIshlinskii
    pi_offset: float
    pi_nrmse_pct: float
    pi_rmse: float
    simulator_model: ModelName = "bouc-wen"
    bw_gain: float = 1.0
    pi_gain: float = 1.0
    input_unit: str = ""
    output_unit: str = ""
    source: dict | None = None
    output_lag_samples: int = 0
    n_samples: int = 0
    masked_rows: tuple = ()

    def __post_init__(self):
        if self.simulator_model not in MODELS:
            raise ValueError(f"simulator_model must be one of {MODELS}, got "
                             f"{self.simulator_model!r}")

    @property
    def max_width_pct(self) -> float:
        return max(l.width_pct for l in self.loops)

    def predict(self, u, model: ModelName = "bouc-wen") -> np.ndarray:
        """Predicted output (log units) for the input samples ``u``, model state at rest at
        ``u[0]``: ``offset + v(u)``."""
        if model == "bouc-wen":
            return self.bw_offset + self.bouc_wen.simulate(u)
        if model == "pi":
            return self.pi_offset + self.pi.simulate(u)
        raise ValueError(f"model must be one of {MODELS}, got {model!r}")

    def feedforward(self, y_desired) -> np.ndarray:
        """Input that makes the fitted Prandtl–Ishlinskii model produce ``y_desired`` (log
        units): the exact inverse PI model applied to ``y_desired − offset``, relaxed at the
        first sample — so ``predict(feedforward(y), "pi") == y`` (to rounding)."""
        return self.pi.inverse().simulate(np.asarray(y_desired, dtype=float) - self.pi_offset)

    def simulator(self, model: ModelName | None = None):
        """The normalised model object for the closed-loop simulator (unit mean slope; input
        and output in input units). Protocol: ``init_state()``, ``step(ops, state, u_new)``."""
        model = model or self.simulator_model
        if model == "bouc-wen":
            return self.bouc_wen.normalized(self.bw_gain)
        if model == "pi":
            return self.pi.normalized(self.pi_gain)
        raise ValueError(f"model must be one of {MODELS}, got {model!r}")

    def to_dict(self) -> dict:
        inv = self.pi.inverse()
        return {
            **header(SCHEMA),
            "metrics": {"loops": [l.to_dict() for l in self.loops],
                        "max_width_pct": self.max_width_pct},
            "bouc_wen": {**self.bouc_wen.to_dict(), "offset": self.bw_offset,
                         "fit_nrmse_pct": self.bw_nrmse_pct, "fit_rmse": self.bw_rmse,
                         "mean_slope": self.bw_gain},
            "prandtl_ishlinskii": {**self.pi.to_dict(), "offset": self.pi_offset,
                                   "fit_nrmse_pct": self.pi_nrmse_pct, "fit_rmse": self.pi_rmse,
                                   "mean_slope": self.pi_gain,
                                   "inverse": inv.to_dict()},
            "simulator": {
                "model": self.simulator_model,
                "normalization": "model output divided by its mean_slope: v ~ u on average, "
                                 "in input units; the linear plant's k carries the gain",
            },
            "units": {"input": self.input_unit, "output": self.output_unit,
                      "area": f"{self.input_unit}*{self.output_unit}" if self.input_unit
                      or self.output_unit else "",
                      "thresholds": self.input_unit},
            "source": self.source,
            "output_lag_samples": self.output_lag_samples,
            "n_samples": self.n_samples,
            "masked_rows": [dict(m) for m in self.masked_rows],
        }

    @classmethod
    def from_dict(cls, d, path=None) -> "HysteresisFit":
        """Inverse of :meth:`to_dict`, every value checked (docs/formats.md#hysteresis-file,
        docs/limits.md): the models' parameters as in their constructors, finite fit errors,
        non-zero finite mean slopes, an invertible Prandtl–Ishlinskii model with ``r_0 = 0``,
        finite loop metrics; a missing or bad value is an :class:`InputError` naming ``path``
        and the key."""
        d = _v.mapping(d, path=path)

        def get(m, key, where):
            if key not in m:
                raise InputError(path, f"{where}{key}: missing")
            return m[key]

        def num(m, key, where, default=None, **kw):
            v = m.get(key, default) if default is not None else get(m, key, where)
            return _v.number(v, path=path, key=f"{where}{key}", **kw)

        metrics = _v.mapping(get(d, "metrics", ""), path=path, key="metrics",
                             allowed=("loops", "max_width_pct"))
        if "max_width_pct" in metrics:
            _v.number(metrics["max_width_pct"], path=path, key="metrics.max_width_pct", lo=0.0)
        raw_loops = _v.sequence(get(metrics, "loops", "metrics."), path=path, key="metrics.loops",
                                max_len=_v.LIMITS["loops"][1])
        if not raw_loops:
            raise InputError(path, "metrics.loops: empty (a fit measures at least one loop)")
        loops = []
        for i, l in enumerate(raw_loops):
            w = f"metrics.loops[{i}]."
            l = _v.mapping(l, path=path, key=w[:-1])
            vals = {k: num(l, k, w) for k in LoopMetrics.__dataclass_fields__ if k != "n_cycles"}
            vals["n_cycles"] = _v.integer(get(l, "n_cycles", w), path=path, key=f"{w}n_cycles",
                                          lo=1)
            loops.append(LoopMetrics(**vals))
        big = _v.LIMITS["hysteresis_param"][1]
        bw = _v.mapping(get(d, "bouc_wen", ""), path=path, key="bouc_wen")
        pi = _v.mapping(get(d, "prandtl_ishlinskii", ""), path=path, key="prandtl_ishlinskii")
        if "inverse" in pi:
            # derived (recomputed from the model, never read), but written by fsmtune: a value
            # of another type or a non-finite one means the file is not what it claims
            inv = _v.mapping(pi["inverse"], path=path, key="prandtl_ishlinskii.inverse")
            for ik, iv in inv.items():
                for j, x in enumerate(iv if isinstance(iv, list) else [iv]):
                    _v.number(x, path=path, key=f"prandtl_ishlinskii.inverse.{ik}[{j}]")
        bouc_wen = BoucWen.from_dict(bw, path=path, key="bouc_wen")
        pim = PrandtlIshlinskii.from_dict(pi, path=path, key="prandtl_ishlinskii")
        if pim.thresholds[0] != 0.0:
            raise InputError(path, "prandtl_ishlinskii.thresholds[0]: must be 0 (the linear part)")
        cw = np.cumsum(pim.weights)
        if not (np.all(cw > 0) or np.all(cw < 0)):
            raise InputError(path, "prandtl_ishlinskii.weights: every partial sum w_0+...+w_j "
                                   "must be non-zero and of one sign (an invertible model; "
                                   "all-zero weights are not one)")
        fit = {}
        for name, m in (("bouc_wen", bw), ("prandtl_ishlinskii", pi)):
            w = f"{name}."
            fit[name] = (num(m, "offset", w, 0.0, lo=-big, hi=big),
                         num(m, "fit_nrmse_pct", w, lo=0.0),
                         num(m, "fit_rmse", w, lo=0.0) if "fit_rmse" in m else math.nan,
                         num(m, "mean_slope", w, 1.0, lo=-big, hi=big))
            if fit[name][3] == 0:
                raise InputError(path, f"{w}mean_slope: must not be 0 (the simulator form divides "
                                       f"by it; allowed: [{-big:g}, {big:g}], not 0)")
        sim = _v.mapping(d.get("simulator", {}), path=path, key="simulator")
        model = _v.one_of(sim.get("model", "bouc-wen"), MODELS, path=path, key="simulator.model")
        _v.text(sim.get("normalization", ""), path=path, key="simulator.normalization", max_len=1000)
        units = _v.mapping(d.get("units", {}), path=path, key="units",
                           allowed=("input", "output", "area", "thresholds"))
        unit_in = _v.text(units.get("input", ""), path=path, key="units.input", max_len=32)
        unit_out = _v.text(units.get("output", ""), path=path, key="units.output", max_len=32)
        for extra in ("area", "thresholds"):  # informative, but of the stated type
            _v.text(units.get(extra, ""), path=path, key=f"units.{extra}", max_len=80)
        source = d.get("source")
        if source is not None:
            _v.mapping(source, path=path, key="source", allowed=("file", "sha256"))
            for sk in ("file", "sha256"):
                _v.text(source.get(sk, ""), path=path, key=f"source.{sk}", max_len=4096)
        lag = _v.integer(d.get("output_lag_samples", 0), path=path, key="output_lag_samples", lo=0)
        n = _v.integer(d.get("n_samples", 0), path=path, key="n_samples", lo=0)
        masked = []
        for i, m in enumerate(_v.sequence(d.get("masked_rows", []), path=path, key="masked_rows")):
            w = f"masked_rows[{i}]"
            m = _v.mapping(m, path=path, key=w)
            val = m.get("value")
            masked.append({"sample": _v.integer(get(m, "sample", w + "."), path=path,
                                                key=f"{w}.sample", lo=1),
                           "column": _v.one_of(get(m, "column", w + "."), ("input", "output"),
                                               path=path, key=f"{w}.column"),
                           "value": None if val is None else _v.number(val, path=path,
                                                                       key=f"{w}.value")})
        (bo, bn, br, bg), (po, pn, pr, pg) = fit["bouc_wen"], fit["prandtl_ishlinskii"]
        return cls(loops=tuple(loops), bouc_wen=bouc_wen, bw_offset=bo, bw_nrmse_pct=bn,
                   bw_rmse=br, pi=pim, pi_offset=po, pi_nrmse_pct=pn, pi_rmse=pr,
                   simulator_model=model, bw_gain=bg, pi_gain=pg, input_unit=unit_in,
                   output_unit=unit_out, source=source, output_lag_samples=lag, n_samples=n,
                   masked_rows=tuple(masked))


def _glitches(ts, path):
    """``(mask_u, mask_y, rows)`` of the log's glitch samples (:func:`glitch_mask` per column);
    an :class:`InputError` naming the first when there are more than
    :data:`MAX_MASKED_FRACTION` of the samples."""
    mask_u, mask_y = glitch_mask(ts.input), glitch_mask(ts.output)
    rows = []
    for k in np.flatnonzero(mask_u | mask_y):
        for col, m, x in (("input", mask_u, ts.input), ("output", mask_y, ts.output)):
            if m[k]:
                rows.append({"sample": int(k) + 1, "column": col, "value": float(x[k])})
    allowed = max(1, int(MAX_MASKED_FRACTION * ts.n))
    n_bad = int(np.count_nonzero(mask_u | mask_y))
    if n_bad > allowed:
        first = rows[0]
        name = ts.columns[1 if first["column"] == "input" else 2]
        raise InputError(path, f"{n_bad} glitch samples (overload markers or values far outside "
                               f"the column's range), more than {MAX_MASKED_FRACTION:.0%} of the "
                               f"{ts.n} samples; the first is sample {first['sample']} "
                               f"= {first['value']!r} (docs/limits.md#glitch-samples)",
                         column=name)
    return mask_u, mask_y, rows


def identify_hysteresis(ts, model: ModelName = "bouc-wen", n_operators: int = 12,
                        output_lag: int = 0, path=None) -> HysteresisFit:
    """Loop metrics and both models for a :class:`~fsmtune.data.timeseries.TimeSeries`.

    Parameters
    ----------
    ts : TimeSeries
        The log (one or more periods of a periodic excitation, any number of amplitudes).
    model : {"bouc-wen", "pi"}
        The model marked for the simulator (both are always fitted and reported).
    n_operators : int
        Play operators of the Prandtl–Ishlinskii model.
    output_lag : int
        Samples by which the sensor reads late; removed first (``TimeSeries.with_output_lag``).
    path : optional
        File named in error messages (default: the log's source file name).

    Glitch samples (:func:`~fsmtune.identify.hysteresis_fit.glitch_mask`: overload markers,
    values far outside the column's range) are left out — with an output lag, every pair that
    holds one — and listed in :attr:`HysteresisFit.masked_rows`.

    Raises
    ------
    InputError
        No full excitation cycle in the log; ``n_operators`` beyond ``LIMITS["operators"]``;
        more glitch samples than :data:`MAX_MASKED_FRACTION` of the log.
    AcceptanceError
        The marked model's ``fit_nrmse_pct`` exceeds ``MAX_ACCEPTED_NRMSE_PCT``, or either
        model's fit error is not finite (payload: the full result).
    """
    if model not in MODELS:
        raise ValueError(f"model must be one of {MODELS}, got {model!r}")
    # refuse an impossible operator count before anything is computed
    n_operators = _v.integer(n_operators, key="operators", lo=_v.LIMITS["operators"][0],
                             hi=_v.LIMITS["operators"][1])
    if path is None and ts.source:
        path = ts.source["file"]
    n_raw = ts.n
    mask_u, mask_y, masked = _glitches(ts, path)
    lag = int(output_lag)
    if lag:
        ts = ts.with_output_lag(lag)
    keep = ~(mask_u[:ts.n] | mask_y[lag:lag + ts.n])
    if not keep.all():
        ts = type(ts)(ts.time_s[keep], ts.input[keep], ts.output[keep], ts.source, ts.input_unit,
                      ts.output_unit, ts.columns)
    loops, _ = analyze_loops(ts.time_s, ts.input, ts.output, path)
    u, y = ts.input, ts.output
    bw = fit_bouc_wen(u, y)
    pi = fit_prandtl_ishlinskii(u, y, n_operators)
    fit = HysteresisFit(tuple(loops), bw.model, bw.offset, bw.nrmse_pct, bw.rmse, pi.model,
                        pi.offset, pi.nrmse_pct, pi.rmse, model,
                        mean_slope(u, bw.model.simulate(u)), mean_slope(u, pi.model.simulate(u)),
                        ts.input_unit, ts.output_unit, ts.source, lag, n_raw, tuple(masked))
    errors = (fit.bw_nrmse_pct, fit.bw_rmse, fit.pi_nrmse_pct, fit.pi_rmse, fit.bw_gain, fit.pi_gain)
    if not all(math.isfinite(e) for e in errors):
        raise AcceptanceError("hysteresis fit error or mean slope is not finite (Bouc–Wen NRMSE "
                              f"{fit.bw_nrmse_pct!r} %, Prandtl–Ishlinskii {fit.pi_nrmse_pct!r} %)",
                              payload=_payload(fit))
    chosen = fit.bw_nrmse_pct if model == "bouc-wen" else fit.pi_nrmse_pct
    if not chosen <= MAX_ACCEPTED_NRMSE_PCT:
        raise AcceptanceError(f"{model} fit NRMSE {chosen:.2f} % exceeds "
                              f"{MAX_ACCEPTED_NRMSE_PCT:g} %", payload=_payload(fit))
    return fit


def _payload(fit) -> dict:
    """``fit.to_dict()``, or without the inverse model when the fit has none."""
    try:
        return fit.to_dict()
    except (ValueError, ZeroDivisionError, FloatingPointError):
        return {**header(SCHEMA), "n_samples": fit.n_samples,
                "masked_rows": [dict(m) for m in fit.masked_rows],
                "bouc_wen": {**fit.bouc_wen.to_dict(), "fit_nrmse_pct": fit.bw_nrmse_pct},
                "prandtl_ishlinskii": {**fit.pi.to_dict(), "fit_nrmse_pct": fit.pi_nrmse_pct}}


def read_hysteresis_fit(path) -> HysteresisFit:
    """Read the ``hysteresis.json`` at ``path`` back into a :class:`HysteresisFit`
    (docs/formats.md#hysteresis-file); a wrong schema or an invalid document — a missing key, a
    value of the wrong type or outside its limit (docs/limits.md), a degenerate model — is an
    :class:`~fsmtune.errors.InputError` naming the file and the key, raised before any
    simulation."""
    d = _v.read_document(path)
    if d.get("schema") != SCHEMA:
        raise InputError(path, f"schema {d.get('schema')!r}, expected {SCHEMA!r}")
    try:
        return HysteresisFit.from_dict(d, path=path)
    except InputError as exc:
        raise InputError(path, f"not a valid hysteresis file: {exc.message}") from None
    except (KeyError, TypeError, ValueError) as exc:
        raise InputError(path, f"not a valid hysteresis file ({type(exc).__name__}: {exc})") \
            from None


def load_hysteresis(path):
    """The simulator's model object from the ``hysteresis.json`` at ``path``: the model the file
    marks (``simulator.model``), normalised to unit mean slope (v ≈ u, input units;
    docs/model.md#hysteresis-normalisation).

    Returns
    -------
    BoucWen or PrandtlIshlinskii
        With ``init_state() -> numpy.ndarray`` and ``step(ops, state, u_new) -> (list, v)``.
    """
    return read_hysteresis_fit(path).simulator()
