"""The tuning problem of a linear loop, with the analytic steady-state cost instead of simulations.

For a loop without nonlinear terms (the PID and integrator baselines without an actuator limit,
no hysteresis, ``ccd`` scenarios of beam sines and camera noise), the mean squares that
:class:`~fsmtune.tune.optimize.Problem` gets from a simulated horizon have a closed form in the
steady state (:func:`fsmtune.sim.analysis.steady_state_terms`): ``a²·|S|²/2`` per sine plus the
noise's H2 term, microseconds per candidate. :class:`LinearProblem` is the same objective as
``Problem`` — ``log J`` with the rate penalty, the robust-ratio penalty on the cost variants,
the constraint penalty of the linear checks — on that cost, so the global stage and the polish
see one function and no graph is built or compiled. The polish's gradient of ``log J`` and of
the robust penalty is exact: reverse mode through the steady-state terms
(:func:`fsmtune.sim.steady.steady_state_vjp`) and forward through the controller's Jacobian,
about the price of one cost evaluation instead of ``1 + dim``; the constraint penalty keeps
forward differences where it is active. For the ADRC kinds the same cost of the *linear part*
ranks the observer choices and gives the polish its start (docs/tuning.md#analytic-cost).
"""
from __future__ import annotations

import math

import numpy as np

from ..controllers.base import ParamSet, linear_part_function
from ..sim.analysis import excitable_radius, steady_state_terms
from ..sim.steady import steady_state_vjp
from .constraints import LinearChecks
from .optimize import _PENALTY, _ROBUST, BAD, RATE_WEIGHT, Problem

__all__ = ["LinearProblem", "is_linear_loop"]

# forward-difference step of the constraint penalty in the unit cube: its truncation error
# (h/2)·ρ·v'' dominates down to ~1e-10 (the checks' values are smooth to rounding between
# switches of the peak's grid point), and at the optimum, where the penalty's gradient balances
# the cost's, 1e-6 left errors of ~0.3 in components of ~50
_PENALTY_STEP = 1e-9
#: SLSQP iterations the polish's second run has at least (from a point near the optimum)
_SECOND_RUN = 10
#: a spectral-radius constraint of the polish counts only within this of its bound: an
#: eigenvalue solver's rounding differs between a loop and its sign-inverted twin, and a
#: constant value far from the bound keeps their searches the same bit for bit
_RADIUS_SLACK = 0.005
#: forward-difference step (unit cube) of an active spectral-radius constraint's Jacobian row
_RADIUS_STEP = 1.5e-8


def _resolvent_sides(A, b, c, z):
    """``X = (zI − A)⁻¹·b`` and ``Y = c·(zI − A)⁻¹`` at every point of ``z`` (rows), from one
    eigendecomposition of ``A`` where its eigenvectors are well conditioned, else by solves."""
    lam, V = np.linalg.eig(A)
    if np.all(np.isfinite(lam)) and np.linalg.cond(V) < 1e8:
        W = np.linalg.inv(V)
        R = 1.0 / (z[:, None] - lam[None, :])
        return (R * (W @ b)) @ V.T, (R * (c @ V)) @ W
    M = z[:, None, None] * np.eye(A.shape[0]) - A
    ones = np.ones((z.size, 1))
    X = np.linalg.solve(M, (ones * b)[..., None])[..., 0]
    Y = np.linalg.solve(np.swapaxes(M, 1, 2), (ones * c)[..., None])[..., 0]
    return X, Y


def is_linear_loop(kind: str, u_max: float, scenarios, hysteresis=None) -> bool:
    """Whether a ``kind`` loop on ``scenarios`` is linear, so that :class:`LinearProblem` is its
    exact steady-state objective: a PID or integrator, no actuator limit ``u_max``, no
    ``hysteresis``, and scenarios for which :func:`~fsmtune.sim.analysis.analytic_applies`."""
    from ..sim.analysis import analytic_applies

    return kind in ("pid", "integrator") and math.isinf(u_max) and analytic_applies(scenarios, hysteresis)


class LinearProblem(Problem):
    """:class:`~fsmtune.tune.optimize.Problem` on the analytic steady-state cost.

    Parameters
    ----------
    plant : PlantModel
    space : Space
    scenarios : tuple of Scenario
        ``ccd`` scenarios (see :func:`is_linear_loop`).
    ts_s : float
    delay_frames : int
        Delay the controller is designed for; the loop's delay is the scenarios'.
    max_sensitivity, rate_weight, ratio_max, variant_radius_max :
        As for ``Problem``.
    variants : sequence of (PlantModel, int)
        Robustness variants of the linear checks.
    cost_variants : sequence of (name, PlantModel, scenarios)
        Variants whose mean squares enter the robust-ratio penalty.
    eps : None
        Accepted for the interface (the linear cost has nothing to smooth).
    constrained : bool
        Polish with SLSQP under one constraint per frequency (:meth:`polish`); ``False``: the
        penalised objective with L-BFGS-B, as :class:`Problem` does.
    """

    #: the Kronecker points (the constrained polish from the DE's points is what finds the
    #: basin, docs/tuning.md#screen)
    quasi = True

    def __init__(self, plant, space, scenarios, *, ts_s, delay_frames, max_sensitivity=2.0,
                 rate_weight=RATE_WEIGHT, variants=(), cost_variants=(), ratio_max=3.0,
                 variant_radius_max=0.999, eps=None, constrained=True):
        self.space = space
        self.eps = None
        self.ps = ParamSet(space.kind, ts_s, delay_frames, math.inf, dict(space.fixed), dict(space.options))
        self.ms_target = 0.99 * float(max_sensitivity)
        self.scenarios = tuple(scenarios)
        self.ilc = False
        self.rate_weight = float(rate_weight)
        D = self.scenarios[0].delay_frames if self.scenarios else delay_frames
        self.checks = LinearChecks(plant, self.ps, space.names, D, ts_s, (), variants)
        # each cost variant is one of the checks' variants (same plant and delay) where it can be
        self._cost_checks = []
        for _, pv, scv in cost_variants:
            i = self.checks.variant_index(pv, scv[0].delay_frames)
            lc = self.checks if i is not None else LinearChecks(pv, self.ps, space.names,
                                                                scv[0].delay_frames, ts_s)
            self._cost_checks.append((lc, i, scv))
        self.cost_variants = tuple(name for name, _, _ in cost_variants)
        self._thr = math.log(0.8 * ratio_max ** 2)
        self.variant_radius_max = float(variant_radius_max)
        self.constrained = bool(constrained)
        self.build_s = 0.0
        self.closed_loop = None
        self.n_eval = 0
        self.n_grad = 0
        self._dctrl = None
        self._zero_loops = {}
        self._last_parts = None

    def _terms(self, lc, scs, pv, variant=None):
        A, B, C, D = lc.closed_loop(pv, variant)
        if not excitable_radius(A, B) < 1.0:
            return None
        return steady_state_terms(A, B, C, D, scs)

    def _cost2(self, x):
        pv = self.space.from_unit(x)
        self.n_eval += 1
        with np.errstate(all="ignore"):
            nom = self._terms(self.checks, self.scenarios, pv)
            if nom is None:
                return math.inf, math.inf
            J = float(np.mean([e + self.rate_weight * du for e, du in nom]))
            R = 0.0
            for lc, i, scs in self._cost_checks:
                var = self._terms(lc, scs, pv, i)
                if var is None:
                    return math.inf, math.inf
                for (ev, _), (en, _) in zip(var, nom):
                    r = math.log(ev + 1e-12) - math.log(en + 1e-12) - self._thr
                    R += max(r, 0.0) ** 2
        f = math.log(J) + _ROBUST * R if J > 0 else math.inf
        return (J, f) if math.isfinite(J) and math.isfinite(f) else (math.inf, math.inf)

    def mean_squares(self, x) -> np.ndarray:
        """Per-scenario steady-state mean squares of ``e`` at unit point ``x``."""
        with np.errstate(all="ignore"):
            nom = self._terms(self.checks, self.scenarios, self.space.from_unit(x))
        return np.full(len(self.scenarios), np.inf) if nom is None else np.array([e for e, _ in nom])

    def _ctrl_jacobian(self, pv):
        """``∂(Ac, Bc, Cc, Dc)/∂p_k`` at the gains ``pv``, one tuple of matrices per free gain
        (CasADi's exact Jacobian of the linear part the checks evaluate)."""
        if self._dctrl is None:
            import casadi as ca

            lin = linear_part_function(self.ps, self.space.names)
            p = ca.SX.sym("p", self.space.dim)
            outs = lin(p)
            shapes = [(int(o.size1()), int(o.size2())) for o in outs]
            jac = ca.jacobian(ca.vertcat(*[ca.vec(o) for o in outs]), p)
            self._dctrl = (ca.Function("dlin", [p], [jac]), shapes)
        fn, shapes = self._dctrl
        Jm = np.array(fn(np.asarray(pv, dtype=float)), dtype=float)
        out = []
        for k in range(Jm.shape[1]):
            mats, r = [], 0
            for nr, nc in shapes:
                mats.append(Jm[r:r + nr * nc, k].reshape((nr, nc), order="F"))
                r += nr * nc
            out.append(tuple(mats))
        return out

    def _loop_tangents(self, j, lc, variant, pv, dctrl):
        """The derivatives ``(dA, dB, dC, dD)`` of loop ``j`` (0 nominal, then the cost
        variants) along each controller tangent in ``dctrl``: the loop is affine in the
        controller's matrices, so each is the loop of the tangent minus the loop of the zero
        controller (exact)."""
        if j not in self._zero_loops:
            zero = tuple(np.zeros_like(m) for m in dctrl[0])
            self._zero_loops[j] = lc.closed_loop(pv, variant, zero)
        base = self._zero_loops[j]
        return [tuple(m - m0 for m, m0 in zip(lc.closed_loop(pv, variant, d), base)) for d in dctrl]

    def _cost_grad(self, x):
        """``(log J + robust penalty, its gradient in x)``: the value of :meth:`_cost2` and the
        exact gradient, reverse mode through :func:`~fsmtune.sim.steady.steady_state_vjp` on
        every loop and forward through the controller's Jacobian; ``(inf, None)`` where the
        cost is not finite."""
        pv = self.space.from_unit(x)
        self.n_eval += 1
        loops = [(self.checks, None, self.scenarios)] + list(self._cost_checks)
        with np.errstate(all="ignore"):
            tapes = []
            for lc, i, scs in loops:
                A, B, C, D = lc.closed_loop(pv, i)
                if not excitable_radius(A, B) < 1.0:
                    return math.inf, None
                tapes.append(steady_state_vjp(A, B, C, D, scs))
            nom = tapes[0][0]
            N = len(nom)
            J = float(np.mean([e + self.rate_weight * du for e, du in nom]))
            if not (math.isfinite(J) and J > 0):
                return math.inf, None
            # ∂f/∂(mean e², mean Δu²) of every loop's scenarios
            g_e = [np.full(N, 1.0 / (J * N))] + [np.zeros(len(t[0])) for t in tapes[1:]]
            g_du = [np.full(N, self.rate_weight / (J * N))] + [np.zeros(len(t[0])) for t in tapes[1:]]
            R = 0.0
            for v, (var, _) in enumerate(tapes[1:], start=1):
                for s, ((ev, _), (en, _)) in enumerate(zip(var, nom)):
                    r = math.log(ev + 1e-12) - math.log(en + 1e-12) - self._thr
                    R += max(r, 0.0) ** 2
                    if r > 0.0:
                        g_e[v][s] += 2.0 * _ROBUST * r / (ev + 1e-12)
                        g_e[0][s] -= 2.0 * _ROBUST * r / (en + 1e-12)
            f = math.log(J) + _ROBUST * R
            if not math.isfinite(f):
                return math.inf, None
            # chain rule through p = 10^(lo + x·(hi − lo)) (the controller's tangents per x_k)
            dpdx = self.space.unit_tangents(pv)
            dctrl = [tuple(m * s for m in mats) for mats, s in zip(self._ctrl_jacobian(pv), dpdx)]
            grad = np.zeros(len(pv))
            for j, ((lc, i, _), (_, vjp), ge, gd) in enumerate(zip(loops, tapes, g_e, g_du)):
                if not (np.any(ge) or np.any(gd)):
                    continue
                bars = vjp(ge, gd)
                for k, tang in enumerate(self._loop_tangents(j, lc, i, pv, dctrl)):
                    grad[k] += sum(float(np.sum(b * t)) for b, t in zip(bars, tang))
        return f, grad

    def margins(self, x, ms_grid=None) -> np.ndarray:
        """The constraints of the polish as values that must be ``>= 0``: ``1 − |S(ω_i)|/t``
        at every point of the check grid (and of the measured FRF's loop, when the plant has
        one), ``t = ms_grid`` (default the ``Ms`` target), ``0.999 − ρ`` of the nominal loop and
        of every robustness variant, and ``variant_radius_max − ρ_v`` where that bound is
        tighter (each at most :data:`_RADIUS_SLACK`). All ``-1`` where the nominal loop is
        unstable or its response is not finite."""
        t = self.ms_target if ms_grid is None else float(ms_grid)
        _, S, rho, radii = self._parts(x)
        S = np.abs(S)
        n = S.size + 1 + radii.size * (2 if self.variant_radius_max < 0.999 else 1)
        if not (rho < 1.0 and np.all(np.isfinite(S))):
            return np.full(n, -1.0)
        return np.concatenate([1.0 - S / t, self._radius_margins(rho, radii)])

    def _parts(self, x):
        """``(pv, S, ρ, ρ_v)`` at the unit point ``x`` (clipped): the gains, :meth:`_sensitivities`
        and :meth:`_radii`; the last point's are kept, since SLSQP asks for the constraints and
        then their Jacobian at one point."""
        x = np.clip(np.asarray(x, dtype=float), 0.0, 1.0)
        key = x.tobytes()
        if self._last_parts is None or self._last_parts[0] != key:
            pv = self.space.from_unit(x)
            with np.errstate(all="ignore"):
                S = self._sensitivities(pv)
                rho, radii = self._radii(pv)
            self._last_parts = (key, pv, S, rho, radii)
        return self._last_parts[1:]

    def _sensitivities(self, pv):
        """``S`` on the check grid, then on the measured FRF's loop when the plant has one."""
        S = self.checks.sensitivity(pv)
        Sd = self.checks.data_sensitivity(pv)
        return S if Sd is None else np.concatenate([S, Sd])

    def _radii(self, pv):
        """``(ρ, ρ_v)``: the nominal loop's spectral radius and the variants' (2 where not
        finite)."""
        lc = self.checks
        A, B = lc.closed_loop(pv)[:2]
        rho = excitable_radius(A, B) if np.all(np.isfinite(A)) else math.inf
        radii = np.array([r if math.isfinite(r) else 2.0 for r in lc.variant_radii(pv)])
        return rho, radii

    def _radius_margins(self, rho, radii):
        radii = np.concatenate([[rho], radii])
        parts = [np.minimum(0.999 - radii, _RADIUS_SLACK)]
        if self.variant_radius_max < 0.999:
            parts.append(np.minimum(self.variant_radius_max - radii[1:], _RADIUS_SLACK))
        return np.concatenate(parts)

    def margins_jac(self, x, ms_grid=None) -> np.ndarray:
        """``∂ margins/∂x`` (rows: the entries of :meth:`margins`). The ``|S|`` rows are exact:
        ``dS = S²·P·z^−D·dC_y`` with ``dC_y = dc·X + Y·dA·X + Y·db + dd`` along each of the
        controller's tangents (``X = (zI − A)⁻¹b``, ``Y = c·(zI − A)⁻¹``); a radius row is
        zero where it sits at its slack and a forward difference where it is active (the
        eigenvalues move without a cheap closed form). A forward difference of the whole
        vector cost ``dim`` evaluations of every response and radius; this costs about one."""
        t = self.ms_target if ms_grid is None else float(ms_grid)
        x = np.clip(np.asarray(x, dtype=float), 0.0, 1.0)
        pv, S, rho, radii = self._parts(x)
        lc = self.checks
        dim = self.space.dim
        rm = self._radius_margins(rho, radii)
        jac = np.zeros((S.size + rm.size, dim))
        if not (rho < 1.0 and np.all(np.isfinite(S))):
            return jac
        with np.errstate(all="ignore"):
            Ac, Bc, Cc, Dc = lc.controller_ss(pv)
            X, Y = _resolvent_sides(Ac, Bc[:, 1], Cc[0], lc._z)
            zD = lc._z ** (-int(lc.D))
            plants = [lc._Pm * zD] + ([lc._Pd * zD] if lc._Pd is not None else [])
            Pz = np.concatenate(plants)
            X, Y = np.concatenate([X] * len(plants)), np.concatenate([Y] * len(plants))
            # ∂|S|/∂(dC_y) = Re(conj(S)·S²·P·z^−D·dC_y)/|S|, with the margin's −1/t
            w = np.conj(S) * S * S * Pz / (-np.abs(S) * t)
            dpdx = self.space.unit_tangents(pv)
            for k, (mats, s) in enumerate(zip(self._ctrl_jacobian(pv), dpdx)):
                dA, dB, dC, dD = (m * s for m in mats)
                dCy = np.sum(Y * (X @ dA.T + dB[:, 1]), axis=1) + X @ dC[0] + dD[0, 1]
                jac[:S.size, k] = np.real(w * dCy)
            active = np.flatnonzero(rm < _RADIUS_SLACK)
            for k in range(dim if active.size else 0):
                xk = x.copy()
                xk[k] += _RADIUS_STEP
                rk = self._radius_margins(*self._radii(self.space.from_unit(xk)))
                jac[S.size + active, k] = (rk[active] - rm[active]) / _RADIUS_STEP
        return jac

    def polish(self, x0, maxiter: int = 60):
        """SLSQP from ``x0`` on the unit cube: ``log J`` plus the robust penalty (exact
        gradient, :meth:`_cost_grad`) under the constraints :meth:`margins` (Jacobian
        :meth:`margins_jac`). ``Ms`` is a maximum over frequency: as one penalised number it
        has a kink wherever two peaks of ``|S|`` are equal — where its optimum usually lies —
        and L-BFGS-B stalls there; one constraint per grid frequency is smooth, and SLSQP follows
        the curved boundary (docs/tuning.md#global-stage-and-polish). The grid can miss the top
        of a sharp peak: where the refined ``Ms`` at the end is above the target, a second run
        bounds the grid by the target scaled down by that excess (at least
        :data:`_SECOND_RUN` iterations).
        Returns ``(x, f, result)`` with ``f`` the :meth:`objective` at ``x`` and the iterations
        of both runs in ``result.nit``."""
        if not self.constrained:
            return super().polish(x0, maxiter=maxiter)
        from scipy.optimize import minimize

        def fg(x):
            f, g = self._cost_grad(np.clip(x, 0.0, 1.0))
            self.n_grad += 1
            if g is None or not (math.isfinite(f) and np.all(np.isfinite(g))):
                return BAD, np.zeros_like(x)
            return f, g

        def run(x, t, n):
            with np.errstate(all="ignore"):
                return minimize(fg, x, jac=True, method="SLSQP",
                                bounds=[(0.0, 1.0)] * self.space.dim,
                                constraints=[{"type": "ineq", "fun": self.margins,
                                              "jac": self.margins_jac, "args": (t,)}],
                                options={"maxiter": n, "ftol": 1e-9})

        from threadpoolctl import threadpool_limits

        x0 = np.clip(np.asarray(x0, dtype=float), 0.0, 1.0)
        # SLSQP's own linear algebra rounds differently on more than one BLAS thread: one
        # thread, as in a worker process, so a tune here and on a pool end bit for bit alike
        with threadpool_limits(limits=1, user_api="blas"):
            res = run(x0, self.ms_target, maxiter)
            x = np.clip(np.asarray(res.x, dtype=float), 0.0, 1.0)
            pv = self.space.from_unit(x)
            ms = self.checks(pv).ms
            if math.isfinite(ms) and ms > self.ms_target * (1.0 + 1e-6):
                grid = np.max(np.abs(self.checks.sensitivity(pv)))
                nit = res.nit
                res = run(x, self.ms_target * grid / ms, max(maxiter - nit, _SECOND_RUN))
                res.nit += nit
                x = np.clip(np.asarray(res.x, dtype=float), 0.0, 1.0)
        return x, float(self.objective(x)), res

    def objective_grad(self, x):
        """``(f, ∂f/∂x)``: the exact gradient of ``log J`` and of the robust penalty (adjoint
        of the steady-state terms, :meth:`_cost_grad`) and forward differences of the
        constraint penalty where it is active, as :meth:`Problem.objective_grad
        <fsmtune.tune.optimize.Problem.objective_grad>`; ``f`` is :meth:`objective`'s value."""
        x = np.asarray(x, dtype=float)
        viol = self.violation(x)
        if not math.isfinite(viol):
            return BAD + 1.0, np.zeros_like(x)
        f0, grad = self._cost_grad(x)
        self.n_grad += 1
        if not math.isfinite(f0) or not np.all(np.isfinite(grad)):
            return BAD, np.zeros_like(x)
        if viol > 0:
            grad = grad + self._penalty_grad(x, viol, _PENALTY_STEP)
        if not np.all(np.isfinite(grad)):
            return BAD, np.zeros_like(x)
        return f0 + _PENALTY * viol, grad
