"""The adaptive-optics tip/tilt ``integrator`` baseline (docs/controllers.md#integrator).

Single or double integrator, optionally leaky, normalised by the plant's static gain ``k``::

    e     = r - y
    i2   += g2·e/k                      (double integrator; g2 = 0 makes it single)
    u[k]  = leak·u[k-1] + g·e/k + i2    (then saturated; the saturated value is stored,
                                         which is the anti-windup)

A feed-forward ``u_ff`` (parallel ILC) is added before saturation and is *not* integrated: the
state keeps the feedback part of the applied command, ``u_fb = sat(v + u_ff) − u_ff``, so that
``u_ff`` acts at the plant input as an additive signal (process sensitivity), as for every
other kind. With ``u_ff = 0`` this is exactly the law above.

Gains: ``g``, ``g2``, ``leak`` (1 = pure integrator), ``k`` (plant static gain used to
normalise). This module is also the worked example of the law protocol in ``base.py``.
"""
from __future__ import annotations

import numpy as np

from .registry import GAINS

__all__ = ["LAW", "IntegratorLaw"]


class IntegratorLaw:
    name = "integrator"
    gain_names = ("g", "g2", "leak", "k")
    defaults = {n: GAINS[n].default for n in gain_names}
    default_options = {}

    def state_size(self, ps) -> int:
        return 2  # [u_prev (feedback part of the last applied command), i2]

    def state_names(self, ps) -> list:
        return ["u_prev", "i2"]

    def init_state(self, ps) -> np.ndarray:
        return np.zeros(self.state_size(ps))

    def derive(self, ops, ps, gains) -> dict:
        g = {**self.defaults, **gains}
        g["inv_k"] = 1.0 / g["k"]
        from . import ilc as _ilc  # ILC may be added to any feedback kind (option ``ilc``)

        if _ilc.ilc_enabled(ps):
            g.update(_ilc.ilc_derive(ops, ps, g))
        return g

    def caveats(self, ps, gains) -> list:
        return []

    def step(self, ops, ps, g, x, r, y, u_ff=0.0):
        u_prev, i2 = x[0], x[1]
        e = r - y
        i2 = i2 + g["g2"] * e * g["inv_k"]
        u = ops.sat(g["leak"] * u_prev + g["g"] * e * g["inv_k"] + i2 + u_ff, ps.u_max)
        return [u - u_ff, i2], u


LAW = IntegratorLaw()
