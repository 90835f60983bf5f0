"""Han's nonlinear state-error feedback (NLSEF) of traditional ADRC (docs/controllers.md#nlsef).

::

    fal(x, α, δ) = x / δ^(1−α)        if |x| <= δ
                 = |x|^α · sgn(x)      otherwise
    u0 = β1·fal(e, α1, δ) + β2·fal(ė, α2, δ)
    u  = (u0 + fh − f0(z1, z2) − z3) / b0

with ``e = v1 − z1``, ``ė = v2 − z2`` (TD outputs minus ESO estimates). ``fal`` is linear with
slope ``δ^(α−1)`` inside ``|x| <= δ`` and continuous at ``|x| = δ``; near the origin (the
linearisation used for the sensitivity analysis) the NLSEF is therefore the PD law
``β1·δ^(α1−1)·e + β2·δ^(α2−1)·ė``. Han's usual choice is ``0 < α1 < 1 < α2``.
Gains: ``beta1``, ``beta2`` (``u0`` is an acceleration in the units of ``b0·u``, so near the
origin ``β1·δ^(α1−1)`` is in 1/s² and ``β2·δ^(α2−1)`` in 1/s), ``alpha1``, ``alpha2``
(dimensionless), ``delta`` (units of e).
"""
from __future__ import annotations

from .registry import GAINS

__all__ = ["fal", "nlsef_u0", "NLSEF_GAINS", "NLSEF_DEFAULTS"]

NLSEF_GAINS = ("beta1", "beta2", "alpha1", "alpha2", "delta")
#: Linear part equal to the paper's SMC linear part (λ1·c = 2e4, c + λ1 = 300) at δ-scale 1.
NLSEF_DEFAULTS = {n: GAINS[n].default for n in NLSEF_GAINS}


def fal(ops, x, alpha, delta):
    """Han's ``fal(x, α, δ)``; ``δ > 0``. Works on numbers and CasADi symbols.

    The power branch uses ``ops.sig`` semantics written out explicitly, so that
    ``casadi_ops(linear_part=True)`` keeps the linear region (the small-signal slope).

    Parameters
    ----------
    ops : ops namespace (``NUMPY`` or ``casadi_ops()``)
    x : float or symbol
        The error (units of ``e``, or of ``ė`` for the rate term).
    alpha : float or symbol
        Power ``α`` of the outer branch (> 0).
    delta : float or symbol
        Half-width ``δ`` of the linear zone (units of ``x``, > 0).
    """
    lin = x / delta ** (1.0 - alpha)
    ax = ops.fabs(x)
    # |x|^α for |x| > δ only; fmax keeps the power's argument away from 0 (no NaN gradients)
    pw = ops.fmax(ax, delta) ** alpha * ops.sgn(x)
    return ops.if_else(ax <= delta, lin, pw)


def nlsef_u0(ops, g, e, edot):
    """``u0 = β1·fal(e, α1, δ) + β2·fal(ė, α2, δ)`` (before ``fh − f0 − z3`` and ``/b0``).

    Parameters
    ----------
    ops : ops namespace (``NUMPY`` or ``casadi_ops()``)
    g : mapping
        Gains ``beta1``, ``beta2``, ``alpha1``, ``alpha2``, ``delta``.
    e : float or symbol
        ``v1 − z1``: TD reference minus observed position (output units).
    edot : float or symbol
        ``v2 − z2``: TD derivative minus observed velocity (output units/s).
    """
    return (g["beta1"] * fal(ops, e, g["alpha1"], g["delta"])
            + g["beta2"] * fal(ops, edot, g["alpha2"], g["delta"]))
