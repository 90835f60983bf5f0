"""The tuning problem of a linear loop, with the analytic steady-state cost instead of simulations.

For a loop without nonlinear terms (the PID and integrator baselines without an actuator limit,
no hysteresis, ``ccd`` scenarios of beam sines and camera noise), the mean squares that
:class:`~fsmtune.tune.optimize.Problem` gets from a simulated horizon have a closed form in the
steady state (:func:`fsmtune.sim.analysis.steady_state_terms`): ``a²·|S|²/2`` per sine plus the
noise's H2 term, microseconds per candidate. :class:`LinearProblem` is the same objective as
``Problem`` — ``log J`` with the rate penalty, the robust-ratio penalty on the cost variants,
the constraint penalty of the linear checks — on that cost, so the global stage and the polish
see one function and no graph is built or compiled. For the ADRC kinds the same cost of the
*linear part* ranks the observer choices and gives the polish its start
(docs/tuning.md#analytic-cost).
"""
from __future__ import annotations

import math

import numpy as np

from ..controllers.base import ParamSet
from ..sim.analysis import excitable_radius, steady_state_terms
from .constraints import LinearChecks
from .optimize import BAD, RATE_WEIGHT, Problem, _ROBUST

__all__ = ["LinearProblem", "is_linear_loop"]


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
    """

    def __init__(self, plant, space, scenarios, *, ts_s, delay_frames, max_sensitivity=2.0,
                 rate_weight=RATE_WEIGHT, variants=(), cost_variants=(), ratio_max=3.0,
                 variant_radius_max=0.999, eps=None):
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
        self.build_s = 0.0
        self.closed_loop = None
        self.n_eval = 0
        self.n_grad = 0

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

    def objective_grad(self, x):
        """``(f, ∂f/∂x)`` by forward differences of :meth:`objective` (a few dimensions, each
        evaluation about a millisecond; the analytic cost is smooth where it is finite)."""
        x = np.asarray(x, dtype=float)
        f = self.objective(x)
        self.n_grad += 1
        if f >= BAD:
            return f, np.zeros_like(x)
        h = 1e-7
        grad = np.zeros_like(x)
        for i in range(len(x)):
            xh = x.copy()
            xh[i] = x[i] + h if x[i] + h <= 1.0 else x[i] - h
            fh = self.objective(xh)
            if fh >= BAD:
                return f, np.zeros_like(x)
            grad[i] = (fh - f) / (xh[i] - x[i])
        return f, grad

