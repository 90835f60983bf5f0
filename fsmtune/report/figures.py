"""The report's figures, each returned as PNG bytes (matplotlib, Agg backend, imported lazily).

Every function takes the library's result objects (``FRF``/``PlantFit``, ``TimeSeries``/
``HysteresisFit``, ``SimResult``, ``LoopAnalysis``) and draws one figure; none of them writes a
file, so the report builder can embed the bytes (base64) and the pipeline can decide where, and
whether, to save them. Frequencies are rad/s inside and shown in Hz.
"""
from __future__ import annotations

import io
import math

import numpy as np

__all__ = ["bode_figure", "hysteresis_figure", "responses_figure", "ilc_trials_figure",
           "sensitivity_figure", "model_band", "sensitivity_curve", "KIND_STYLE"]

#: line colour per controller kind (the same in every figure of a report).
KIND_STYLE = {"improved-adrc-ilc": "C3", "improved-adrc": "C1", "adrc": "C0", "pid": "C2",
              "integrator": "C4"}


def _plt():
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def _png(fig, plt, dpi=100) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    plt.close(fig)
    return buf.getvalue()


def _color(label: str, i: int) -> str:
    for kind in sorted(KIND_STYLE, key=len, reverse=True):  # longest name first: -ilc before adrc
        if label.startswith(kind):
            return KIND_STYLE[kind]
    return f"C{5 + i % 5}"


def model_band(fit, w_rad_s, n_draws: int = 300, seed: int = 0):
    """95 % band of the fitted model's magnitude (dB) and phase (deg) at ``w_rad_s``.

    Each of ``k, wn, zeta, delay`` of the ``PlantFit`` ``fit`` is drawn from a normal
    distribution whose 95 % interval is the fit's ``ci95`` (σ = width / 3.92; parameters drawn
    independently, so the band ignores their correlation and is, if anything, wide); the band
    is the 2.5–97.5 percentile of the ``n_draws`` responses at each frequency (``w_rad_s`` in
    rad/s), drawn with :func:`numpy.random.default_rng` of ``seed``. Extra modes (if any) stay at
    their fitted values.

    Returns
    -------
    (mag_lo, mag_hi, ph_lo, ph_hi) : numpy arrays, or None when an interval is missing.
    """
    from ..plant import PlantModel

    p = fit.plant
    names = ("k", "wn_rad_s", "zeta", "delay_s")
    if any(fit.ci95.get(n) is None for n in names):
        return None
    rng = np.random.default_rng(seed)
    w = np.asarray(w_rad_s, dtype=float)
    extra = fit.freqresp(w) - p.freqresp(w)  # the extra modes' part (0 for a single mode)
    G0 = fit.freqresp(w)
    mags, phs = [], []
    for _ in range(n_draws):
        v = {}
        for n in names:
            lo, hi = fit.ci95[n]
            v[n] = getattr(p, n) + rng.standard_normal() * (hi - lo) / 3.92
        try:
            q = PlantModel(v["k"], v["wn_rad_s"], max(v["zeta"], 1e-6), max(v["delay_s"], 0.0))
        except ValueError:
            continue
        G = q.freqresp(w) + extra * np.exp(-1j * w * (q.delay_s - p.delay_s))
        mags.append(20 * np.log10(np.abs(G)))
        # phase relative to the nominal model, added to the nominal's unwrapped phase
        phs.append(np.degrees(np.angle(G / G0)))
    if not mags:
        return None
    mags, phs = np.array(mags), np.array(phs)
    ph0 = np.degrees(np.unwrap(np.angle(G0)))
    return (np.percentile(mags, 2.5, axis=0), np.percentile(mags, 97.5, axis=0),
            ph0 + np.percentile(phs, 2.5, axis=0), ph0 + np.percentile(phs, 97.5, axis=0))


def bode_figure(frf, fit, dpi: int = 100) -> bytes:
    """Bode plot: the measured FRF (points), the fitted model and its 95 % band, the residual.

    Parameters
    ----------
    frf : fsmtune.data.frf.FRF
    fit : fsmtune.identify.plant_fit.PlantFit
    dpi : int
        Resolution of the PNG.
    """
    plt = _plt()
    f = frf.f_hz
    wd = np.geomspace(frf.w_rad_s[0], frf.w_rad_s[-1], 600)
    fd = wd / (2 * math.pi)
    Gd = fit.freqresp(wd)
    Gm = fit.freqresp(frf.w_rad_s)
    ph_d = np.degrees(np.unwrap(np.angle(Gd)))
    ph_m = np.degrees(np.unwrap(np.angle(Gm)))
    ph_meas = ph_m + np.degrees(np.angle(frf.H / Gm))  # measured phase aligned to the model
    band = model_band(fit, wd)
    fig, axes = plt.subplots(3, 1, figsize=(9, 8), sharex=True,
                             gridspec_kw={"height_ratios": [3, 3, 1.6]})
    ax = axes[0]
    if band is not None:
        ax.fill_between(fd, band[0], band[1], color="C3", alpha=0.25, lw=0,
                        label="model, 95 % band")
    ax.semilogx(f, 20 * np.log10(np.abs(frf.H)), ".", ms=3, color="0.3", label="measured")
    ax.semilogx(fd, 20 * np.log10(np.abs(Gd)), "-", color="C3", lw=1.3, label="fitted model")
    ax.set_ylabel("magnitude (dB)")
    p = fit.plant
    ax.set_title(f"k = {p.k:.4g}, fn = {p.wn_rad_s / 2 / math.pi:.4g} Hz, zeta = {p.zeta:.3g}, "
                 f"tau = {p.delay_s * 1e6:.1f} µs  (rms log error "
                 f"{fit.metrics.get('rms_log_error', float('nan')):.3g})", fontsize=10)
    ax.legend(loc="lower left", fontsize=8)
    ax = axes[1]
    if band is not None:
        ax.fill_between(fd, band[2], band[3], color="C3", alpha=0.25, lw=0)
    ax.semilogx(f, ph_meas, ".", ms=3, color="0.3")
    ax.semilogx(fd, ph_d, "-", color="C3", lw=1.3)
    ax.set_ylabel("phase (deg)")
    ax = axes[2]
    r = np.log(frf.H / Gm)
    ax.semilogx(f, 20 / math.log(10) * r.real, ".", ms=3, color="C0", label="magnitude (dB)")
    ax.semilogx(f, np.degrees(r.imag), ".", ms=3, color="C1", label="phase (deg)")
    ax.axhline(0, color="k", lw=0.7)
    ax.set_ylabel("residual")
    ax.set_xlabel("frequency (Hz)")
    ax.legend(loc="best", fontsize=8, ncol=2)
    lo, hi = fit.metrics.get("freq_range_hz") or (f[0], f[-1])
    for a in axes:
        a.grid(True, which="both", alpha=0.3)
        if lo > f[0] * (1 + 1e-9) or hi < f[-1] * (1 - 1e-9):
            a.axvspan(lo, hi, color="C2", alpha=0.07, lw=0)
    fig.tight_layout()
    return _png(fig, plt, dpi)


def hysteresis_figure(ts, hfit, dpi: int = 100) -> bytes:
    """Measured input/output loops with the Bouc–Wen and Prandtl–Ishlinskii predictions, and the
    output error of each model over time.

    Parameters
    ----------
    ts : fsmtune.data.timeseries.TimeSeries
        The log (the fit's output lag is applied here).
    hfit : fsmtune.identify.hysteresis.HysteresisFit
    dpi : int
        Resolution of the PNG.
    """
    plt = _plt()
    if hfit.output_lag_samples:
        ts = ts.with_output_lag(hfit.output_lag_samples)
    u, y, t = ts.input, ts.output, ts.time_s
    y_bw, y_pi = hfit.predict(u, "bouc-wen"), hfit.predict(u, "pi")
    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(11, 4.3))
    ax.plot(u, y, ".", ms=1.2, color="0.65", label="measured")
    ax.plot(u, y_bw, "-", lw=0.9, color="C0", label=f"Bouc–Wen ({hfit.bw_nrmse_pct:.2f} % NRMSE)")
    ax.plot(u, y_pi, "--", lw=0.9, color="C3",
            label=f"Prandtl–Ishlinskii ({hfit.pi_nrmse_pct:.2f} % NRMSE)")
    iu = f" ({ts.input_unit})" if ts.input_unit else ""
    ou = f" ({ts.output_unit})" if ts.output_unit else ""
    ax.set_xlabel("input" + iu)
    ax.set_ylabel("output" + ou)
    ax.set_title(f"loops: max width {hfit.max_width_pct:.2f} % of p-p", fontsize=10)
    ax.legend(loc="upper left", fontsize=8)
    ax.grid(alpha=0.3)
    ax2.plot(t, y - y_bw, lw=0.6, color="C0", label="Bouc–Wen")
    ax2.plot(t, y - y_pi, lw=0.6, color="C3", alpha=0.7, label="Prandtl–Ishlinskii")
    ax2.set_xlabel("time (s)")
    ax2.set_ylabel("measured − model" + ou)
    ax2.set_title("model error", fontsize=10)
    ax2.legend(fontsize=8)
    ax2.grid(alpha=0.3)
    fig.tight_layout()
    return _png(fig, plt, dpi)


def responses_figure(runs, unit: str = "µrad", windows=None, dpi: int = 100) -> bytes:
    """Error time responses per scenario, one panel each, over the metric window.

    Parameters
    ----------
    runs : sequence of (label, SimResult)
        The first is drawn on top (the tuned set); later ones are the comparisons. A diverged
        scenario is named in the legend and not drawn (its error has left every scale).
    unit : str
        Output unit for the axis label.
    windows : mapping of scenario name to ``metric_start_s``, optional
        Start of each scenario's metric window (s); default the last quarter of the run.
    dpi : int
        Resolution of the PNG.
    """
    plt = _plt()
    runs = [(lab, r) for lab, r in runs if r is not None]
    names = [s.name for s in runs[0][1].scenarios] if runs else []
    n = max(len(names), 1)
    fig, axes = plt.subplots(n, 1, figsize=(9, 2.3 * n + 0.6), squeeze=False)
    for ax, name in zip(axes[:, 0], names):
        lim = 0.0
        for i, (lab, res) in reversed(list(enumerate(runs))):
            try:
                s = res[name]
            except KeyError:
                continue
            if s.t is None:
                continue
            start = _metric_start(s, windows)
            t, e = s.t[start:], s.e[start:]
            if s.diverged or not np.all(np.isfinite(e)):
                ax.plot([], [], color=_color(lab, i), label=f"{lab}: diverged")
                continue
            ax.plot(t, e, lw=0.8 if i == 0 else 0.7, color=_color(lab, i),
                    alpha=1.0 if i == 0 else 0.8, zorder=3 if i == 0 else 2,
                    label=f"{lab}: rmse {s.rmse:.3g}, max {s.max_abs:.3g}")
            lim = max(lim, float(np.max(np.abs(e))))
        if lim > 0:
            ax.set_ylim(-1.1 * lim, 1.1 * lim)
        ax.set_title(name, fontsize=10, loc="left")
        ax.set_ylabel(f"error ({unit})")
        ax.grid(alpha=0.3)
        ax.legend(loc="upper right", fontsize=7)
    axes[-1, 0].set_xlabel("t (s) — metric window")
    fig.tight_layout()
    return _png(fig, plt, dpi)


def _metric_start(s, windows) -> int:
    """Index of the first sample of the metric window (``t >= metric_start_s`` of the scenario;
    the last quarter of the run when the scenario is not known)."""
    t0 = (windows or {}).get(s.name)
    if t0 is None:
        return int(0.75 * len(s.t))
    return int(np.searchsorted(s.t, t0 - 1e-12))


def ilc_trials_figure(runs, unit: str = "µrad", dpi: int = 100) -> bytes:
    """RMS error per ILC trial, one line per scenario, for each ILC run.

    Parameters
    ----------
    runs : sequence of (label, SimResult)
        Only scenarios with ``trial_rmse`` are drawn; the legend carries the lifted norm.
    unit : str
        Output unit for the axis label.
    dpi : int
        Resolution of the PNG.
    """
    plt = _plt()
    runs = [(lab, r) for lab, r in runs if r is not None]
    fig, axes = plt.subplots(1, max(len(runs), 1), figsize=(5.2 * max(len(runs), 1), 3.8),
                             squeeze=False)
    for ax, (lab, res) in zip(axes[0], runs):
        for j, s in enumerate(res.scenarios):
            if not s.trial_rmse:
                continue
            tr = np.array([v if np.isfinite(v) else np.nan for v in s.trial_rmse])
            nrm = ("" if s.ilc_convergence_norm is None
                   else f", ‖Q(I−LG)‖ = {s.ilc_convergence_norm:.3g}")
            ax.semilogy(np.arange(1, tr.size + 1), tr, "o-", ms=2.5, lw=0.9, color=f"C{j}",
                        label=f"{s.name}{nrm}" + (" (diverged)" if s.diverged else ""))
        ax.set_title(lab, fontsize=10)
        ax.set_xlabel("ILC trial")
        ax.set_ylabel(f"RMS error per trial ({unit})")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7)
    fig.tight_layout()
    return _png(fig, plt, dpi)


def sensitivity_curve(loop, n: int = 1500):
    """``(f_hz, |S|)`` of ``loop``, a :class:`~fsmtune.sim.analysis.LoopAnalysis`, on a log grid
    of ``n`` frequencies from 0.1 Hz up to Nyquist (``S = 1/(1 + L)``, ``L`` the linear open
    loop in the simulator's convention, docs/model.md#sensitivity-and-margins)."""
    ts = loop.ts_s
    w = np.geomspace(2 * math.pi * 0.1, math.pi / ts, n)
    Lw = np.asarray(loop.loop(np.exp(1j * w * ts))).ravel()
    return w / (2 * math.pi), np.abs(1.0 / (1.0 + Lw))


def sensitivity_figure(loops, scenario_freqs_hz=(), ms_limit: float | None = 2.0,
                       dpi: int = 100) -> bytes:
    """``|S(e^{jωTs})|`` of the linear part of each loop, scenario frequencies marked; dashed,
    the same loop on the measured FRF where the analysis has it (``LoopAnalysis.data``).

    Parameters
    ----------
    loops : sequence of (label, LoopAnalysis)
    scenario_freqs_hz : sequence of float
        Disturbance (or reference) frequencies of the scenarios: vertical lines.
    ms_limit : float or None
        The tuner's ``Ms`` bound, drawn as a horizontal line.
    dpi : int
        Resolution of the PNG.
    """
    plt = _plt()
    fig, ax = plt.subplots(figsize=(9, 4.2))
    for i, (lab, la) in enumerate(loops):
        if la is None or la.loop is None:
            continue
        f, S = sensitivity_curve(la)
        ms = "unstable" if not la.stable else f"Ms = {la.ms:.3g}"
        ax.loglog(f, S, lw=1.1, color=_color(lab, i), label=f"{lab} ({ms})")
        d = getattr(la, "data", None)
        if d is not None:
            # the same loop on the measured FRF (docs/model.md#robustness-on-the-data)
            fd = d.w_rad_s / (2 * math.pi)
            keep = fd >= f[0]
            ax.loglog(fd[keep], np.abs(d.S[keep]), lw=0.9, ls="--", color=_color(lab, i),
                      label=f"{lab} on the data (Ms = {d.ms:.3g})")
    for j, fz in enumerate(sorted(set(float(x) for x in scenario_freqs_hz))):
        ax.axvline(fz, color="0.4", ls=":", lw=0.9, label="scenario frequencies" if j == 0 else None)
    if ms_limit is not None:
        ax.axhline(ms_limit, color="k", ls="--", lw=0.8, label=f"Ms limit {ms_limit:g}")
    ax.axhline(1.0, color="0.6", lw=0.6)
    ax.set_xlabel("frequency (Hz)")
    ax.set_ylabel("|S|  (residual / beam disturbance)")
    ax.set_title("sensitivity of the linear part of each loop (dashed: on the measured FRF)", fontsize=10)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    return _png(fig, plt, dpi)
