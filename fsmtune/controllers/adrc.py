"""The ADRC kinds, composed once from TD + ESO + a feedback law
(docs/controllers.md#controller-kinds).

``adrc``
    traditional ADRC: TD + ESO + Han's NLSEF (:mod:`.nlsef`).
``improved-adrc``
    TD + ESO + the sliding-mode law with adaptive switching gain (:mod:`.smc`).
``improved-adrc-ilc``
    ``improved-adrc`` with ILC enabled (option ``ilc = True``); the learned signal is applied
    by the caller (``u_ff`` for ``ilc_arch='parallel'``, added to ``r`` for ``'serial'``) and
    updated between trials by :func:`fsmtune.controllers.ilc.ilc_update`, so ``step`` is that
    of ``improved-adrc``.

State layout (flat vector; ``nb = 1``, or ``nb = delay_frames`` with ``eso_delay_comp``)::

    [v1, v2, z1, z2, z3, ubuf[0], ..., ubuf[nb-1], (dhat: improved kinds only)]

``v1, v2`` TD; ``z1..z3`` the observer state (with delay compensation: the estimate of the
state ``delay_frames`` samples back); ``ubuf`` the applied (saturated) commands, oldest first,
``ubuf[nb-1] = u[k-1]``; ``dhat`` the adaptive switching gain ``D̂``.

Order of operations in :meth:`AdrcLaw.step` (the C port reproduces it;
docs/controllers.md#one-adrc-sample):

1. ESO update with the newest measurement and the oldest stored input:
   ``z ← Ad·z + Bd·ubuf[0] − L·(z1 − y)`` (``eso_form='han'``), or ``z⁻ = Ad·z + Bd·ubuf[0]``,
   ``z ← z⁻ − L·(z⁻1 − y)`` (``'current'``).
2. Delay compensation only: ``ẑ = z``, then ``ẑ ← Ad·ẑ + Bd·ubuf[i]`` for ``i = 1..nb-1``;
   otherwise ``ẑ = z``.
3. TD: ``fh = fhan(v1 − r, v2, r_td, h)``, ``v1 ← v1 + Ts·v2``, ``v2 ← v2 + Ts·fh``.
4. ``e = v1 − ẑ1``, ``ė = v2 − ẑ2`` (updated TD values), ``F = ctl_m1·ẑ1 + ctl_m2·ẑ2 +
   ctl_m3·ẑ3`` ``= f0(ẑ1, ẑ2) + ẑ3`` with ``f0 = −a0·ẑ1 − a1·ẑ2`` (``ctl_m1 = −a0``,
   ``ctl_m2 = −a1``, ``ctl_m3 = 1``; ``ctl_m1 = ctl_m2 = 0`` for ``eso_model='none'``).
5. Feedback ``u0``: NLSEF ``β1·fal(e, α1, δ) + β2·fal(ė, α2, δ)``, or SMC
   ``s = c·e + ė``, ``u0 = c·ė + λ1·s + μ1·sig(s)^(q1/p1) + D̂·sgn(s)`` with the *current* ``D̂``.
6. ``u = sat((u0 + fh − F)·ctl_inv_b + u_ff, u_max)``, ``ctl_inv_b = 1/b0``: eq. 18 / Han's law
   ``(u0 + fh − f0 − z3)/b0``.
7. SMC only: ``D̂ ← D̂ + Ts·γ1·|s|`` (projected onto ``[0, d_max]`` with ``adaptive='bounded'``).
8. ``ubuf`` shifts left by one and ``ubuf[nb-1] = u``.
"""
from __future__ import annotations

import numpy as np

from . import eso as _eso
from . import ilc as _ilc
from .registry import GAINS
from .nlsef import NLSEF_DEFAULTS, NLSEF_GAINS, nlsef_u0
from .smc import SMC_DEFAULTS, SMC_GAINS, adaptive_option, smc_adapt, smc_u0
from .td import td_update

__all__ = ["AdrcLaw", "ADRC", "IMPROVED_ADRC", "IMPROVED_ADRC_ILC", "TD_DEFAULTS", "ESO_DEFAULTS"]

#: The paper's TD (r = 50 /s², h = 0.01 s).
TD_DEFAULTS = {n: GAINS[n].default for n in ("r", "h")}
#: The paper's ESO bandwidth and plant (b0 = b, a0, a1 of docs/model.md#the-plant).
ESO_DEFAULTS = {n: GAINS[n].default for n in ("w0", "b0", "a0", "a1")}


class AdrcLaw:
    """One ADRC kind: TD + ESO + ``feedback`` (``'nlsef'`` or ``'smc'``).

    Implements the law protocol of :mod:`fsmtune.controllers.base`.
    """

    def __init__(self, name, feedback, default_options):
        self.name = name
        self.feedback = feedback
        self.default_options = dict(default_options)
        fb_gains, fb_defaults = ((NLSEF_GAINS, NLSEF_DEFAULTS) if feedback == "nlsef"
                                 else (SMC_GAINS, SMC_DEFAULTS))
        ilc_gains = _ilc.ILC_GAINS if self.default_options.get("ilc") else ()
        self.gain_names = tuple(TD_DEFAULTS) + tuple(ESO_DEFAULTS) + tuple(fb_gains) + tuple(ilc_gains)
        self.defaults = {**TD_DEFAULTS, **ESO_DEFAULTS, **fb_defaults,
                         **{k: _ilc.ILC_DEFAULTS[k] for k in ilc_gains if k in _ilc.ILC_DEFAULTS}}

    # -- layout ---------------------------------------------------------------------------
    def options(self, ps) -> dict:
        """The effective options: the kind's defaults overridden by ``ps.options``."""
        return {**self.default_options, **dict(ps.options)}

    def _ps(self, ps):
        return ps.with_options(**self.options(ps)) if set(self.default_options) - set(ps.options) else ps

    def _nb(self, ps) -> int:
        _, _, comp = _eso.eso_options(ps)
        return ps.delay_frames if comp else 1

    def state_size(self, ps) -> int:
        ps = self._ps(ps)
        return 5 + self._nb(ps) + (1 if self.feedback == "smc" else 0)

    def state_names(self, ps) -> list:
        ps = self._ps(ps)
        names = ["v1", "v2", "z1", "z2", "z3"] + [f"ubuf{i}" for i in range(self._nb(ps))]
        return names + (["dhat"] if self.feedback == "smc" else [])

    def init_state(self, ps) -> np.ndarray:
        return np.zeros(self.state_size(ps))

    # -- design ---------------------------------------------------------------------------
    def derive(self, ops, ps, gains) -> dict:
        ps = self._ps(ps)
        g = {**self.defaults, **dict(gains)}
        if self.feedback == "smc":
            adaptive_option(ps)
        g.update(_eso.eso_derive(ops, ps, g))
        if _ilc.ilc_enabled(ps):
            g.update(_ilc.ilc_derive(ops, ps, g))
        return g

    def caveats(self, ps, gains) -> list:
        """Warnings about this design (empty list when none), computed from the numbers."""
        from .base import NUMPY

        ps = self._ps(ps)
        g = self.derive(NUMPY, ps, gains)
        out = list(_eso.eso_caveats(ps, g))
        rho_c = self.controller_spectral_radius(ps, gains)
        if rho_c > 1.0 + 1e-6:
            out.append(f"the controller on its own (linear part, measurement as input) has spectral "
                       f"radius {rho_c:.3g} > 1: the loop relies on cancelling the plant model and "
                       "loses stability for small plant errors; check the robustness variants")
        if self.feedback == "smc" and adaptive_option(ps) == "eq20" and float(g["gamma1"]) > 0:
            out.append("adaptive='eq20': D-hat grows without bound under measurement noise "
                       "(|s| never reaches 0); use adaptive='bounded'")
        return out

    def controller_spectral_radius(self, ps, gains) -> float:
        """Spectral radius of the linearised controller's state matrix (``linearize_law``)."""
        from .base import ParamSet, linearize_law

        ps = self._ps(ps)
        A = linearize_law(ParamSet(ps.controller, ps.ts_s, ps.delay_frames, ps.u_max,
                                   {**ps.gains, **dict(gains)}, ps.options))[0]
        return float(np.max(np.abs(np.linalg.eigvals(A)))) if A.size else 0.0

    # -- one sample -----------------------------------------------------------------------
    def step(self, ops, ps, g, x, r, y, u_ff=0.0):
        ps = self._ps(ps)
        nb = self._nb(ps)
        v1, v2 = x[0], x[1]
        z = [x[2], x[3], x[4]]
        ubuf = [x[5 + i] for i in range(nb)]
        # 1-2. observer on the newest measurement, then prediction over the stored inputs
        z = _eso.eso_update(g, z, y, ubuf[0], _eso.eso_form(ps))
        zh = z
        for i in range(1, nb):
            zh = _eso.eso_predict(g, zh, ubuf[i])
        # 3. tracking differentiator
        v1, v2, fh = td_update(ops, ps.ts_s, g["r"], g["h"], v1, v2, r)
        # 4. errors and model part
        e = v1 - zh[0]
        edot = v2 - zh[1]
        f_hat = _eso.eso_cancellation(g, zh)  # = f0(ẑ1, ẑ2) + ẑ3 (Euler)
        # 5. feedback law
        if self.feedback == "smc":
            dhat = x[5 + nb]
            u0, s = smc_u0(ops, g, e, edot, dhat)
        else:
            u0 = nlsef_u0(ops, g, e, edot)
        # 6. total command, saturated (the value the plant and the ESO see)
        u = ops.sat((u0 + fh - f_hat) * g["ctl_inv_b"] + u_ff, ps.u_max)
        x_next = [v1, v2, z[0], z[1], z[2]] + ubuf[1:] + [u]
        # 7. adaptive gain from s[k]
        if self.feedback == "smc":
            x_next.append(smc_adapt(ops, ps, g, dhat, s))
        return x_next, u


ADRC = AdrcLaw("adrc", "nlsef", {"eso_model": "plant", "eso_disc": "euler", "eso_delay_comp": False})
IMPROVED_ADRC = AdrcLaw("improved-adrc", "smc",
                        {"eso_model": "plant", "eso_disc": "euler", "eso_delay_comp": False,
                         "adaptive": "bounded"})
IMPROVED_ADRC_ILC = AdrcLaw("improved-adrc-ilc", "smc",
                            {"eso_model": "plant", "eso_disc": "euler", "eso_delay_comp": False,
                             "adaptive": "bounded", "ilc": True, "ilc_arch": "parallel",
                             "ilc_forget": "paper"})
