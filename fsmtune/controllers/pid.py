"""Discrete PID baseline with filtered derivative and back-calculation anti-windup
(docs/controllers.md#pid).

::

    e  = r − y
    d  ← tf/(tf + Ts)·d + kd/(tf + Ts)·(e − e_prev)    (backward Euler of kd·s/(tf·s + 1))
    v  = kp·e + i + d + u_ff
    u  = sat(v, u_max)
    i  ← i + Ts·(ki·e + kaw·(u − v))                   (back-calculation: while saturated the
                                                       integrator is pulled back at rate kaw)
    e_prev ← e

Gains: ``kp`` (u per unit of e), ``ki`` (u per unit of e per s), ``kd`` (u·s per unit of e),
``tf_s`` (derivative filter time constant, s; 0 gives a plain backward difference), ``kaw``
(anti-windup tracking rate, 1/s; 0 disables it). The integral term is explicit (``i`` of the
previous sample enters ``v``), so ``C(z) = kp + ki·Ts/(z − 1) + kd·(z − 1)/((tf + Ts)·z − tf)``
while unsaturated. State layout ``[i, d, e_prev]``; order of operations as above.
Defaults: a mild PI for the paper plant (static gain 1.59): ``ki·Ts·k ≈ 0.34``.
"""
from __future__ import annotations

import numpy as np

from . import ilc as _ilc
from .registry import GAINS

__all__ = ["LAW", "PidLaw"]


class PidLaw:
    name = "pid"
    gain_names = ("kp", "ki", "kd", "tf_s", "kaw")
    defaults = {n: GAINS[n].default for n in gain_names}
    default_options = {}

    def state_size(self, ps) -> int:
        return 3

    def state_names(self, ps) -> list:
        return ["i", "d", "e_prev"]

    def init_state(self, ps) -> np.ndarray:
        return np.zeros(3)

    def derive(self, ops, ps, gains) -> dict:
        g = {**self.defaults, **dict(gains)}
        den = g["tf_s"] + ps.ts_s
        g["d_pole"] = g["tf_s"] / den
        g["d_gain"] = g["kd"] / den
        if _ilc.ilc_enabled(ps):
            g.update(_ilc.ilc_derive(ops, ps, g))
        return g

    def caveats(self, ps, gains) -> list:
        return []

    def step(self, ops, ps, g, x, r, y, u_ff=0.0):
        i, d, e_prev = x[0], x[1], x[2]
        e = r - y
        d = g["d_pole"] * d + g["d_gain"] * (e - e_prev)
        v = g["kp"] * e + i + d + u_ff
        u = ops.sat(v, ps.u_max)
        i = i + ps.ts_s * (g["ki"] * e + g["kaw"] * (u - v))
        return [i, d, e], u


LAW = PidLaw()
