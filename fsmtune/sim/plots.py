"""Plots of a :class:`~fsmtune.sim.simulate.SimResult` (matplotlib, Agg, imported lazily).

Per scenario ``<name>.png``: the measurement the controller saw and the true error, the
saturated command, and the controller's internal estimates (TD and ESO states for the ADRC
kinds: ``v1``, ``z1`` against the measurement; ``z2``; ``z3``, the total-disturbance estimate;
other kinds: their state). For ILC ``<name>-ilc.png``: RMS error per trial (log scale).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

__all__ = ["plot_simulation"]


def _state_names(ps, n):
    law = ps.law if ps is not None else None
    if law is not None and hasattr(law, "state_names"):
        names = list(law.state_names(ps))
        if len(names) == n:
            return names
    return [f"x{i}" for i in range(n)]


def plot_simulation(result, out_dir, ps=None, units=("V", "µrad")) -> list:
    """Write the figures of ``result`` into ``out_dir``; returns the written paths.

    Parameters
    ----------
    result : SimResult
        With its time series (as returned by :func:`~fsmtune.sim.simulate.simulate`).
    out_dir : path
        Created if missing. Each figure is written atomically.
    ps : ParamSet, optional
        Names the controller states in the legend.
    units : (input unit, output unit)
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .._io import atomic_write_bytes
    import io

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    uin, uout = units
    written = []

    def save(fig, name):
        buf = io.BytesIO()
        fig.savefig(buf, format="png", dpi=110)
        plt.close(fig)
        written.append(atomic_write_bytes(out_dir / name, buf.getvalue()))

    for s in result.scenarios:
        if s.t is None:
            continue
        save(_scenario_figure(plt, s, ps, uin, uout), f"{s.name}.png")
        if s.trial_rmse:
            save(_trial_figure(plt, s, uout), f"{s.name}-ilc.png")
    return written


def _scenario_figure(plt, s, ps, uin, uout):
    """The three panels of one scenario: the measurement seen and the true error, the saturated
    command, the controller's estimates (``v1``/``z1`` and ``z3`` on a second axis for the ADRC
    kinds, else the first four states)."""
    t = s.t
    fin = np.isfinite(s.e)
    xs = s.x_ctrl if s.x_ctrl is not None else np.zeros((0, len(t)))
    names = _state_names(ps, xs.shape[0])
    fig, axes = plt.subplots(3, 1, figsize=(9, 8), sharex=True)
    ax = axes[0]
    ax.plot(t[fin], s.y_seen[fin], lw=0.7, label="measurement seen by the controller")
    ax.plot(t[fin], s.e[fin], lw=0.7, label="true error e (r − x, or −residual for ccd)")
    ax.set_ylabel(uout)
    title = f"{s.name}: rmse {s.rmse:.3g} {uout}, max {s.max_abs:.3g}" if not s.diverged \
        else f"{s.name}: diverged"
    ax.set_title(title)
    ax.legend(loc="upper right", fontsize=8)
    axes[1].plot(t[fin], s.u[fin], lw=0.7, color="C2")
    axes[1].set_ylabel(f"u [{uin}]")
    ax = axes[2]
    shown = False
    for i, nm in enumerate(names):
        if nm.startswith("ubuf"):
            continue
        row = xs[i]
        if nm in ("v1", "z1"):
            ax.plot(t[fin], row[fin], lw=0.7, label=nm)
            shown = True
    if not shown:
        for i, nm in enumerate(names[:4]):
            ax.plot(t[fin], xs[i][fin], lw=0.7, label=nm)
    ax.set_ylabel("estimates")
    if "z3" in names:
        ax2 = ax.twinx()
        i = names.index("z3")
        ax2.plot(t[fin], xs[i][fin], lw=0.7, color="C3", label="z3 (total disturbance)")
        ax2.legend(loc="lower right", fontsize=8)
    if names:
        ax.legend(loc="upper right", fontsize=8)
    axes[2].set_xlabel("t [s]")
    fig.tight_layout()
    return fig


def _trial_figure(plt, s, uout):
    """RMS error per ILC trial of one scenario (log scale), with its lifted norm in the title."""
    fig, ax = plt.subplots(figsize=(7, 4))
    tr = np.array([v if np.isfinite(v) else np.nan for v in s.trial_rmse])
    ax.semilogy(np.arange(1, len(tr) + 1), tr, "o-", ms=3)
    ax.set_xlabel("ILC trial")
    ax.set_ylabel(f"RMS error per trial [{uout}]")
    if s.ilc_convergence_norm is not None:
        ax.set_title(f"{s.name}: lifted norm ‖Q(I−LG)‖ = {s.ilc_convergence_norm:.3g}")
    ax.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    return fig
