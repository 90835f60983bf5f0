"""The linear part of the sampled loop as one discrete state space (docs/model.md#the-linear-part).

The controller's linear part (:func:`fsmtune.controllers.base.linearize_law`, inputs
``[r, y, u_ff]``), the exact ZOH plant (:func:`fsmtune.sim.discretise.plant_ss`) and the
``D``-frame delay line of the camera, connected in the timing convention of
:mod:`fsmtune.sim.loop` into a loop with inputs ``[w, r, c]`` (beam disturbance, reference,
ILC correction) and outputs ``[y_true, y_seen, u]``. The loop analysis
(:mod:`fsmtune.sim.analysis`, which re-exports both functions), the tuner's linear checks and
the ILC norm all work on this one realisation.
"""
from __future__ import annotations

import math

import numpy as np

from ..controllers.base import ParamSet, linearize_law
from ..controllers.ilc import learning_arch
from .discretise import plant_ss

__all__ = ["closed_loop_ss", "assemble_closed_loop"]


def closed_loop_ss(plant, ps: ParamSet, delay_frames=None, ts_s=None, gains=None):
    """The linear closed loop as discrete state space, inputs ``[w, r, c]``, outputs
    ``[y_true, y_seen, u]``, in the convention of :func:`fsmtune.sim.loop.step` (``ccd``
    topology: ``y_true = x + w``; ``c`` is the ILC correction, routed as ``ps`` says;
    docs/model.md#the-linear-part).

    Parameters
    ----------
    plant : PlantModel
        The plant, discretised exactly (ZOH) at ``ts_s``, its own ``delay_s`` included.
    ps : ParamSet
        The controller as designed (its own ``delay_frames``), linearised at its initial state
        with the saturation inactive; its ILC architecture routes ``c`` (``serial`` when it does
        not learn).
    delay_frames : int, optional
        The loop's camera delay in periods (default ``ps.delay_frames``); it may differ from
        the design delay (a scenario's delay, the ``delay +1 frame`` variant).
    ts_s : float, optional
        The period of controller and plant (s; default ``ps.ts_s``).
    gains : mapping of str to float, optional
        Gains to linearise at instead of ``ps.gains``.

    Returns
    -------
    (A, B, C, D) : numpy.ndarray
        ``A`` (n×n), ``B`` (n×3), ``C`` (3×n), ``D`` (3×3); the state is the controller's,
        then the plant's, then the delay line.
    """
    ts = ps.ts_s if ts_s is None else ts_s
    Dn = ps.delay_frames if delay_frames is None else int(delay_frames)
    psl = ParamSet(ps.controller, ts, ps.delay_frames, math.inf, ps.gains, ps.options)
    ctrl = linearize_law(psl, gains)
    Ap, Bp, Cp, _ = plant_ss(plant, ts)
    return assemble_closed_loop(ctrl, (Ap, Bp, Cp), Dn, learning_arch(ps) or "serial")


def assemble_closed_loop(ctrl, plant_ss, Dn: int, arch: str = "serial"):
    """Connect controller, plant and delay line into the closed loop of :func:`closed_loop_ss`.

    Inputs ``[w, r, c]``, outputs ``[y_true, y_seen, u]``. Pure numpy, so the tuner's fast
    linear checks (:class:`fsmtune.tune.constraints.LinearChecks`) call it too.

    Parameters
    ----------
    ctrl : tuple of numpy.ndarray
        The controller's linear part ``(Ac, Bc, Cc, Dc)`` with inputs ``[r, y, u_ff]`` and one
        output ``u`` (:func:`fsmtune.controllers.base.linearize_law`).
    plant_ss : tuple of numpy.ndarray
        The discrete plant ``(Ap, Bp, Cp)`` (further entries are ignored), input ``u``, output
        the position ``x`` (:func:`fsmtune.sim.discretise.plant_ss`).
    Dn : int
        Frames of measurement delay (the delay line between ``y_meas`` and ``y_seen``).
    arch : {'serial', 'parallel'}
        Where the ILC correction ``c`` enters: ``serial`` added to the reference,
        ``parallel`` as the controller's ``u_ff`` (at the plant input).

    Returns
    -------
    (A, B, C, D) : numpy.ndarray
        As for :func:`closed_loop_ss`.
    """
    Ac, Bc, Cc, Dc = ctrl
    Ap, Bp, Cp = plant_ss[:3]
    nc, npl = Ac.shape[0], Ap.shape[0]
    n = nc + npl + Dn
    ic, ip = slice(0, nc), slice(nc, nc + npl)
    # measurement y_meas = Cp·xp + w; delay line y_seen = buf[0] (or y_meas when Dn = 0)
    # controller input vector [r_ctrl, y_seen, u_ff]
    A = np.zeros((n, n))
    B = np.zeros((n, 3))
    # helper rows: y_seen as a row over (state, input)
    ys_x = np.zeros(n)
    ys_u = np.zeros(3)
    if Dn:
        ys_x[nc + npl] = 1.0
    else:
        ys_x[ip] = Cp[0]
        ys_u[0] = 1.0
    rc_u = np.array([0.0, 1.0, 1.0 if arch == "serial" else 0.0])
    ff_u = np.array([0.0, 0.0, 1.0 if arch == "parallel" else 0.0])
    # u = Cc·xc + Dc·[r_ctrl, y_seen, u_ff]
    u_x = np.zeros(n)
    u_x[ic] = Cc[0]
    u_x += Dc[0, 1] * ys_x
    u_u = Dc[0, 0] * rc_u + Dc[0, 1] * ys_u + Dc[0, 2] * ff_u
    # controller state
    A[ic, ic] += Ac
    A[ic, :] += np.outer(Bc[:, 1], ys_x)
    B[ic, :] += np.outer(Bc[:, 0], rc_u) + np.outer(Bc[:, 1], ys_u) + np.outer(Bc[:, 2], ff_u)
    # plant
    A[ip, ip] += Ap
    A[ip, :] += np.outer(Bp[:, 0], u_x)
    B[ip, :] += np.outer(Bp[:, 0], u_u)
    # delay line: buf <- buf[1:] + [y_meas]
    if Dn:
        for i in range(Dn - 1):
            A[nc + npl + i, nc + npl + i + 1] = 1.0
        A[n - 1, ip] = Cp[0]
        B[n - 1, 0] = 1.0
    C = np.zeros((3, n))
    D = np.zeros((3, 3))
    C[0, ip] = Cp[0]
    D[0, 0] = 1.0
    C[1] = ys_x
    D[1] = ys_u
    C[2] = u_x
    D[2] = u_u
    return A, B, C, D
