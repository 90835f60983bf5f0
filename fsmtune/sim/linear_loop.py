"""The linear part of the sampled loop as one discrete state space (docs/model.md#the-linear-part).

The controller's linear part (:func:`fsmtune.controllers.base.linearize_law`, inputs
``[r, y, u_ff]``), the exact ZOH plant (:func:`fsmtune.sim.discretise.plant_ss`) and the
``D``-frame delay line of the camera, connected in the timing convention of
:mod:`fsmtune.sim.loop` into a loop with inputs ``[w, r, c]`` (beam disturbance, reference,
ILC correction) and outputs ``[y_true, y_seen, u]``. The loop analysis
(:mod:`fsmtune.sim.analysis`, which re-exports both functions), the tuner's linear checks and
the ILC norm all work on this one realisation. :class:`ClosedLoopStack` builds the same
matrices for many controllers on fixed plants (the tuner's nominal loop and robustness
variants), with the controller-free part prepared once.
"""
from __future__ import annotations

import math

import numpy as np

from ..controllers.base import ParamSet, linearize_law
from ..controllers.ilc import learning_arch
from .discretise import plant_ss

__all__ = ["closed_loop_ss", "assemble_closed_loop", "ClosedLoopStack"]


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


class ClosedLoopStack:
    """:func:`assemble_closed_loop` for many controllers on fixed plants and delays.

    Everything that does not depend on the controller (plant blocks, delay line, output rows)
    is built once; the (plant, delay) pairs are assembled together as one stack along a
    leading axis, so a robustness check over several variants is a handful of array
    operations. The arithmetic is that of :func:`assemble_closed_loop`, operation for
    operation, so the matrices are equal to its to the last bit.

    Parameters
    ----------
    loops : sequence of (tuple of numpy.ndarray, int)
        The pairs ``((Ap, Bp, Cp), Dn)``: a discrete plant (:func:`fsmtune.sim.discretise.plant_ss`,
        further entries ignored) and its frames of measurement delay. All must have the same
        number of plant states and the same ``Dn``.
    nc : int
        States of the controller's linear part.
    arch : {'serial', 'parallel'}
        Where the ILC correction enters (as for :func:`assemble_closed_loop`).
    """

    def __init__(self, loops, nc: int, arch: str = "serial"):
        loops = list(loops)
        Dn = int(loops[0][1])
        Ap = np.stack([np.asarray(p[0], dtype=float) for p, _ in loops])
        Bp = np.stack([np.asarray(p[1], dtype=float)[:, 0] for p, _ in loops])
        Cp = np.stack([np.asarray(p[2], dtype=float)[0] for p, _ in loops])
        if any(int(d) != Dn for _, d in loops) or Ap.ndim != 3:
            raise ValueError("ClosedLoopStack: every loop needs the same plant size and delay")
        m, npl = Ap.shape[0], Ap.shape[1]
        n = nc + npl + Dn
        self.nc, self.n, self.Dn, self.size = int(nc), n, Dn, m
        self._ic, self._ip = slice(0, nc), slice(nc, nc + npl)
        ys_x = np.zeros((m, n))
        ys_u = np.zeros(3)
        if Dn:
            ys_x[:, nc + npl] = 1.0
        else:
            ys_x[:, self._ip] = Cp
            ys_u[0] = 1.0
        self._ys_x, self._ys_u = ys_x, ys_u
        self._rc_u = np.array([0.0, 1.0, 1.0 if arch == "serial" else 0.0])
        self._ff_u = np.array([0.0, 0.0, 1.0 if arch == "parallel" else 0.0])
        self._Bp = Bp
        A0 = np.zeros((m, n, n))
        A0[:, self._ip, self._ip] += Ap
        B0 = np.zeros((m, n, 3))
        if Dn:
            for i in range(Dn - 1):
                A0[:, nc + npl + i, nc + npl + i + 1] = 1.0
            A0[:, n - 1, self._ip] = Cp
            B0[:, n - 1, 0] = 1.0
        C0 = np.zeros((m, 3, n))
        D0 = np.zeros((m, 3, 3))
        C0[:, 0, self._ip] = Cp
        D0[:, 0, 0] = 1.0
        C0[:, 1] = ys_x
        D0[:, 1] = ys_u
        self._A0, self._B0, self._C0, self._D0 = A0, B0, C0, D0

    def __call__(self, ctrl):
        """The closed loops ``(A, B, C, D)`` of every pair with the controller ``ctrl``
        (``(Ac, Bc, Cc, Dc)``, inputs ``[r, y, u_ff]``), stacked: shapes ``(m, n, n)``,
        ``(m, n, 3)``, ``(m, 3, n)``, ``(m, 3, 3)``; each entry as :func:`assemble_closed_loop`."""
        Ac, Bc, Cc, Dc = ctrl
        ic, ip = self._ic, self._ip
        ys_x, ys_u, rc_u, ff_u = self._ys_x, self._ys_u, self._rc_u, self._ff_u
        u_x = np.zeros_like(ys_x)
        u_x[:, ic] = Cc[0]
        u_x += Dc[0, 1] * ys_x
        u_u = Dc[0, 0] * rc_u + Dc[0, 1] * ys_u + Dc[0, 2] * ff_u
        A = self._A0.copy()
        B = self._B0.copy()
        # the rows of the delay line in B are set after the plant rows in assemble_closed_loop;
        # here they are in B0 already and the controller/plant rows below do not touch them
        A[:, ic, ic] += Ac
        A[:, ic, :] += Bc[None, :, 1, None] * ys_x[:, None, :]
        B[:, ic, :] += (np.outer(Bc[:, 0], rc_u) + np.outer(Bc[:, 1], ys_u)
                        + np.outer(Bc[:, 2], ff_u))[None]
        A[:, ip, :] += self._Bp[:, :, None] * u_x[:, None, :]
        B[:, ip, :] += self._Bp[:, :, None] * u_u[None, None, :]
        C = self._C0.copy()
        D = self._D0.copy()
        C[:, 2] = u_x
        D[:, 2] = u_u
        return A, B, C, D
