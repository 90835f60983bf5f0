"""Linear analysis of the sampled loop: sensitivity, margins, predicted rejection, ILC norm.

The *linear part* of the loop (CONTROL.md "Robustness"): the controller law linearised at its
initial state with the switching and fractional terms dropped (``casadi_ops(linear_part=True)``,
saturation inactive), the exact ZOH plant (with its own delay, if any) and ``delay_frames`` of
camera delay, in the sampling convention of :mod:`fsmtune.tune.loop`. With ``C_y(z)`` the
controller's transfer from measurement to command and ``P(z)`` the plant from command to the
sampled position::

    L(z) = −C_y(z)·P(z)·z^(−D),   S = 1/(1 + L),   T = L/(1 + L)

``S`` is the map from the beam disturbance ``w`` to the residual the camera sees (``ccd``), so
``|S(e^{jωTs})|`` at a disturbance frequency is the predicted rejection, and
``Ms = max_ω |S|`` the sensitivity peak the tuner constrains (``Ms ≤ 2``).

For ILC, the lifted map ``G`` from the learned signal to the error the controller sees is the
closed-loop impulse response from the correction input of the loop step (``u_ff`` for
``parallel``: process sensitivity; added to ``r`` for ``serial``: complementary sensitivity) to
the delayed measurement, folded modulo the trial length; the controllers' ILC module turns it
into ``‖Q·(I − L·G)‖₂``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..controllers import base
from ..controllers.base import ParamSet

__all__ = ["LoopAnalysis", "assemble_closed_loop", "analyse_loop", "sensitivity_peak", "linearize_controller",
           "closed_loop_ss", "ilc_impulse", "ilc_norm"]


def _linear_ps(ps: ParamSet, delay_frames=None, ts_s=None) -> ParamSet:
    return ParamSet(ps.controller, ps.ts_s if ts_s is None else ts_s,
                    ps.delay_frames if delay_frames is None else delay_frames, math.inf,
                    ps.gains, ps.options)


def linearize_controller(ps: ParamSet, gains=None):
    """``(A, B, C, D)`` of the law's linear part with inputs ``[r, y, u_ff]``.

    Same construction as ``base.linearize_law`` (Jacobians at the initial state, zero inputs,
    ``linear_part`` ops, no saturation) with the feed-forward input added, which parallel ILC
    needs."""
    import casadi as ca

    law = ps.law
    psl = _linear_ps(ps)
    ops = base.casadi_ops(linear_part=True)
    g = law.derive(ops, psl, dict(ps.gains) if gains is None else gains)
    n = law.state_size(psl)
    x = ca.SX.sym("x", n)
    w = ca.SX.sym("w", 3)
    xn, u = law.step(ops, psl, g, [x[i] for i in range(n)], w[0], w[1], w[2])
    xn = ca.vertcat(*xn)
    f = ca.Function("lin", [x, w], [ca.jacobian(xn, x), ca.jacobian(xn, w), ca.jacobian(u, x),
                                    ca.jacobian(u, w)])
    x0 = np.asarray(law.init_state(psl), dtype=float)
    A, B, C, D = (np.array(m, dtype=float) for m in f(x0, np.zeros(3)))
    return A.reshape(n, n), B.reshape(n, 3), C.reshape(1, n), D.reshape(1, 3)


def _plant_ss(plant, ts_s):
    """Discrete plant ``v → x(t_k)`` (exact ZOH, plant delay as extra input-buffer states)."""
    from .loop import discretise_plant

    disc = discretise_plant(plant, ts_s)
    nvb = disc.n_vbuf
    n = 2 + nvb
    A = np.zeros((n, n))
    B = np.zeros((n, 1))
    A[:2, :2] = disc.Ad
    if nvb:
        # buffer holds v_{k-1}..v_{k-nvb}; hist[i] = v_{k-i}; plant uses hist[m], hist[m+1]
        def col(i):  # column of v_{k-i}: i = 0 is the input
            return None if i == 0 else 2 + i - 1
        for i, G in ((disc.m, disc.G0), (disc.m + 1, disc.G1)):
            if col(i) is None:
                B[:2, 0] += G
            else:
                A[:2, col(i)] += G
        B[2, 0] = 1.0
        for i in range(1, nvb):
            A[2 + i, 2 + i - 1] = 1.0
    else:
        B[:2, 0] = disc.G0
    C = np.zeros((1, n))
    C[0, 0] = 1.0
    return A, B, C, np.zeros((1, 1))


def closed_loop_ss(plant, ps: ParamSet, delay_frames=None, ts_s=None, gains=None):
    """The linear closed loop as discrete state space, inputs ``[w, r, c]``, outputs
    ``[y_true, y_seen, u]``, in the convention of :func:`fsmtune.tune.loop.step` (``ccd``
    topology: ``y_true = x + w``; ``c`` is the ILC correction, routed as ``ps`` says).

    Returns ``(A, B, C, D)`` numpy arrays."""
    from .loop import ilc_config

    ts = ps.ts_s if ts_s is None else ts_s
    Dn = ps.delay_frames if delay_frames is None else int(delay_frames)
    Ac, Bc, Cc, Dc = linearize_controller(_linear_ps(ps, Dn, ts), gains)
    Ap, Bp, Cp, _ = _plant_ss(plant, ts)
    ilc = ilc_config(ps)
    return assemble_closed_loop((Ac, Bc, Cc, Dc), (Ap, Bp, Cp), Dn, ilc.arch if ilc else "serial")


def assemble_closed_loop(ctrl, plant_ss, Dn: int, arch: str = "serial"):
    """Connect controller, plant and delay line into the closed loop of :func:`closed_loop_ss`.

    ``ctrl = (Ac, Bc, Cc, Dc)`` with inputs ``[r, y, u_ff]``; ``plant_ss = (Ap, Bp, Cp)``
    (discrete, input u, output x); ``Dn`` frames of measurement delay; ``arch`` routes the ILC
    correction ``c`` (``serial``: added to the reference, ``parallel``: to the plant input).
    Inputs ``[w, r, c]``, outputs ``[y_true, y_seen, u]``. Pure numpy, so the tuner's fast
    linear checks call it too."""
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


@dataclass(frozen=True)
class LoopAnalysis:
    """Frequency-domain figures of the linear part of a loop.

    Attributes
    ----------
    ms, mt : float
        Peaks of ``|S|`` and ``|T|`` over ``(0, π/Ts]`` (``inf`` if the closed loop is unstable).
    w_ms_rad_s : float
        Frequency of the sensitivity peak (rad/s).
    gain_margin, phase_margin_deg : float
        Of the open loop ``L`` (python-control ``stability_margins``; ``inf`` when not crossed).
    stable : bool
        All closed-loop poles strictly inside the unit circle.
    rejection : dict
        ``|S(e^{jωTs})|`` at each scenario frequency, keyed by the frequency in Hz.
    ts_s : float
    delay_frames : int
    """

    ms: float
    mt: float
    w_ms_rad_s: float
    gain_margin: float
    phase_margin_deg: float
    stable: bool
    rejection: dict
    ts_s: float
    delay_frames: int
    loop: object = field(default=None, compare=False, repr=False)  # control.StateSpace L(z)

    def to_dict(self) -> dict:
        return {"ms": self.ms, "mt": self.mt, "w_ms_rad_s": self.w_ms_rad_s,
                "gain_margin": self.gain_margin, "phase_margin_deg": self.phase_margin_deg,
                "stable": self.stable, "rejection": {str(k): v for k, v in self.rejection.items()},
                "ts_s": self.ts_s, "delay_frames": self.delay_frames}

    def S(self):
        import control

        return control.feedback(1, self.loop)

    def T(self):
        import control

        return control.feedback(self.loop, 1)


def _open_loop(plant, ps, Dn, ts, gains=None):
    import control

    Ac, Bc, Cc, Dc = linearize_controller(_linear_ps(ps, Dn, ts), gains)
    Cy = control.ss(Ac, Bc[:, 1:2], Cc, Dc[:, 1:2], ts)
    P = control.ss(*_plant_ss(plant, ts), ts)
    L = -1.0 * (Cy * P)
    if Dn:
        delay = control.ss(np.eye(Dn, k=1), np.eye(Dn)[:, -1:], np.eye(Dn)[:1], [[0.0]], ts)
        L = L * delay
    return L


def _freq_grid(ts, n=4000):
    wn = math.pi / ts
    return np.unique(np.concatenate([np.logspace(math.log10(wn) - 5, math.log10(wn), n),
                                     np.linspace(wn / n, wn, n)]))


def analyse_loop(plant, ps: ParamSet, scenarios=None, delay_frames=None, ts_s=None, gains=None
                 ) -> LoopAnalysis:
    """Sensitivity peak, margins and predicted rejection of the linear part of the loop.

    Parameters
    ----------
    plant : PlantModel
    ps : ParamSet
    scenarios : sequence of Scenario, optional
        Their beam (``ccd``) or reference (``tracking``) frequencies give ``rejection``; their
        ``delay_frames``/``ts_s`` are used unless given here.
    delay_frames, ts_s : optional overrides (default: the first scenario's, else the ParamSet's)
    gains : mapping, optional
        Gains to use instead of ``ps.gains``.
    """
    import control

    scs = tuple(scenarios) if scenarios is not None else ()
    Dn = delay_frames if delay_frames is not None else (scs[0].delay_frames if scs else ps.delay_frames)
    ts = ts_s if ts_s is not None else (scs[0].ts_s if scs else ps.ts_s)
    L = _open_loop(plant, ps, int(Dn), ts, gains)
    S = control.feedback(1, L)
    poles = np.linalg.eigvals(S.A) if S.nstates else np.array([])
    stable = bool(np.all(np.abs(poles) < 1.0 - 1e-12))
    w = _freq_grid(ts)
    Lw = np.asarray(L(np.exp(1j * w * ts))).ravel()
    Sw = 1.0 / (1.0 + Lw)
    Tw = Lw / (1.0 + Lw)
    if stable:
        i = int(np.argmax(np.abs(Sw)))
        ms, mt, wms = float(np.abs(Sw[i])), float(np.max(np.abs(Tw))), float(w[i])
    else:
        ms, mt, wms = math.inf, math.inf, math.nan
    with np.errstate(all="ignore"):
        gm, pm, *_ = control.stability_margins(L)
    rej = {}
    for sc in scs:
        sines = sc.beam if sc.topology == "ccd" else sc.reference
        for s in sines:
            if s.freq_hz > 0:
                Lf = complex(np.asarray(L(np.exp(2j * math.pi * s.freq_hz * ts))).ravel()[0])
                rej[float(s.freq_hz)] = abs(1.0 / (1.0 + Lf))
    return LoopAnalysis(ms, mt, wms, float(gm), float(pm), stable, rej, ts, int(Dn), L)


def sensitivity_peak(plant, ps: ParamSet, delay_frames=None, ts_s=None, gains=None) -> float:
    """``Ms = max |S(e^{jωTs})|`` of the linear part of the loop (``inf`` when unstable).

    The function the tuner calls for the ``Ms ≤ 2`` constraint and the ``robustness`` block."""
    return analyse_loop(plant, ps, None, delay_frames, ts_s, gains).ms


def ilc_impulse(plant, ps: ParamSet, n: int, delay_frames=None, ts_s=None, tol=1e-13,
                max_periods=2000) -> np.ndarray:
    """Closed-loop impulse response from the ILC correction applied at a call to the
    measurement the controller sees (``y_seen``), folded modulo ``n`` (the trial length).

    ``parallel``: process sensitivity (``u_ff`` → ``y_seen``); ``serial``: complementary
    sensitivity (``r`` correction → ``y_seen``). NaN-filled when the linear loop is unstable."""
    if int(n) <= 0:
        raise ValueError(f"ILC trial length must be positive, got {n}")
    A, B, C, D = closed_loop_ss(plant, ps, delay_frames, ts_s)
    if A.size and np.max(np.abs(np.linalg.eigvals(A))) >= 1.0:
        return np.full(n, np.nan)
    b, c = B[:, 2], C[1]
    D1 = D[1, 2]
    g = np.zeros(n)
    g[0] += D1
    x = b.copy()
    k = 1
    peak = max(abs(D1), 1e-300)
    while k < n * max_periods:
        v = float(c @ x)
        g[k % n] += v
        peak = max(peak, abs(v))
        x = A @ x
        k += 1
        if k > 4 * n and k % n == 0 and np.max(np.abs(x)) * max(1.0, np.max(np.abs(c))) < tol * peak:
            break
    return g


def ilc_norm(plant, ps: ParamSet, scenario) -> float:
    """The lifted convergence norm ``‖Q·(I − L·G)‖₂`` of ``ps`` on ``scenario``'s trial
    (CONTROL.md eq. 30, lifted), via ``fsmtune.controllers.ilc.ilc_convergence_norm``;
    ``inf`` when the feedback loop itself is unstable."""
    from ..controllers.ilc import ilc_convergence_norm, ilc_derive

    n = scenario.trial_len
    g_imp = ilc_impulse(plant, ps, n, scenario.delay_frames, scenario.ts_s)
    if not np.all(np.isfinite(g_imp)):
        return math.inf
    g = ps.law.derive(base.NUMPY, ps, dict(ps.gains))
    g = {**g, **ilc_derive(base.NUMPY, ps, g)}
    return float(ilc_convergence_norm(ps, g, g_imp))
