"""The model fitted by :func:`~fsmtune.identify.plant_fit.fit_plant` and its residual
(docs/model.md#plant-identification).

``G(s) = e^(−s·tau)·Σ_i k_i·wn_i²/(s² + 2·zeta_i·wn_i·s + wn_i²)``. The fit's parameter vector
is ``x = [tau?, (k, ln wn, ln zeta) per mode]``: ``wn`` and ``zeta`` are fitted as logarithms,
so they stay positive and a relative step means the same at any size.
"""
from __future__ import annotations

import math

import numpy as np


def _model(w, tau, modes) -> np.ndarray:
    """Complex response at ``w`` (rad/s) of the delayed sum of second-order ``modes``
    (``(k, wn, zeta)`` triples)."""
    s = 1j * w
    g = np.zeros_like(s)
    for k, wn, z in modes:
        g = g + k * wn * wn / (s * s + 2.0 * z * wn * s + wn * wn)
    return g * np.exp(-s * tau)


def _unpack(x, fit_delay):
    """x = [tau?, (k, ln wn, ln zeta) per mode] -> (tau, [(k, wn, zeta), ...])."""
    if fit_delay:
        tau, rest = x[0], x[1:]
    else:
        tau, rest = 0.0, x
    modes = [(rest[3 * i], math.exp(rest[3 * i + 1]), math.exp(rest[3 * i + 2]))
             for i in range(len(rest) // 3)]
    return tau, modes


class _Problem:
    """Weighted complex log residual and its analytic Jacobian."""

    def __init__(self, w, H, weights, fit_delay):
        self.w = w
        self.s = 1j * w
        self.logH = np.log(H)
        self.wt = weights
        self.fit_delay = fit_delay

    def parts(self, x):
        """``(tau, [(k, wn, zeta, D, N) per mode], G)``: each mode's denominator ``D`` and
        term ``N``, and the undelayed model ``G = Σ N`` (shared by residual and Jacobian)."""
        tau, modes = _unpack(x, self.fit_delay)
        s = self.s
        terms = []
        G = np.zeros_like(s)
        for k, wn, z in modes:
            D = s * s + 2.0 * z * wn * s + wn * wn
            N = k * wn * wn / D
            terms.append((k, wn, z, D, N))
            G = G + N
        return tau, terms, G

    def complex_residual(self, x):
        """Unweighted ``log(H / G(jw))``, imaginary part (phase) wrapped to (−pi, pi]."""
        tau, _, G = self.parts(x)
        r = self.logH - np.log(G) + self.s * tau
        # wrap the phase part to (-pi, pi]: log(H/G) on the principal branch
        r = r.real + 1j * np.angle(np.exp(1j * r.imag))
        return r

    def residual(self, x):
        """Weighted residual as a real vector: real parts, then imaginary parts."""
        r = self.complex_residual(x) * self.wt
        return np.concatenate([r.real, r.imag])

    def jac(self, x):
        """Jacobian of :meth:`residual` (``2N × len(x)``)."""
        tau, terms, G = self.parts(x)
        s = self.s
        cols = []
        if self.fit_delay:
            cols.append(s)  # d r / d tau = +s
        for k, wn, z, D, N in terms:
            dk = -(N / k) / G if k != 0 else -(wn * wn / D) / G
            dlnwn = -(N * (2.0 - (2.0 * z * wn * s + 2.0 * wn * wn) / D)) / G
            dlnz = -(N * (-(2.0 * z * wn * s) / D)) / G
            cols += [dk, dlnwn, dlnz]
        J = np.stack(cols, axis=1) * self.wt[:, None]
        return np.concatenate([J.real, J.imag], axis=0)
