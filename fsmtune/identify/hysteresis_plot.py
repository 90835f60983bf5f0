"""Plot of a hysteresis identification: the measured loops with both models, and their error.

``fsmtune hysteresis --plot`` writes it. matplotlib is imported inside the function (Agg
backend), so importing this module stays fast. (The report draws its own variant,
:func:`fsmtune.report.figures.hysteresis_figure`.)
"""
from __future__ import annotations

import io

__all__ = ["plot_loops"]


def plot_loops(ts, fit, lag: int = 0) -> bytes:
    """PNG of the measured loops with both models' predictions (matplotlib, Agg backend).

    Left: output against input, measured and as each model predicts it (with its NRMSE);
    right: measured minus model over time (docs/cli.md#hysteresis, ``--plot``).

    Parameters
    ----------
    ts : fsmtune.data.timeseries.TimeSeries
        The ``time_s,input,output`` loop log as read (docs/formats.md#time-series-csv), before
        any lag is removed; its units label the axes.
    fit : fsmtune.identify.hysteresis.HysteresisFit
        Both models fitted to that log (:func:`fsmtune.identify.hysteresis.identify_hysteresis`,
        docs/model.md#hysteresis), in the log's units.
    lag : int
        Samples by which the sensor reads late (``--output-lag``; default 0), removed from
        ``ts`` before plotting (:meth:`~fsmtune.data.timeseries.TimeSeries.with_output_lag`).
        Give the lag the fit was made with (``fit.output_lag_samples``).

    Returns
    -------
    bytes
        The PNG (11 x 4.5 in at 120 dpi).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    import numpy as np

    u, y = np.array(ts.input, dtype=float), np.array(ts.output, dtype=float)
    # the fit's masked glitch samples are drawn as their neighbours' interpolation: one 1e20
    # sample would otherwise set the axes (and the model's path through it)
    good = np.ones(u.size, dtype=bool)
    for m in getattr(fit, "masked_rows", ()):
        k = int(m["sample"]) - 1
        if 0 <= k < u.size:
            good[k] = False
    if not good.all() and good.sum() >= 2:
        idx = np.arange(u.size)
        u = np.where(good, u, np.interp(idx, idx[good], u[good]))
        y = np.where(good, y, np.interp(idx, idx[good], y[good]))
    lag = int(lag)
    if lag:
        u, y = u[:-lag], y[lag:]
    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(11, 4.5))
    ax.plot(u, y, ".", ms=1.5, color="0.6", label="measured")
    ax.plot(u, fit.predict(u, "bouc-wen"), "-", lw=0.8, color="C0",
            label=f"Bouc–Wen ({fit.bw_nrmse_pct:.2f} %)")
    ax.plot(u, fit.predict(u, "pi"), "--", lw=0.8, color="C3",
            label=f"Prandtl–Ishlinskii ({fit.pi_nrmse_pct:.2f} %)")
    iu = f" [{ts.input_unit}]" if ts.input_unit else ""
    ou = f" [{ts.output_unit}]" if ts.output_unit else ""
    ax.set_xlabel("input" + iu)
    ax.set_ylabel("output" + ou)
    ax.set_title(f"loops; max width {fit.max_width_pct:.1f} % of p-p")
    ax.legend(loc="upper left", fontsize=8)
    ax.grid(alpha=0.3)
    t = ts.time_s
    ax2.plot(t, y - fit.predict(u, "bouc-wen"), lw=0.6, color="C0", label="Bouc–Wen")
    ax2.plot(t, y - fit.predict(u, "pi"), lw=0.6, color="C3", alpha=0.7,
             label="Prandtl–Ishlinskii")
    ax2.set_xlabel("time [s]")
    ax2.set_ylabel("measured − model" + ou)
    ax2.set_title("model error")
    ax2.legend(fontsize=8)
    ax2.grid(alpha=0.3)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=120)
    plt.close(fig)
    return buf.getvalue()
