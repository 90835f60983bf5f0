"""The sampled loop on the measured FRF itself (docs/model.md#robustness-on-the-data).

A model, however well fitted, can miss a mode; the measured frequency response cannot. The
sampled plant seen by a controller at period ``T`` behind a zero-order hold is the aliased sum

    P_d(e^{jωT}) = Σ_n P(jω_n)·(1 − e^{−jω_n·T})/(jω_n·T),    ω_n = ω + 2πn/T,

so every measured frequency, below and above Nyquist, enters the loop. fsmtune splits it as

    P_d = P_model,d + Σ_n Δ(jω_n)·ZOH(jω_n),    Δ = P_measured − P_model,

with ``P_model,d`` the exact ZOH of the model (:func:`fsmtune.sim.discretise.plant_ss`) and
the correction summed over the aliases that fall inside the measured band (``Δ`` linearly
interpolated there, zero outside): where the data end, the model carries on. With the
controller's linear part and the camera delay this gives ``S``, ``Ms`` and the margins on the
data, beside the model's.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..controllers.base import ParamSet, linearize_law
from .discretise import plant_ss
from .lti import freq_grid, freq_response

__all__ = ["sampled_frf", "DataLoopAnalysis", "analyse_on_data", "data_open_loop", "open_loop_on_data"]


def _interp_complex(x, xp, fp):
    """Linear interpolation of complex ``fp`` (at increasing ``xp``), zero outside ``xp``."""
    return (np.interp(x, xp, fp.real, left=0.0, right=0.0)
            + 1j * np.interp(x, xp, fp.imag, left=0.0, right=0.0))


def sampled_frf(w_meas_rad_s, H_meas, plant, ts_s: float, w_rad_s) -> np.ndarray:
    """The sampled plant ``P_d(e^{jωT})`` at ``w_rad_s`` from a measured continuous FRF.

    Parameters
    ----------
    w_meas_rad_s : array_like
        Measured angular frequencies (rad/s, increasing, > 0).
    H_meas : array_like of complex
        Measured response (output unit / input unit) at ``w_meas_rad_s``, delay included.
    plant : PlantModel
        The fitted model: its exact ZOH carries what the data do not cover.
    ts_s : float
        Controller period (s).
    w_rad_s : array_like
        Angular frequencies (rad/s, ``0 < ω ≤ π/T``) at which to evaluate.

    Returns
    -------
    numpy.ndarray of complex
        ``P_d`` at ``w_rad_s``.
    """
    wm = np.asarray(w_meas_rad_s, dtype=float)
    Hm = np.asarray(H_meas, dtype=complex)
    w = np.asarray(w_rad_s, dtype=float)
    A, B, C, D = plant_ss(plant, ts_s)
    P = freq_response(A, B[:, 0], C[0], D[0, 0], np.exp(1j * w * ts_s))
    delta = Hm - plant.freqresp(wm)
    ws = 2.0 * math.pi / ts_s
    n_max = int(math.ceil(wm[-1] / ws)) + 1
    for n in range(-n_max, n_max + 1):
        wn = w + n * ws
        mag = np.abs(wn)
        dn = _interp_complex(mag, wm, delta)
        dn = np.where(wn < 0, np.conj(dn), dn)
        with np.errstate(all="ignore"):
            zoh = np.where(mag > 0, (1.0 - np.exp(-1j * wn * ts_s)) / (1j * wn * ts_s), 1.0)
        P = P + dn * zoh
    return P


def open_loop_on_data(Cy, Pd, z, delay_frames: int):
    """``L = −C_y·P_d·z^{−D}`` from the controller's response ``Cy`` (``y → u``) and the sampled
    plant ``Pd`` at the points ``z`` (``S = 1/(1 + L)``).

    Parameters
    ----------
    Cy, Pd : numpy.ndarray of complex
        Controller and sampled plant at ``z``.
    z : numpy.ndarray of complex
        ``e^{jωT}``.
    delay_frames : int
        Camera delay ``D`` (periods).
    """
    return -Cy * Pd * z ** (-int(delay_frames))


def data_open_loop(w_meas_rad_s, H_meas, plant, ps: ParamSet, delay_frames: int, ts_s: float,
                   w_rad_s=None):
    """``(ω, L(e^{jωT}))`` of the loop on the data: ``L = −C_y·P_d·z^{−D}`` with the
    controller's linear part from ``y`` to ``u`` (``S = 1/(1 + L)``).

    Parameters
    ----------
    w_meas_rad_s, H_meas : array_like
        The measured FRF (rad/s; complex, output unit / input unit).
    plant : PlantModel
        The model the data are completed with (:func:`sampled_frf`).
    ps : ParamSet
        The controller; its linear part at its gains is used.
    delay_frames : int
        Camera delay (periods).
    ts_s : float
        Period (s).
    w_rad_s : array_like, optional
        Angular frequencies; default :func:`~fsmtune.sim.lti.freq_grid`.
    """
    w = freq_grid(ts_s) if w_rad_s is None else np.asarray(w_rad_s, dtype=float)
    Ac, Bc, Cc, Dc = linearize_law(ParamSet(ps.controller, ts_s, ps.delay_frames, math.inf,
                                            ps.gains, ps.options))
    z = np.exp(1j * w * ts_s)
    Cy = freq_response(Ac, Bc[:, 1], Cc[0], Dc[0, 1], z)
    Pd = sampled_frf(w_meas_rad_s, H_meas, plant, ts_s, w)
    return w, open_loop_on_data(Cy, Pd, z, delay_frames)


@dataclass(frozen=True)
class DataLoopAnalysis:
    """The loop's robustness figures on the measured FRF.

    Attributes
    ----------
    ms : float
        ``max |S|`` over the grid.
    wms_rad_s : float
        Where it is.
    gain_margin : float
        ``1/|L|`` at the first phase crossover of −180° (``inf`` when there is none).
    phase_margin_deg : float
        ``180° + ∠L`` at the first gain crossover ``|L| = 1`` (``inf`` when there is none).
    rejection : dict
        ``{freq_hz: |S|}`` at the given frequencies.
    w_rad_s, S : numpy.ndarray
        The grid and ``S`` on it (for the report's figure).
    """

    ms: float
    wms_rad_s: float
    gain_margin: float
    phase_margin_deg: float
    rejection: dict
    w_rad_s: np.ndarray
    S: np.ndarray

    def to_dict(self) -> dict:
        """The JSON block (``w``/``S`` left out)."""
        def f(x):
            return float(x) if math.isfinite(x) else None
        return {"sensitivity_peak": f(self.ms), "gain_margin": f(self.gain_margin),
                "phase_margin_deg": f(self.phase_margin_deg),
                "rejection": {f"{k:g}": float(v) for k, v in self.rejection.items()}}


def _margins(L):
    mag = np.abs(L)
    ph = np.unwrap(np.angle(L))
    gm = math.inf
    # phase crossovers: where the unwrapped phase passes an odd multiple of −π
    k = np.floor((ph + math.pi) / (2 * math.pi))
    idx = np.nonzero(np.diff(k) != 0)[0]
    if idx.size:
        gm = float(min(1.0 / mag[i] for i in idx))
    pm = math.inf
    idx = np.nonzero((mag[:-1] - 1.0) * (mag[1:] - 1.0) < 0)[0]
    if idx.size:
        pm = float(min(abs(((ph[i] + math.pi) % (2 * math.pi)) - math.pi) for i in idx) * 180 / math.pi)
        pm = 180.0 - pm if pm <= 180.0 else pm
    return gm, pm


def analyse_on_data(w_meas_rad_s, H_meas, plant, ps: ParamSet, delay_frames: int, ts_s: float,
                    freqs_hz=()) -> DataLoopAnalysis:
    """Ms, margins and ``|S|`` at ``freqs_hz`` of the loop on the measured FRF.

    Parameters
    ----------
    w_meas_rad_s, H_meas : array_like
        The measured FRF (rad/s; complex, output unit / input unit, delay included).
    plant : PlantModel
        The fitted model (it completes the data outside the measured band).
    ps : ParamSet
        The controller.
    delay_frames : int
        Camera delay (periods).
    ts_s : float
        Period (s).
    freqs_hz : sequence of float
        Frequencies for ``rejection`` (e.g. the scenarios' disturbances).
    """
    w = freq_grid(ts_s, n_log=800, n_lin=1200)
    w, L = data_open_loop(w_meas_rad_s, H_meas, plant, ps, delay_frames, ts_s, w)
    with np.errstate(all="ignore"):
        S = 1.0 / (1.0 + L)
    a = np.abs(S)
    i = int(np.argmax(a))
    gm, pm = _margins(L)
    fs = [float(f) for f in freqs_hz if f > 0]
    rej = {}
    if fs:
        _, Lf = data_open_loop(w_meas_rad_s, H_meas, plant, ps, delay_frames, ts_s,
                               2 * math.pi * np.array(fs))
        rej = {f: float(abs(1.0 / (1.0 + lf))) for f, lf in zip(fs, Lf)}
    return DataLoopAnalysis(float(a[i]), float(w[i]), gm, pm, rej, w, S)
