"""The sampled closed loop, written once as an ops-generic step (docs/model.md#the-sampled-loop).

Sampling convention (docs/model.md#timing-convention; the one the reference results of
docs/model.md#reference-results were reproduced with)
-------------------------------------------------------------------------------------------
At each sample instant ``t_k = k·Ts``:

1. the sensor samples the plant *at* ``t_k``: ``y_k = x(t_k)`` (``tracking``) or
   ``y_k = x(t_k) + w(t_k)`` (``ccd``), plus noise ``n_k`` (data, seeded);
2. the measurement goes through a delay line of ``delay_frames`` periods: the controller called
   at ``t_k`` sees ``y_{k−D}`` (zeros before the first frame arrives);
3. the controller computes the saturated command ``u_k`` from ``r_k`` and ``y_{k−D}``
   (serial ILC adds its correction to ``r_k``; parallel ILC passes it as ``u_ff``);
4. the hysteresis model (if any) maps ``u_k`` to the plant input ``v_k``;
5. ``v_k`` is held over ``[t_k, t_{k+1})`` and the plant is integrated *exactly* (matrix
   exponential), the input disturbance ``d`` with ``substeps`` piecewise-constant sub-steps
   (midpoint values) inside the period. A plant delay ``delay_s`` (from identification) is
   discretised exactly as a fractional input delay.

So a command computed at ``t_k`` first shows in ``x(t_{k+1})`` and reaches the controller at
``t_{k+1+D}``: with ``delay_frames = 1`` the loop has two periods of delay from command to
measurement (ZOH + camera frame). The metric error is the true error at the sample instants,
``e_k = r_k − x(t_k)`` (``tracking``) or ``e_k = −(x(t_k) + w(t_k))`` (``ccd``), without noise.

Implementations
---------------
* :func:`step` — the loop of one period, for any ``ops`` (numpy or CasADi).
* :func:`fsmtune.sim.oracle.run_numpy` — a plain Python loop over :func:`step` with numpy
  floats: the oracle.
* :func:`fsmtune.sim.graph.build_closed_loop` — the fast path: a CasADi ``Function`` of one
  step, rolled with ``mapaccum``, mapped over scenarios, ILC trials unrolled; optionally
  JIT-compiled with gcc.

ILC (eq. 29; docs/controllers.md#ilc-timing, docs/controllers.md#ilc-update)
-------------------------------------------------------------------------------
Trials of ``N = trial_length(ps, scenario)`` samples run back to back from ``t = 0``. The
controller call at in-trial sample ``t`` uses the correction ``c[(t+1) mod N]`` (the correction
is indexed by the sample at which its effect on the plant starts). Between trials ``c`` is
updated as one vector operation with the kind's ``ilc_update(ops, ps, g, c_j, c_1, e_j, j)``
from the error the controller saw, ``e_seen = r − y_{k−D}``. ILC is active when the ParamSet
learns (option ``ilc``, on by default for ``improved-adrc-ilc``); option ``ilc_arch``
(``parallel`` by default, or ``serial``) says where the correction enters
(:func:`fsmtune.controllers.ilc.learning_arch`).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .discretise import PlantDiscretisation, discretise_plant

__all__ = ["OUTPUTS", "DIVERGENCE_FACTOR", "ScenarioData", "scenario_data", "state_layout",
           "init_state", "step", "trial_length", "MAX_TRIAL_LEN"]

#: longest ILC trial (samples) derived from a scenario set when the set gives none: beyond,
#: the firmware's learning buffers stop being small; a longer trial must be asked for explicitly
MAX_TRIAL_LEN = 2000


def trial_length(ps, sc) -> int:
    """The ILC trial (samples) of parameter set ``ps`` on scenario ``sc``.

    The set's own ``ilc_trial_len`` when it has one (what its firmware runs, so the simulation
    and the prediction use exactly that trial), else the scenario's shortest whole number of
    periods (``sc.trial_len``, 0 when there is none)."""
    n = int(float(ps.gains.get("ilc_trial_len", 0.0) or 0.0))
    return n if n > 0 else int(sc.trial_len)

#: Rows of the per-sample output of :func:`step`, in order (the controller state follows).
OUTPUTS = ("e", "e_seen", "u", "y_seen", "v")

#: A run is *diverged* when any |e| exceeds this factor times the scenario's signal scale.
DIVERGENCE_FACTOR = 1e4


# --------------------------------------------------------------------------------------------
# scenario data (everything time-varying, supplied to the step as data)
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class ScenarioData:
    """Per-sample inputs of one scenario: rows ``r, w, n, d_0..d_{M−1}`` (``data``, shape
    ``(3 + M, n)``), the metric mask, the plant discretisation and the signal scale."""

    scenario: object
    data: np.ndarray
    mask: np.ndarray
    disc: PlantDiscretisation
    scale: float

    @property
    def n(self) -> int:
        return self.data.shape[1]


def scenario_data(plant, sc, seed: int = 0) -> ScenarioData:
    """Generate the seeded data of scenario ``sc`` for ``plant`` (noise drawn here, once).

    Parameters
    ----------
    plant : PlantModel
        The plant, discretised at the scenario's period with its sub-steps and
        state-feedback disturbance terms (:func:`~fsmtune.sim.discretise.discretise_plant`).
    sc : Scenario
        The run: reference, beam, noise, input disturbance, horizon and metric window.
    seed : int
        Run seed; the measurement noise is drawn from ``SeedSequence([seed, sc.seed, 1])``, the
        disturbance noise from ``[seed, sc.seed, 2]`` (docs/model.md#noise-and-seeds).

    Returns
    -------
    ScenarioData
        Rows ``r, w, n`` (output unit) and the disturbance sub-step values ``d_0..d_{M−1}``
        (output unit/s², at the sub-step midpoints), the metric mask, the discretisation and the
        signal scale ``max(max|r|, max|w|, noise_rms, 1e-6)`` of the divergence test.
    """
    n, ts, M = sc.n_samples, sc.ts_s, sc.n_substeps
    t = np.arange(n) * ts
    r = sc.reference_at(t)
    w = sc.beam_at(t)
    rng_meas = np.random.default_rng(np.random.SeedSequence([int(seed), int(sc.seed), 1]))
    rng_dist = np.random.default_rng(np.random.SeedSequence([int(seed), int(sc.seed), 2]))
    noise = rng_meas.normal(0.0, sc.noise_rms, n) if sc.noise_rms > 0 else np.zeros(n)
    # input disturbance at the sub-step midpoints
    tm = (t[:, None] + (np.arange(M)[None, :] + 0.5) * (ts / M))
    d = np.zeros((n, M))
    for s in sc.disturbance:
        d += s(tm)
    if sc.disturbance_noise > 0:
        nh = int(math.ceil(sc.duration_s / sc.disturbance_noise_hold_s)) + 2
        held = rng_dist.uniform(-sc.disturbance_noise, sc.disturbance_noise, nh)
        d += held[np.floor(tm / sc.disturbance_noise_hold_s + 1e-9).astype(int)]
    data = np.vstack([r, w, noise, d.T])
    disc = discretise_plant(plant, ts, M, sc.disturbance_x1, sc.disturbance_x2)
    scale = max(float(np.max(np.abs(r), initial=0.0)), float(np.max(np.abs(w), initial=0.0)),
                sc.noise_rms, 1e-6)
    return ScenarioData(sc, data, sc.metric_mask.copy(), disc, scale)


# --------------------------------------------------------------------------------------------
# the step
# --------------------------------------------------------------------------------------------
def state_layout(law, ps, disc: PlantDiscretisation, delay_frames: int, hysteresis=None):
    """Sizes of the loop state ``[plant, controller, hysteresis, y delay line, v buffer]``.

    Parameters
    ----------
    law : law object
        The controller law (``law.state_size(ps)`` states).
    ps : ParamSet
        Its parameter set.
    disc : PlantDiscretisation
        Gives the plant states (``disc.nx``, two per mode) and the buffer of past plant inputs
        (``disc.n_vbuf``, non-zero with a plant delay or feed-through).
    delay_frames : int
        Length of the measurement delay line (periods).
    hysteresis : object, optional
        Hysteresis model (its ``init_state()`` gives the size); ``None``: no states.

    Returns
    -------
    tuple of int
        ``(plant, controller, hysteresis, delay_frames, v buffer)``.
    """
    nc = law.state_size(ps)
    nh = 0 if hysteresis is None else len(np.asarray(hysteresis.init_state()))
    return disc.nx, nc, nh, int(delay_frames), disc.n_vbuf


def init_state(law, ps, disc, delay_frames, hysteresis=None) -> np.ndarray:
    """The loop state at ``t = 0``: plant at rest, the law's own initial state, the
    hysteresis model's initial state, an empty (zero) delay line and input buffer.

    Parameters
    ----------
    law : law object
        The controller law (``law.init_state(ps)``).
    ps : ParamSet
        Its parameter set.
    disc : PlantDiscretisation
        Gives the length of the buffer of past plant inputs.
    delay_frames : int
        Length of the measurement delay line (periods).
    hysteresis : object, optional
        Hysteresis model (``init_state()``); ``None``: none.

    Returns
    -------
    numpy.ndarray
        The state vector in the layout of :func:`state_layout`.
    """
    parts = [np.zeros(disc.nx), np.asarray(law.init_state(ps), dtype=float)]
    if hysteresis is not None:
        parts.append(np.asarray(hysteresis.init_state(), dtype=float))
    parts += [np.zeros(int(delay_frames)), np.zeros(disc.n_vbuf)]
    return np.concatenate(parts)


def step(ops, law, ps, g, disc: PlantDiscretisation, topology: str, delay_frames: int,
         z, dk, c=0.0, arch=None, hysteresis=None, coef=None):
    """One controller period of the closed loop (see the module docstring for the convention).

    Parameters
    ----------
    ops : ops namespace
        The math: :data:`fsmtune.controllers.base.NUMPY` or a
        :func:`~fsmtune.controllers.base.casadi_ops` namespace (then ``z``, ``dk``, ``c`` and
        ``g`` may be CasADi symbols).
    law : law object
        The controller law (``law.step(ops, ps, g, x, r, y, u_ff)``).
    ps : ParamSet
        Its parameter set (period, delay it was designed for, ``u_max``, options).
    g : dict
        Derived gains (``law.derive``; with the ILC constants when learning).
    disc : PlantDiscretisation
        The plant over one period (:func:`~fsmtune.sim.discretise.discretise_plant`).
    topology : {'tracking', 'ccd'}
        ``tracking``: the sensor sees ``x``; ``ccd``: it sees ``x + w``.
    delay_frames : int
        The loop's measurement delay (periods).
    z : sequence
        Loop state (see :func:`state_layout`).
    dk : sequence
        This sample's data ``[r, w, n, d_0..d_{M−1}]`` (output unit; ``d`` in output unit/s²).
    c : scalar
        ILC correction for this call (0 without ILC).
    arch : {None, 'serial', 'parallel'}
        Where ``c`` enters: added to ``r`` (``serial``), as ``u_ff`` (``parallel``), nowhere.
    hysteresis : object, optional
        Model in front of the plant with ``init_state()`` and
        ``step(ops, state, u_new) -> (state, v)`` (docs/model.md#hysteresis-in-the-loop);
        ``None``: ``v = u``.
    coef : object, optional
        The plant's coefficients ``Ad, G0, G1, Phi, feedthrough`` to use instead of ``disc``'s
        numbers (CasADi symbols: one step function then serves plants that differ only in
        them); which terms act still follows ``disc``.

    Returns
    -------
    z_next : list of scalars
    out : list of scalars
        ``[e, e_seen, u, y_seen, v, *controller_state]`` (:data:`OUTPUTS`).
    """
    nx, nc, nh, D, nvb = state_layout(law, ps, disc, delay_frames, hysteresis)
    xp, xc, xh, ybuf, vbuf = _split_state(z, nx, nc, nh, D, nvb)
    r, w, noise = dk[0], dk[1], dk[2]
    M = disc.substeps
    d = [dk[3 + j] for j in range(M)]

    x_out = _plant_output(disc, xp, vbuf, coef)
    y_true = x_out + w if topology == "ccd" else x_out
    y_meas = y_true + noise
    if D > 0:
        y_seen = ybuf[0]
        ybuf_next = ybuf[1:] + [y_meas]
    else:
        y_seen = y_meas
        ybuf_next = []
    if arch == "serial":
        xc_next, u = law.step(ops, ps, g, xc, r + c, y_seen, 0.0)
    elif arch == "parallel":
        xc_next, u = law.step(ops, ps, g, xc, r, y_seen, c)
    else:
        xc_next, u = law.step(ops, ps, g, xc, r, y_seen, 0.0)
    if hysteresis is not None:
        xh_next, v = hysteresis.step(ops, xh, u)
        xh_next = list(xh_next)
    else:
        xh_next, v = [], u
    xp_next, vbuf_next = _plant_step(disc, xp, v, vbuf, d, coef)
    z_next = xp_next + list(xc_next) + xh_next + ybuf_next + vbuf_next
    out = [r - y_true, r - y_seen, u, y_seen, v] + list(xc_next)
    return z_next, out


def _split_state(z, nx, nc, nh, D, nvb):
    """The loop state ``z`` as its parts ``(plant, controller, hysteresis, y delay line,
    v buffer)``, lists of the given sizes (:func:`state_layout`)."""
    xp = [z[j] for j in range(nx)]
    i = nx
    xc = [z[i + j] for j in range(nc)]
    i += nc
    xh = [z[i + j] for j in range(nh)]
    i += nh
    ybuf = [z[i + j] for j in range(D)]
    i += D
    vbuf = [z[i + j] for j in range(nvb)]
    return xp, xc, xh, ybuf, vbuf


def _plant_output(disc: PlantDiscretisation, xp, vbuf, coef=None):
    """The plant's output at ``t_k``: ``C·x`` (the modes' positions) plus the feed-through of
    the input held just before ``t_k − τ`` (``v_{k−m−1}``, in the buffer)."""
    y = xp[0]
    for j in range(2, disc.nx, 2):
        y = y + xp[j]
    if disc.feedthrough:
        y = y + (float(disc.feedthrough) if coef is None else coef.feedthrough) * vbuf[disc.m]
    return y


def _plant_step(disc: PlantDiscretisation, xp, v, vbuf, d, coef=None):
    """One period of the exact ZOH plant: ``(x_next, v buffer next)`` from the plant state
    ``xp``, this sample's plant input ``v``, the buffer of past inputs ``vbuf`` (``v_{k−1}``
    first) and the disturbance sub-step values ``d``; only the terms of
    :attr:`PlantDiscretisation.terms`, with ``coef``'s coefficients (see :func:`step`) when
    given."""
    nvb = disc.n_vbuf
    M = disc.substeps
    # plant input after the plant's own delay: v_{k-m} and v_{k-m-1}
    if nvb:
        hist = [v] + vbuf  # hist[i] = v_{k-i}
        v0, v1 = hist[disc.m], hist[disc.m + 1]
        vbuf_next = hist[:nvb]
    else:
        v0, v1 = v, 0.0
        vbuf_next = []
    Ad, G0, G1, Phi = disc.Ad, disc.G0, disc.G1, disc.Phi
    if coef is None:
        def num(a):  # a Python float: a constant of a CasADi graph
            return float(a)
    else:
        Ad, G0, G1, Phi = coef.Ad, coef.G0, coef.G1, coef.Phi

        def num(a):
            return a
    on = disc.term_sets
    on_ad, on_g1, on_phi = on["Ad"], on["G1"], on["Phi"]
    xp_next = []
    nx = disc.nx
    for row in range(nx):
        acc = None
        for col in range(nx):
            if (row, col) in on_ad:
                t = num(Ad[row, col]) * xp[col]
                acc = t if acc is None else acc + t
        acc = num(G0[row]) * v0 if acc is None else acc + num(G0[row]) * v0
        if row in on_g1:
            acc = acc + num(G1[row]) * v1
        for j in range(M):
            if (row, j) in on_phi:
                acc = acc + num(Phi[row, j]) * d[j]
        xp_next.append(acc)
    return xp_next, vbuf_next
