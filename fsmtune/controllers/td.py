"""Han's tracking differentiator (TD), eq. 3–6 (docs/controllers.md#tracking-differentiator).

The discrete TD follows the reference ``r`` with a double integrator driven by Han's
time-optimal synthesis function ``fhan``::

    fh  = fhan(v1 − r, v2, r_td, h)
    v1 += Ts·v2
    v2 += Ts·fh

(``v1`` advances with the *old* ``v2``). ``v1`` is the smoothed reference, ``v2`` its
derivative and ``fh`` its second derivative.
``r_td`` (gain ``r``, units of reference/s²) is the speed factor — the largest acceleration the
TD may use; ``h`` (s) is the filter factor. ``h = Ts`` gives the discrete time-optimal tracker;
``h > Ts`` smooths more. The paper: ``r = 50``, ``h = 0.01``. With ``h = Ts`` a step is reached within
``2·sqrt(|step|/r_td)`` plus two samples; because ``v1`` advances with the old ``v2`` (not the
exact double-integrator update ``v1 += Ts·v2 + Ts²/2·fh``) the last sample may overshoot by at
most ``r_td·Ts²/8`` (tests/test_controllers_td.py).

Two algebraic forms of ``fhan`` are implemented — the classic one (:func:`fhan`) and the one
of Han (2009, IEEE TIE 56(3), eq. 3–6 of the seed paper) written with
``(sgn(y+d) − sgn(y−d))/2`` indicator terms. They are the same function
(tests/test_controllers_td.py checks this); the classic form is the one the laws use and the C
port mirrors.

Guards: ``r_td = 0`` gives ``fhan = 0`` (the TD holds still); ``h = 0`` gives the
continuous-time bang-bang limit ``−r_td·sgn(x1 + x2·|x2|/(2·r_td))``. Both guards are written
with ``ops.if_else`` and safe denominators so that they also hold for CasADi symbols.
"""
from __future__ import annotations

__all__ = ["fhan", "td_update"]


def _safe(ops, x):
    """``x`` where positive, 1 elsewhere: a denominator that never divides by zero."""
    return ops.if_else(x > 0, x, 1.0 + 0.0 * x)


def fhan(ops, x1, x2, r, h):
    """Han's ``fhan(x1, x2, r, h)`` in the classic form (eq. 3–6).

    Parameters
    ----------
    ops : ops namespace (``NUMPY`` or ``casadi_ops()``)
    x1 : float or symbol
        Position error ``v1 − r`` (reference units).
    x2 : float or symbol
        Velocity ``v2`` (reference units/s).
    r : float or symbol
        Speed factor ``r_td`` (reference units/s², >= 0).
    h : float or symbol
        Filter factor (s, >= 0).

    Returns
    -------
    The acceleration command (reference units/s²), ``|fhan| <= r``.
    """
    d = r * h
    d0 = h * d
    y = x1 + h * x2
    a0 = ops.sqrt(d * d + 8.0 * r * ops.fabs(y))
    a_outer = x2 + (a0 - d) / 2.0 * ops.sgn(y)
    a_inner = x2 + y / _safe(ops, h)
    a = ops.if_else(ops.fabs(y) > d0, a_outer, a_inner)
    f = ops.if_else(ops.fabs(a) > d, -r * ops.sgn(a), -r * a / _safe(ops, d))
    # guards: r = 0 -> no action; h = 0 (r > 0) -> continuous time-optimal switching curve
    f_h0 = -r * ops.sgn(x1 + x2 * ops.fabs(x2) / (2.0 * _safe(ops, r)))
    f = ops.if_else(h > 0, f, f_h0)
    return ops.if_else(r > 0, f, 0.0 * f)


def td_update(ops, ts, r_td, h, v1, v2, ref):
    """One TD sample (eq. 3–6): returns ``(v1_next, v2_next, fh)``.

    ``fh`` is computed from the *current* ``(v1, v2)``; then ``v1 += Ts·v2`` and
    ``v2 += Ts·fh`` (in this order, ``v1`` with the old ``v2``).

    Parameters
    ----------
    ops : ops namespace (``NUMPY`` or ``casadi_ops()``)
    ts : float
        Sample time ``Ts`` (s).
    r_td : float or symbol
        Speed factor (gain ``r``, reference units/s²).
    h : float or symbol
        Filter factor (s).
    v1, v2 : float or symbol
        TD state: smoothed reference (reference units) and its derivative (reference units/s).
    ref : float or symbol
        The reference ``r`` of this sample.
    """
    fh = fhan(ops, v1 - ref, v2, r_td, h)
    return v1 + ts * v2, v2 + ts * fh, fh
