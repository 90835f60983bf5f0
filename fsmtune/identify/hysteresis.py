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

``fit_nrmse_pct`` = 100 · rms(y − ŷ) / (max y − min y), over the whole log.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

from .._io import header, read_json
from ..errors import AcceptanceError, InputError
from .hysteresis_fit import BoucWenFit, PrandtlIshlinskiiFit, fit_bouc_wen, fit_prandtl_ishlinskii
# the loop analysis' tolerances stay importable from this module too
from .hysteresis_loops import (BLOCK_RTOL, CLOSURE_RTOL, REVERSAL_FRACTION,  # noqa: F401
                               SMOOTH_BANDWIDTH, LoopMetrics, analyze_loops, branch_width,
                               turning_points)
from .hysteresis_models import BoucWen, PrandtlIshlinskii, mean_slope

__all__ = ["LoopMetrics", "HysteresisFit", "BoucWenFit", "PrandtlIshlinskiiFit",
           "analyze_loops", "fit_bouc_wen",
           "fit_prandtl_ishlinskii", "identify_hysteresis", "load_hysteresis",
           "read_hysteresis_fit", "turning_points", "branch_width", "SCHEMA", "MODELS",
           "MAX_ACCEPTED_NRMSE_PCT"]

SCHEMA = "fsmtune.hysteresis/1"
MODELS = ("bouc-wen", "pi")
#: acceptance test: the model marked for the simulator must fit the log to this NRMSE (%).
MAX_ACCEPTED_NRMSE_PCT = 10.0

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
        }

    @classmethod
    def from_dict(cls, d) -> "HysteresisFit":
        bw, pi = d["bouc_wen"], d["prandtl_ishlinskii"]
        units = d.get("units", {})
        return cls(
            loops=tuple(LoopMetrics.from_dict(l) for l in d["metrics"]["loops"]),
            bouc_wen=BoucWen.from_dict(bw), bw_offset=float(bw.get("offset", 0.0)),
            bw_nrmse_pct=float(bw["fit_nrmse_pct"]), bw_rmse=float(bw.get("fit_rmse", math.nan)),
            pi=PrandtlIshlinskii.from_dict(pi), pi_offset=float(pi.get("offset", 0.0)),
            pi_nrmse_pct=float(pi["fit_nrmse_pct"]), pi_rmse=float(pi.get("fit_rmse", math.nan)),
            simulator_model=d.get("simulator", {}).get("model", "bouc-wen"),
            bw_gain=float(bw.get("mean_slope", 1.0)), pi_gain=float(pi.get("mean_slope", 1.0)),
            input_unit=units.get("input", ""), output_unit=units.get("output", ""),
            source=d.get("source"), output_lag_samples=int(d.get("output_lag_samples", 0)),
            n_samples=int(d.get("n_samples", 0)))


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

    Raises
    ------
    InputError
        No full excitation cycle in the log.
    AcceptanceError
        The marked model's ``fit_nrmse_pct`` exceeds ``MAX_ACCEPTED_NRMSE_PCT`` (payload: the
        full result).
    """
    if model not in MODELS:
        raise ValueError(f"model must be one of {MODELS}, got {model!r}")
    if path is None and ts.source:
        path = ts.source["file"]
    if output_lag:
        ts = ts.with_output_lag(output_lag)
    loops, _ = analyze_loops(ts.time_s, ts.input, ts.output, path)
    u, y = ts.input, ts.output
    bw = fit_bouc_wen(u, y)
    pi = fit_prandtl_ishlinskii(u, y, n_operators)
    fit = HysteresisFit(tuple(loops), bw.model, bw.offset, bw.nrmse_pct, bw.rmse, pi.model,
                        pi.offset, pi.nrmse_pct, pi.rmse, model,
                        mean_slope(u, bw.model.simulate(u)), mean_slope(u, pi.model.simulate(u)),
                        ts.input_unit, ts.output_unit, ts.source, int(output_lag), ts.n)
    chosen = fit.bw_nrmse_pct if model == "bouc-wen" else fit.pi_nrmse_pct
    if not chosen <= MAX_ACCEPTED_NRMSE_PCT:
        raise AcceptanceError(f"{model} fit NRMSE {chosen:.2f} % exceeds "
                              f"{MAX_ACCEPTED_NRMSE_PCT:g} %", payload=fit.to_dict())
    return fit


def read_hysteresis_fit(path) -> HysteresisFit:
    """Read the ``hysteresis.json`` at ``path`` back into a :class:`HysteresisFit`
    (docs/formats.md#hysteresis-file); a wrong schema or an invalid document is an
    :class:`~fsmtune.errors.InputError` naming the file."""
    d = read_json(path)
    if d.get("schema") != SCHEMA:
        raise InputError(path, f"schema {d.get('schema')!r}, expected {SCHEMA!r}")
    try:
        return HysteresisFit.from_dict(d)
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
