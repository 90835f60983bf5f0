"""Estimate an FRF with coherence from a time-domain input/output log.

Two estimators, chosen automatically (``method='auto'``):

- **period averaging** for periodic excitation (a multisine, or any signal repeated at least
  twice): the log is cut into whole periods (the first one dropped as transient when three or
  more are present), the DFT of every period is taken, and per excited bin
  ``H = mean_p Y_p / mean_p U_p``. Coherence is the magnitude-squared coherence over the periods,
  ``|Σ U_p*·Y_p|² / (Σ|U_p|²·Σ|Y_p|²)``. With a period of a whole number of samples there is no
  leakage, so this is exact for noise-free steady-state data.
- **H1 / Welch** otherwise (e.g. a single sine sweep): ``H1 = S_uy / S_uu`` and
  ``γ² = |S_uy|² / (S_uu·S_yy)`` from Hann-windowed, 50 %-overlapped segments
  (:func:`scipy.signal.csd`). Only frequencies the input excites are kept (input PSD at least
  1e-4 of its peak).

Non-uniformly sampled logs are first interpolated linearly onto a uniform grid at the median
sampling interval (said in the summary). The result is an :class:`~fsmtune.data.frf.FRF`.
"""
from __future__ import annotations

from typing import Literal

import numpy as np

from ..errors import InputError
from .frf import FRF, MIN_POINTS

__all__ = ["estimate_frf", "detect_period"]

#: relative rms mismatch ``rms(u[n+P] − u[n]) / rms(u)`` below which the input counts as periodic
#: (generous: a measured input carries noise, and resampling a non-uniform log perturbs it)
PERIODIC_TOL = 0.05
#: periodic logs: bins whose input amplitude is below this fraction of the peak (−34 dB) are not
#: excited (leakage of a resampled log or input noise put small energy into the others)
EXCITED_REL = 0.02


def detect_period(u, min_period: int = 8, tol: float = PERIODIC_TOL) -> int | None:
    """Smallest whole-sample period ``P`` with ``rms(u[P:] − u[:−P]) <= tol·rms(u)``.

    Only periods that fit at least twice in the record are considered; candidates come from the
    lags where the normalised autocorrelation (computed by FFT) exceeds 0.9. Returns ``None``
    if not periodic.

    Parameters
    ----------
    u : array_like
        The input samples (uniformly sampled; the mean is removed).
    min_period : int
        Shortest period considered, in samples.
    tol : float
        Largest relative rms mismatch between ``u`` and ``u`` shifted by ``P``
        (default :data:`PERIODIC_TOL`).
    """
    u = np.asarray(u, dtype=float) - np.mean(u)
    n = u.size
    rms = np.sqrt(np.mean(u * u))
    if n < 2 * min_period or rms == 0:
        return None
    nfft = 1 << int(np.ceil(np.log2(2 * n)))
    U = np.fft.rfft(u, nfft)
    r = np.fft.irfft(U * np.conj(U), nfft)[: n // 2 + 1]
    # unbiased normalisation: each lag has n − lag products
    r = r / (n - np.arange(r.size)) / (r[0] / n)
    cand = np.flatnonzero(r[min_period:] > 0.9) + min_period
    for P in cand[:200]:
        d = u[P:] - u[:-P]
        if np.sqrt(np.mean(d * d)) <= tol * rms:
            return int(P)
    return None


def _uniform(ts):
    t = np.asarray(ts.time_s, dtype=float)
    if ts.uniform:
        return t, np.asarray(ts.input, float), np.asarray(ts.output, float), ts.dt_s, False
    dt = ts.dt_s
    tu = t[0] + dt * np.arange(int(np.floor((t[-1] - t[0]) / dt)) + 1)
    return tu, np.interp(tu, t, ts.input), np.interp(tu, t, ts.output), dt, True


def _fail(ts, msg):
    name = (ts.source or {}).get("file") if ts.source else None
    return InputError(name, msg)


def estimate_frf(ts, method: Literal["auto", "periodic", "welch"] = "auto",
                 nperseg: int | None = None) -> FRF:
    """FRF and coherence of a :class:`~fsmtune.data.timeseries.TimeSeries`.

    Parameters
    ----------
    ts : fsmtune.data.timeseries.TimeSeries
        Input/output log (time in s).
    method : {'auto', 'periodic', 'welch'}
        ``auto`` uses period averaging when the input repeats at least twice with a
        whole-sample period, else H1/Welch.
    nperseg : int, optional
        Welch segment length in samples (default: a power of two giving about 8 segments,
        between 256 and 16384).

    Returns
    -------
    FRF
        Frequencies in rad/s, coherence set, ``summary["method"]`` naming the estimator.

    Raises
    ------
    InputError
        ``method='periodic'`` on a non-periodic input, or fewer than :data:`MIN_POINTS` excited
        frequencies.
    """
    if method not in ("auto", "periodic", "welch"):
        raise ValueError(f"method must be auto, periodic or welch, got {method!r}")
    t, u, y, dt, resampled = _uniform(ts)
    fs = 1.0 / dt
    P = detect_period(u) if method in ("auto", "periodic") else None
    if method == "periodic" and P is None:
        raise _fail(ts, "input is not periodic (no whole-sample period repeating twice)")
    detail = {"fs_hz": fs, "resampled": resampled, "columns": list(ts.columns)}
    if P is not None:
        n_per = u.size // P
        first = 1 if n_per >= 3 else 0
        up = u[first * P: n_per * P].reshape(n_per - first, P)
        yp = y[first * P: n_per * P].reshape(n_per - first, P)
        Up = np.fft.rfft(up - up.mean(), axis=1)[:, 1:]
        Yp = np.fft.rfft(yp - yp.mean(), axis=1)[:, 1:]
        if P % 2 == 0:  # drop Nyquist
            Up, Yp = Up[:, :-1], Yp[:, :-1]
        f = np.arange(1, Up.shape[1] + 1) * fs / P
        Um, Ym = Up.mean(axis=0), Yp.mean(axis=0)
        keep = np.abs(Um) >= EXCITED_REL * np.max(np.abs(Um))
        H = Ym[keep] / Um[keep]
        num = np.abs(np.sum(np.conj(Up) * Yp, axis=0)) ** 2
        den = np.sum(np.abs(Up) ** 2, axis=0) * np.sum(np.abs(Yp) ** 2, axis=0)
        coh = np.clip(np.where(den > 0, num / np.where(den > 0, den, 1), 0.0), 0, 1)[keep]
        f = f[keep]
        detail.update(period_samples=int(P), periods_used=int(n_per - first),
                      transient_period_dropped=bool(first))
        label = "period averaging"
        text = f"{n_per - first} periods of {P} samples averaged at {fs:g} Hz"
    else:
        from scipy.signal import csd, welch

        n = u.size
        if nperseg is None:
            nperseg = int(min(16384, max(256, 1 << int(np.floor(np.log2(max(n // 4, 2)))))))
        nperseg = int(min(nperseg, n))
        f, Puu = welch(u, fs=fs, nperseg=nperseg, detrend="constant")
        _, Pyy = welch(y, fs=fs, nperseg=nperseg, detrend="constant")
        _, Puy = csd(u, y, fs=fs, nperseg=nperseg, detrend="constant")
        keep = (f > 0) & (f < fs / 2) & (Puu >= 1e-4 * np.max(Puu))
        H = Puy[keep] / Puu[keep]
        coh = np.clip(np.abs(Puy[keep]) ** 2 / (Puu[keep] * Pyy[keep]), 0, 1)
        f = f[keep]
        detail.update(nperseg=nperseg, segments=int(max(1, 2 * n // nperseg - 1)))
        label = "H1 (Welch)"
        text = f"H1 estimate, Welch segments of {nperseg} samples at {fs:g} Hz"
    good = np.isfinite(H) & (np.abs(H) > 0)
    f, H, coh = f[good], H[good], coh[good]
    if f.size < MIN_POINTS:
        raise _fail(ts, f"only {f.size} excited frequencies in the log, need at least {MIN_POINTS}")
    if resampled:
        text += " (non-uniform samples interpolated onto a uniform grid)"
    inferred = tuple(getattr(ts, "inferred", ()))
    summary = {"method": label, "detail": text, "n_points": int(f.size), **detail,
               "inferred": list(inferred)}
    return FRF(2 * np.pi * f, H, coh, ts.source, summary, ts.input_unit, ts.output_unit,
               inferred)
