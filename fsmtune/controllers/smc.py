"""The improved control law: sliding surface, reaching law and adaptive switching gain
(eq. 14–20, signs made consistent so that the sliding dynamics are eq. 17;
docs/controllers.md#improved-adrc-law).

::

    e = v1 − z1,  ė = v2 − z2,  s = c·e + ė                                  (eq. 14)
    u = (c·ė + fh − f0(z1, z2) + λ1·s + μ1·sig(s)^(q1/p1) + D̂·sgn(s) − z3) / b0   (eq. 18)
    D̂[k+1] = D̂[k] + Ts·γ1·|s[k]|                                            (eq. 20)

``sig(s)^a = |s|^a·sgn(s)`` (eq. 15). Option ``adaptive``: ``'bounded'`` (default) projects
``D̂[k+1]`` onto ``[0, d_max]`` — under measurement noise ``|s|`` never reaches 0 and eq. 20
makes ``D̂`` grow without bound; ``'eq20'`` is eq. 20 as written. ``D̂`` is in the units of
``b0·u`` (plant acceleration), as are ``λ1·s`` and ``μ1·sig(s)``.

Gains: ``c`` (1/s), ``lambda1`` (1/s), ``mu1``, ``q1``, ``p1`` (exponent ``q1/p1``, the paper
5/7), ``gamma1``, ``d_max``.

With ``ops.linear_part`` the fractional and switching terms are dropped (``sig`` returns 0,
``sgn`` is flat at 0, and ``D̂`` is held at zero) so that a Jacobian at the origin is the linear
part of the law: ``(c·ė + fh − f0 + λ1·s − z3)/b0``.
"""
from __future__ import annotations

from .registry import GAINS, OPTIONS

__all__ = ["ADAPTIVE", "SMC_GAINS", "SMC_DEFAULTS", "smc_u0", "smc_adapt", "adaptive_option"]

ADAPTIVE = OPTIONS["adaptive"].values
SMC_GAINS = ("c", "lambda1", "mu1", "q1", "p1", "gamma1", "d_max")
#: The paper's gains (gamma1 not given there: 1, as in the presets); d_max in units of b0·u.
SMC_DEFAULTS = {n: GAINS[n].default for n in SMC_GAINS}


def adaptive_option(ps):
    """The option ``adaptive`` of the parameter set ``ps`` (default ``'bounded'``), validated:
    another value is a ``ValueError`` listing :data:`ADAPTIVE`."""
    v = ps.option("adaptive", "bounded")
    if v not in ADAPTIVE:
        raise ValueError(f"option adaptive={v!r} is not valid; valid: {', '.join(map(repr, ADAPTIVE))}")
    return v


def smc_u0(ops, g, e, edot, dhat):
    """The feedback part ``c·ė + λ1·s + μ1·sig(s)^(q1/p1) + D̂·sgn(s)`` and ``s``.

    Returns ``(u0, s)``; the caller adds ``fh − f0 − z3`` and divides by ``b0``.

    Parameters
    ----------
    ops : ops namespace (``NUMPY`` or ``casadi_ops()``)
    g : mapping
        Gains ``c``, ``lambda1``, ``mu1``, ``q1``, ``p1``.
    e : float or symbol
        ``v1 − z1``: TD reference minus observed position (output units).
    edot : float or symbol
        ``v2 − z2``: TD derivative minus observed velocity (output units/s).
    dhat : float or symbol
        The current adaptive switching gain ``D̂`` (units of ``b0·u``).
    """
    s = g["c"] * e + edot
    u0 = (g["c"] * edot + g["lambda1"] * s + g["mu1"] * ops.sig(s, g["q1"] / g["p1"])
          + dhat * ops.sgn(s))
    return u0, s


def smc_adapt(ops, ps, g, dhat, s):
    """``D̂[k+1]`` from ``D̂[k]`` and ``s[k]`` (eq. 20, optionally projected onto [0, d_max]).

    Parameters
    ----------
    ops : ops namespace
        With ``ops.linear_part`` the result is 0 (``D̂`` held at zero).
    ps : ParamSet
        ``ts_s`` and the option ``adaptive`` (``'bounded'`` projects onto ``[0, d_max]``).
    g : mapping
        Gains ``gamma1`` and ``d_max``.
    dhat : float or symbol
        ``D̂[k]`` (units of ``b0·u``).
    s : float or symbol
        The sliding variable ``s[k] = c·e + ė`` of the same sample (output units/s).
    """
    if ops.linear_part:
        return 0.0 * dhat
    d_next = dhat + ps.ts_s * g["gamma1"] * ops.fabs(s)
    if adaptive_option(ps) == "bounded":
        d_next = ops.fmin(ops.fmax(d_next, 0.0), g["d_max"])
    return d_next
