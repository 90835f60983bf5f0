"""Plot of a plant fit: measured vs fitted magnitude and phase, and the residuals.

matplotlib is imported inside the function (Agg backend), so importing this module — and
``fsmtune identify`` without ``--plot`` — stays fast.
"""
from __future__ import annotations

import io
import math

import numpy as np

__all__ = ["plot_fit", "fit_figure_png"]


def _figure(frf, fit, title=None):
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    f = frf.f_hz
    H = frf.H
    wd = np.geomspace(frf.w_rad_s[0], frf.w_rad_s[-1], 800)
    Gd = fit.freqresp(wd)
    Gm = fit.freqresp(frf.w_rad_s)
    r = np.log(H / Gm)
    lo, hi = (fit.metrics.get("freq_range_hz") or [f[0], f[-1]])
    in_band = (f >= lo * (1 - 1e-12)) & (f <= hi * (1 + 1e-12))

    # phases unwrapped along frequency, measured aligned to the model at the first point
    ph_model_d = np.degrees(np.unwrap(np.angle(Gd)))
    ph_model_m = np.degrees(np.unwrap(np.angle(Gm)))
    ph_meas = ph_model_m + np.degrees(np.angle(H / Gm))

    fig, axes = plt.subplots(3, 1, figsize=(8, 9), sharex=True,
                             gridspec_kw={"height_ratios": [3, 3, 2]})
    ax = axes[0]
    ax.semilogx(f, 20 * np.log10(np.abs(H)), ".", ms=3, color="0.35", label="measured")
    ax.semilogx(wd / 2 / math.pi, 20 * np.log10(np.abs(Gd)), "-", color="C3", lw=1.5,
                label="fitted model")
    ax.set_ylabel("magnitude (dB)")
    p = fit.plant
    ax.set_title(title or (f"k = {p.k:.4g}, wn = {p.wn_rad_s / 2 / math.pi:.4g} Hz, "
                           f"zeta = {p.zeta:.3g}, tau = {p.delay_s * 1e6:.1f} us; "
                           f"rms log error {fit.metrics['rms_log_error']:.3g}"), fontsize=10)
    ax.legend(loc="best", fontsize=9)
    ax = axes[1]
    ax.semilogx(f, ph_meas, ".", ms=3, color="0.35", label="measured")
    ax.semilogx(wd / 2 / math.pi, ph_model_d, "-", color="C3", lw=1.5, label="fitted model")
    ax.set_ylabel("phase (deg)")
    ax = axes[2]
    ax.semilogx(f, 20 / math.log(10) * r.real, ".", ms=3, color="C0", label="magnitude (dB)")
    ax.semilogx(f, np.degrees(r.imag) / 10, ".", ms=3, color="C1", label="phase (deg / 10)")
    ax.axhline(0, color="k", lw=0.8)
    ax.set_ylabel("residual")
    ax.set_xlabel("frequency (Hz)")
    ax.legend(loc="best", fontsize=9)
    for a in axes:
        a.grid(True, which="both", alpha=0.3)
        if not np.all(in_band):
            a.axvspan(lo, hi, color="C2", alpha=0.06, lw=0)
    fig.tight_layout()
    return fig, plt


def fit_figure_png(frf, fit, title: str | None = None, dpi: int = 110) -> bytes:
    """PNG bytes of the fit figure (three panels: magnitude, phase, residuals).

    Parameters
    ----------
    frf : fsmtune.data.frf.FRF
        The measured response (the whole log; the fit band is shaded when narrower).
    fit : fsmtune.identify.plant_fit.PlantFit
        The fit to draw.
    title : str, optional
        Figure title; default the fitted values.
    dpi : int
        Resolution.
    """
    fig, plt = _figure(frf, fit, title)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    plt.close(fig)
    return buf.getvalue()


def plot_fit(frf, fit, path, title: str | None = None, dpi: int = 110):
    """Write the fit figure of :func:`fit_figure_png` to ``path`` (PNG) atomically; returns the
    path. ``frf``, ``fit``, ``title`` and ``dpi`` as there."""
    from .._io import atomic_write_bytes

    return atomic_write_bytes(path, fit_figure_png(frf, fit, title, dpi))
