"""Fast linear checks for the tuner: sensitivity peak, closed-loop stability, ILC norm, ESO radius.

The tuner evaluates its constraints thousands of times, so they cannot rebuild CasADi graphs
per call the way :mod:`fsmtune.tune.analysis` does for one report. :class:`LinearChecks` builds
the Jacobians of the law's linear part (``casadi_ops(linear_part=True)``, saturation inactive —
the same construction as :func:`fsmtune.tune.analysis.linearize_controller`) once, as a CasADi
``Function`` of the free gains, and then works in numpy:

* the closed loop ``[controller, plant, delay line]`` is assembled exactly as
  :func:`fsmtune.tune.analysis.closed_loop_ss` does (inputs ``[w, r, c]``, outputs
  ``[y_true, y_seen, u]``); stability is its spectral radius;
* ``Ms = max_ω |S(e^{jωTs})|`` with ``S`` the map ``w → y_true`` (CONTROL.md "Robustness"),
  on a fixed grid of frequencies (batched complex solves);
* the lifted ILC norm ``‖Q·((1 − φ∞)·I − L·G)‖₂`` from the DFT eigenvalues of the circulant
  matrices of :mod:`fsmtune.controllers.ilc`: at ``ω_k = 2πk/N``, ``G_k = H_{c→y_seen}(e^{jω_k})``
  (the folded periodic impulse response has exactly these DFT values for a stable loop),
  ``L_k = (P + Γ/Ts)·e^{jω_k(1+l)} − (Γ/Ts)·e^{jω_k l}``, ``Q_k = q_0 + 2·Σ q_m·cos(m·ω_k)``;
  the norm is ``max_k |Q_k·((1 − φ∞) − L_k·G_k)|`` (circulant matrices are normal);
* the spectral radius of the observer's own error matrix (the "ESO discrete stability" constraint).

The tests check every figure against :mod:`fsmtune.tune.analysis` (independent construction).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..controllers import base
from ..controllers.base import ParamSet

__all__ = ["LinearChecks", "CheckValues", "plant_ss"]


def plant_ss(plant, ts_s):
    """Discrete plant ``v → x(t_k)`` (exact ZOH; a plant delay as input-buffer states).

    Same realisation as :mod:`fsmtune.tune.analysis` uses; returns ``(A, B, C)``."""
    from .analysis import _plant_ss

    A, B, C, _ = _plant_ss(plant, ts_s)
    return A, B, C


def _freq_grid(ts_s, n_log=500, n_lin=300):
    wn = math.pi / ts_s
    return np.unique(np.concatenate([np.logspace(math.log10(wn) - 4, math.log10(wn), n_log),
                                     np.linspace(wn / n_lin, wn, n_lin)]))


@dataclass(frozen=True)
class CheckValues:
    """Constraint values at one gain vector.

    Attributes
    ----------
    ms : float
        Sensitivity peak of the linear part (``inf`` when the closed loop is unstable).
    rho_cl : float
        Spectral radius of the linear closed loop (stable when < 1).
    eso_rho : float
        Spectral radius of the observer's own error matrix (NaN for kinds without ESO).
    ilc_norms : tuple of float
        ``‖Q·((1 − φ∞)·I − L·G)‖₂`` per ILC trial length (empty without ILC).
    """

    ms: float
    rho_cl: float
    eso_rho: float
    ilc_norms: tuple

    @property
    def stable(self) -> bool:
        return bool(self.rho_cl < 1.0)


class LinearChecks:
    """Constraint evaluator for one kind/options/plant/delay, fast in the free gains.

    Parameters
    ----------
    plant : PlantModel
    ps : ParamSet
        Kind, options and the values of the gains that are not free.
    free : sequence of str
        Gains given per call (in this order), numbers.
    delay_frames : int, optional
        Camera delay of the loop (default ``ps.delay_frames``).
    ts_s : float, optional
        Controller period (default ``ps.ts_s``).
    trial_lens : sequence of int
        ILC trial lengths to compute the norm for (ignored without ILC).
    variants : sequence of (PlantModel, int)
        Robustness variants (plant, camera delay) whose linear closed-loop stability
        :meth:`variant_radii` reports.
    """

    def __init__(self, plant, ps: ParamSet, free=(), delay_frames=None, ts_s=None, trial_lens=(),
                 variants=()):
        import casadi as ca

        from .loop import ilc_config

        self.ts = float(ps.ts_s if ts_s is None else ts_s)
        self.D = int(ps.delay_frames if delay_frames is None else delay_frames)
        self.ps = ParamSet(ps.controller, self.ts, ps.delay_frames, math.inf, ps.gains, ps.options)
        self.free = tuple(free)
        law = ps.law
        self.law = law
        ilc = ilc_config(ps)
        self.arch = ilc.arch if ilc else None
        self.trial_lens = tuple(int(n) for n in trial_lens) if ilc else ()
        ops = base.casadi_ops(linear_part=True)
        p = ca.SX.sym("p", len(self.free))
        gains = {**getattr(law, "defaults", {}), **dict(ps.gains)}
        for i, nm in enumerate(self.free):
            gains[nm] = p[i]
        g = law.derive(ops, self.ps, gains)
        n = law.state_size(self.ps)
        x = ca.SX.sym("x", n)
        w = ca.SX.sym("w", 3)
        xn, u = law.step(ops, self.ps, g, [x[i] for i in range(n)], w[0], w[1], w[2])
        xn = ca.vertcat(*xn)
        x0 = np.asarray(law.init_state(self.ps), dtype=float)
        jac = [ca.jacobian(xn, x), ca.jacobian(xn, w), ca.jacobian(u, x), ca.jacobian(u, w)]
        jac = [ca.substitute(J, ca.vertcat(x, w), ca.DM(np.concatenate([x0, np.zeros(3)])))
               for J in jac]
        self._lin = ca.Function("lin", [p], jac)
        self._nc = n
        self._plant = plant_ss(plant, self.ts)
        self._w = _freq_grid(self.ts)
        self._z = np.exp(1j * self._w * self.ts)
        self._has_eso = hasattr(law, "feedback")
        self._base_gains = gains
        self._variants = [(plant_ss(pv, self.ts), int(dv)) for pv, dv in variants]

    def variant_ilc_norms(self, pvec, ilc_gains=None) -> tuple:
        """The largest lifted ILC norm over the trial lengths on each variant (``inf`` where the
        variant's linear loop is unstable; empty without ILC)."""
        if not self.trial_lens:
            return ()
        ctrl = self.controller_ss(pvec)
        out = []
        with np.errstate(all="ignore"):
            for i in range(len(self._variants)):
                A, B, C, D = self.closed_loop(pvec, i, ctrl)
                out.append(max(self.ilc_norm(pvec, n, A, B, C, D, ilc_gains) for n in self.trial_lens))
        return tuple(out)

    def variant_radii(self, pvec) -> tuple:
        """Spectral radius of the linear closed loop on each variant (plant, delay) pair."""
        ctrl = self.controller_ss(pvec)
        out = []
        with np.errstate(all="ignore"):
            for i in range(len(self._variants)):
                A = self.closed_loop(pvec, i, ctrl)[0]
                out.append(float(np.max(np.abs(np.linalg.eigvals(A)))) if np.all(np.isfinite(A))
                           else math.inf)
        return tuple(out)

    # -- numeric pieces ----------------------------------------------------------------------
    def controller_ss(self, pvec):
        """``(Ac, Bc, Cc, Dc)`` of the linear part at the free-gain vector ``pvec``."""
        A, B, C, D = (np.array(m, dtype=float) for m in self._lin(np.asarray(pvec, dtype=float)))
        n = self._nc
        return A.reshape(n, n), B.reshape(n, 3), C.reshape(1, n), D.reshape(1, 3)

    def closed_loop(self, pvec, variant=None, ctrl=None):
        """The linear closed loop ``(A, B, C, D)``: inputs ``[w, r, c]``, outputs
        ``[y_true, y_seen, u]`` (the realisation of ``analysis.closed_loop_ss``).

        ``variant``: index into :attr:`variants` (another plant / delay), ``None`` nominal."""
        Ac, Bc, Cc, Dc = self.controller_ss(pvec) if ctrl is None else ctrl
        Ap, Bp, Cp = self._plant if variant is None else self._variants[variant][0]
        Dn = self.D if variant is None else self._variants[variant][1]
        from .analysis import assemble_closed_loop

        return assemble_closed_loop((Ac, Bc, Cc, Dc), (Ap, Bp, Cp), Dn, self.arch or "serial")

    @staticmethod
    def _freqresp(A, b, c, d, z):
        """``c·(zI − A)^{-1}·b + d`` at the complex points ``z`` (batched solve)."""
        n = A.shape[0]
        M = z[:, None, None] * np.eye(n)[None] - A[None]
        rhs = np.ascontiguousarray(np.broadcast_to(b.astype(complex), (len(z), n)))[..., None]
        x = np.linalg.solve(M, rhs)[..., 0]
        # elementwise product, not ``x @ c``: a BLAS call here is slowed badly by thread
        # contention on a loaded 2-core machine (measured 6x)
        return (x * c[None, :]).sum(axis=1) + d

    def sensitivity(self, pvec, w_rad_s=None):
        """``S(e^{jωTs})`` (``w → y_true``) on the check grid or at ``w_rad_s``."""
        A, B, C, D = self.closed_loop(pvec)
        z = self._z if w_rad_s is None else np.exp(1j * np.asarray(w_rad_s) * self.ts)
        return self._freqresp(A, B[:, 0], C[0], D[0, 0], z)

    def eso_radius(self, pvec) -> float:
        """Spectral radius of the observer's own error matrix (NaN without an ESO)."""
        if not self._has_eso:
            return math.nan
        from ..controllers.eso import eso_form, eso_spectral_radius

        gains = dict(self._base_gains)
        for nm, v in zip(self.free, np.asarray(pvec, dtype=float)):
            gains[nm] = float(v)
        ps = self.law._ps(self.ps)
        g = self.law.derive(base.NUMPY, ps, {k: float(v) for k, v in gains.items()})
        return eso_spectral_radius(g, eso_form(ps))

    def ilc_norm(self, pvec, n, A=None, B=None, C=None, D=None, ilc_gains=None) -> float:
        """Lifted ILC norm on a trial of ``n`` samples (``inf`` when the loop is unstable)."""
        from ..controllers.ilc import ILC_DEFAULTS, q_taps

        if A is None:
            A, B, C, D = self.closed_loop(pvec)
        if A.size and np.max(np.abs(np.linalg.eigvals(A))) >= 1.0:
            return math.inf
        g = dict(self._base_gains)
        for nm, v in zip(self.free, np.asarray(pvec, dtype=float)):
            g[nm] = float(v)
        if ilc_gains:
            g.update(ilc_gains)
        P = float(g.get("ilc_p", ILC_DEFAULTS["ilc_p"]))
        Gam = float(g.get("ilc_gamma", ILC_DEFAULTS["ilc_gamma"])) / self.ts
        lead = g.get("ilc_lead")
        lead = self.ps.delay_frames + 1 if lead is None else int(float(lead))
        taps = q_taps(g.get("ilc_q_halfwidth", 0.0))
        mode = self.ps.option("ilc_forget", "paper")
        phi = float(g.get("ilc_forget_phi", 0.0)) if mode == "const" else 0.0
        wk = 2.0 * np.pi * np.arange(n) / n
        zk = np.exp(1j * wk)
        Gk = self._freqresp(A, B[:, 2], C[1], D[1, 2], zk)
        Lk = (P + Gam) * np.exp(1j * wk * (1 + lead)) - Gam * np.exp(1j * wk * lead)
        Qk = taps[0] + 2.0 * sum(taps[m] * np.cos(m * wk) for m in range(1, len(taps)))
        return float(np.max(np.abs(Qk * ((1.0 - phi) - Lk * Gk))))

    def __call__(self, pvec, ilc_gains=None) -> CheckValues:
        """All constraint values at ``pvec`` (free gains in :attr:`free` order)."""
        pvec = np.asarray(pvec, dtype=float)
        with np.errstate(all="ignore"):
            A, B, C, D = self.closed_loop(pvec)
            if not np.all(np.isfinite(A)):
                return CheckValues(math.inf, math.inf, math.inf, tuple(math.inf for _ in self.trial_lens))
            rho = float(np.max(np.abs(np.linalg.eigvals(A)))) if A.size else 0.0
            if rho < 1.0:
                S = np.abs(self._freqresp(A, B[:, 0], C[0], D[0, 0], self._z))
                i = int(np.argmax(S))
                # refine between the grid neighbours of the peak (sharp peaks of fragile loops)
                w = self._w
                wf = np.linspace(w[max(i - 1, 0)], w[min(i + 1, len(w) - 1)], 41)
                Sf = np.abs(self._freqresp(A, B[:, 0], C[0], D[0, 0], np.exp(1j * wf * self.ts)))
                ms = float(max(S[i], np.max(Sf)))
                norms = tuple(self.ilc_norm(pvec, n, A, B, C, D, ilc_gains) for n in self.trial_lens)
            else:
                ms = math.inf
                norms = tuple(math.inf for _ in self.trial_lens)
            eso = self.eso_radius(pvec)
        return CheckValues(ms if math.isfinite(ms) else math.inf, rho, eso, norms)
