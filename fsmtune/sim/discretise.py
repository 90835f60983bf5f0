"""Exact zero-order-hold discretisation of the plant over one controller period.

See docs/model.md#the-sampled-loop. The plant ``ẍ + a1·ẋ + a0·x = b·v(t − τ) + d(t)`` is
integrated with the matrix exponential (Euler at the camera rate is unstable for FSM plants,
``a1·Ts`` is of order 6); a fractional plant delay becomes two input taps, the input
disturbance ``d`` is integrated with piecewise-constant sub-steps.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["PlantDiscretisation", "discretise_plant", "plant_ss"]


@dataclass(frozen=True)
class PlantDiscretisation:
    """Exact ZOH discretisation of eq. 1 over one period with sub-steps and input delay.

    ``x_{k+1} = Ad·x_k + G0·v_{k−m} + G1·v_{k−m−1} + Σ_j Phi[:, j]·d_j`` with ``x = [x, ẋ]``.
    ``m`` whole periods of plant delay; ``G1 = 0`` when the delay is a whole number of periods.
    """

    Ad: np.ndarray
    G0: np.ndarray
    G1: np.ndarray
    Phi: np.ndarray
    m: int
    substeps: int

    @property
    def n_vbuf(self) -> int:
        """Past plant inputs kept in the loop state (``m + 1`` when delayed, else 0)."""
        return 0 if (self.m == 0 and not np.any(self.G1)) else self.m + 1


def _expm_int(A, B, h):
    """``(e^{A·h}, ∫_0^h e^{A·s} ds·B)`` via the augmented matrix exponential (exact ZOH)."""
    from scipy.linalg import expm

    n, p = A.shape[0], B.shape[1]
    M = np.zeros((n + p, n + p))
    M[:n, :n] = A
    M[:n, n:] = B
    E = expm(M * h)
    return E[:n, :n], E[:n, n:]


def discretise_plant(plant, ts_s: float, substeps: int = 1, dx1: float = 0.0, dx2: float = 0.0
                     ) -> PlantDiscretisation:
    """Discretise ``ẍ + a1·ẋ + a0·x = b·v(t − delay) + dx1·x + dx2·ẋ + d(t)`` exactly.

    See docs/model.md#plant-discretisation and docs/model.md#fractional-plant-delay.

    Parameters
    ----------
    plant : PlantModel
        Gives ``a0 = wn²`` (1/s²), ``a1 = 2·ζ·wn`` (1/s), ``b = k·wn²`` and the plant's own
        delay ``delay_s`` (s), discretised as ``m`` whole periods plus a fraction.
    ts_s : float
        Period (s).
    substeps : int
        Number of piecewise-constant values of ``d`` per period (evaluated by the caller at the
        sub-step midpoints, docs/model.md#input-disturbance-sub-steps).
    dx1 : float
        Position feedback of the input disturbance, ``d += dx1·x`` (1/s²), folded into the
        system matrix so it is integrated exactly.
    dx2 : float
        Velocity feedback of the input disturbance, ``d += dx2·ẋ`` (1/s; ``paper-sim``:
        ``dx2 = −25``, docs/model.md#paper-sim), folded in the same way.

    Returns
    -------
    PlantDiscretisation
    """
    A = np.array([[0.0, 1.0], [-plant.a0 + dx1, -plant.a1 + dx2]])
    Bv = np.array([[0.0], [plant.b]])
    Bd = np.array([[0.0], [1.0]])
    M = int(substeps)
    h = ts_s / M
    Ah, Bdh = _expm_int(A, Bd, h)
    Ad = np.linalg.matrix_power(Ah, M)
    Phi = np.column_stack([np.linalg.matrix_power(Ah, M - 1 - j) @ Bdh[:, 0] for j in range(M)])
    tau = float(plant.delay_s)
    m = int(math.floor(tau / ts_s + 1e-12))
    frac = tau - m * ts_s
    if frac <= 1e-12 * ts_s:
        _, G0 = _expm_int(A, Bv, ts_s)
        G1 = np.zeros_like(G0)
    else:
        # v_{k-m} acts over [t_k + frac, t_{k+1}), v_{k-m-1} over [t_k, t_k + frac)
        _, G0 = _expm_int(A, Bv, ts_s - frac)
        Ea, Gf = _expm_int(A, Bv, frac)
        E_rest, _ = _expm_int(A, Bv, ts_s - frac)
        G1 = E_rest @ Gf
    return PlantDiscretisation(Ad, G0[:, 0], G1[:, 0], Phi, m, M)


def plant_ss(plant, ts_s):
    """Discrete plant ``v → x(t_k)`` as ``(A, B, C, D)`` (exact ZOH; a plant delay as extra
    input-buffer states), in the convention of :func:`fsmtune.sim.loop.step`.

    Parameters
    ----------
    plant : PlantModel
        The plant, discretised by :func:`discretise_plant` without input disturbance.
    ts_s : float
        Period (s).

    Returns
    -------
    (A, B, C, D) : numpy.ndarray
        ``A`` (n×n) with the states ``[x, ẋ]`` and, when the plant has a delay, the buffer of
        past inputs ``v_{k−1} … v_{k−m−1}``; ``B`` (n×1), ``C`` (1×n, the position), ``D``
        (1×1, zero).
    """
    disc = discretise_plant(plant, ts_s)
    nvb = disc.n_vbuf
    n = 2 + nvb
    A = np.zeros((n, n))
    B = np.zeros((n, 1))
    A[:2, :2] = disc.Ad
    if nvb:
        # buffer holds v_{k-1}..v_{k-nvb}; the plant uses v_{k-m} and v_{k-m-1}
        for i, G in ((disc.m, disc.G0), (disc.m + 1, disc.G1)):
            if i == 0:
                B[:2, 0] += G
            else:
                A[:2, 2 + i - 1] += G
        B[2, 0] = 1.0
        for i in range(1, nvb):
            A[2 + i, 2 + i - 1] = 1.0
    else:
        B[:2, 0] = disc.G0
    C = np.zeros((1, n))
    C[0, 0] = 1.0
    return A, B, C, np.zeros((1, 1))
