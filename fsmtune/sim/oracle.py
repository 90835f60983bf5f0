"""The NumPy oracle: a plain per-sample Python loop over :func:`fsmtune.sim.loop.step`.

Slow (tens of thousands of steps per second) and obviously correct; the CasADi graph of
:mod:`fsmtune.sim.graph` and the firmware C are tested against it.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..controllers import base
from ..controllers.ilc import ilc_gains, ilc_update, learning_arch
from .loop import DIVERGENCE_FACTOR, OUTPUTS, ScenarioData, init_state, step, trial_length

__all__ = ["RawRun", "trial_plan", "run_numpy"]


@dataclass
class RawRun:
    """Outputs of one scenario run: ``out`` has shape ``(len(OUTPUTS) + nc, n)``; ``c_trials``
    the ILC correction used in each trial (list of arrays), ``diverged`` a flag."""

    out: np.ndarray
    diverged: bool
    c_trials: list = field(default_factory=list)


def trial_plan(n, N):
    """Start indices and lengths of the ILC trials of an ``n``-sample run.

    Parameters
    ----------
    n : int
        Samples of the run.
    N : int
        Trial length (samples, positive).

    Returns
    -------
    list of (int, int)
        ``(start, length)`` of each trial, back to back from 0; the last one is shorter than
        ``N`` when ``N`` does not divide ``n`` (it runs without a learning update).
    """
    starts = list(range(0, n, N))
    return [(s, min(N, n - s)) for s in starts]


def run_numpy(plant, ps, sd: ScenarioData, hysteresis=None) -> RawRun:
    """The oracle: a plain Python loop over :func:`step` with numpy floats.

    Stops at the first sample whose |e| is non-finite or beyond ``DIVERGENCE_FACTOR·scale``;
    the remaining outputs are NaN and ``diverged`` is set. A learning set updates its
    correction after every whole trial (docs/controllers.md#ilc-timing).

    Parameters
    ----------
    plant : PlantModel
        Not read: the plant is already discretised in ``sd.disc``.
    ps : ParamSet
        The controller; its gains are derived once (``law.derive``).
    sd : ScenarioData
        The scenario's data and plant discretisation (:func:`~fsmtune.sim.loop.scenario_data`).
    hysteresis : object, optional
        Hysteresis model in front of the plant (see :func:`~fsmtune.sim.loop.step`).

    Returns
    -------
    RawRun
    """
    law = ps.law
    g = law.derive(base.NUMPY, ps, dict(ps.gains))
    sc = sd.scenario
    D = sc.delay_frames
    arch = learning_arch(ps)
    ilc = arch is not None
    z = list(init_state(law, ps, sd.disc, D, hysteresis))
    nc = law.state_size(ps)
    n = sd.n
    out = np.full((len(OUTPUTS) + nc, n), np.nan)
    limit = DIVERGENCE_FACTOR * sd.scale
    N = trial_length(ps, sc) if ilc else 0
    if ilc and N <= 0:
        raise ValueError(f"scenario {sc.name!r} has no ILC trial length (not periodic in samples)")
    c = np.zeros(N) if ilc else None
    c1 = c.copy() if ilc else None
    update = ilc_update
    if ilc:
        g = ilc_gains(base.NUMPY, ps, g)
    c_trials = []
    plan = trial_plan(n, N) if ilc else [(0, n)]
    diverged = False
    with np.errstate(all="ignore"):
        for j, (s0, L) in enumerate(plan, start=1):
            if ilc:
                c_trials.append(c.copy())
            for t in range(L):
                k = s0 + t
                ck = float(c[(t + 1) % N]) if ilc else 0.0
                z, o = step(base.NUMPY, law, ps, g, sd.disc, sc.topology, D, z, sd.data[:, k], ck,
                            arch, hysteresis)
                z = [float(v) for v in z]
                out[:, k] = [float(v) for v in o]
                if not (abs(out[0, k]) <= limit):
                    diverged = True
                    break
            if diverged:
                break
            if ilc and L == N:
                e_seen = out[1, s0:s0 + N]
                c = np.asarray(update(base.NUMPY, ps, g, c, c1, e_seen.copy(), j), dtype=float)
    return RawRun(out, diverged, c_trials)

