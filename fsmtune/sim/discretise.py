"""Exact zero-order-hold discretisation of the plant over one controller period.

See docs/model.md#the-sampled-loop. The plant ``ẍ + a1·ẋ + a0·x = b·v(t − τ) + d(t)`` — or
each mode ``i`` of a modal plant, ``ẍ_i + 2ζ_i·wn_i·ẋ_i + wn_i²·x_i = k_i·wn_i²·(v(t − τ) + d/b)``
with ``y = Σ x_i + feedthrough·v(t − τ)`` (docs/model.md#modal-plant) — is integrated with the
matrix exponential (Euler at the camera rate is unstable for FSM plants, ``a1·Ts`` is of order
6); a fractional plant delay becomes two input taps, the input disturbance ``d`` is integrated
with piecewise-constant sub-steps.
"""
from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

__all__ = ["PlantDiscretisation", "discretise_plant", "plant_ss"]


@dataclass(frozen=True)
class PlantDiscretisation:
    """Exact ZOH discretisation of eq. 1 over one period with sub-steps and input delay.

    ``x_{k+1} = Ad·x_k + G0·v_{k−m} + G1·v_{k−m−1} + Σ_j Phi[:, j]·d_j`` with
    ``x = [x_1, ẋ_1, x_2, ẋ_2, …]`` (one pair per mode) and the sampled output
    ``y_k = C·x_k + feedthrough·v_{k−m−1}`` (the input held just before ``t_k − τ``). ``m``
    whole periods of plant delay; ``G1 = 0`` when the delay is a whole number of periods.
    """

    Ad: np.ndarray
    G0: np.ndarray
    G1: np.ndarray
    Phi: np.ndarray
    m: int
    substeps: int
    C: np.ndarray = None
    feedthrough: float = 0.0

    def __post_init__(self):
        if self.C is None:
            c = np.zeros(self.Ad.shape[0])
            c[0::2] = 1.0
            object.__setattr__(self, "C", c)

    @property
    def nx(self) -> int:
        """Plant states (two per mode)."""
        return int(self.Ad.shape[0])

    @property
    def n_vbuf(self) -> int:
        """Past plant inputs kept in the loop state (``m + 1`` when delayed or with a
        feed-through, else 0)."""
        if self.m == 0 and not np.any(self.G1) and not self.feedthrough:
            return 0
        return self.m + 1

    @functools.cached_property
    def terms(self) -> dict:
        """Where the coefficients act in the loop's plant step: ``{name: [index, …]}`` over
        ``Ad`` (row, column), ``G0``, ``G1`` (row), ``Phi`` (row, sub-step) and
        ``feedthrough`` (``()``), in the order the step uses them. A zero coefficient is left
        out (a single mode keeps all of ``Ad``), so a CasADi graph holds only what acts."""
        nx, M, Ad, G1, Phi = self.nx, self.substeps, self.Ad, self.G1, self.Phi
        return {"Ad": [(r, c) for r in range(nx) for c in range(nx) if nx == 2 or Ad[r, c] != 0.0],
                "G0": list(range(nx)),
                "G1": [r for r in range(nx) if self.n_vbuf and G1[r] != 0.0],
                "Phi": [(r, j) for r in range(nx) for j in range(M) if Phi[r, j] != 0.0],
                "feedthrough": [()] if self.feedthrough else []}

    @functools.cached_property
    def term_sets(self) -> dict:
        """:attr:`terms` as sets (the per-sample loop asks whether a term acts)."""
        return {k: frozenset(v) for k, v in self.terms.items()}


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
        Gives ``a0 = wn²`` (1/s²), ``a1 = 2·ζ·wn`` (1/s), ``b = k·wn²`` (every mode's, for a
        modal plant, whose disturbance enters each mode as the input ``d/b``) and the plant's
        own delay ``delay_s`` (s), discretised as ``m`` whole periods plus a fraction.
    ts_s : float
        Period (s).
    substeps : int
        Number of piecewise-constant values of ``d`` per period (evaluated by the caller at the
        sub-step midpoints, docs/model.md#input-disturbance-sub-steps).
    dx1 : float
        Position feedback of the input disturbance, ``d += dx1·x`` (1/s²; ``x`` the sum of the
        modes' positions), folded into the system matrix so it is integrated exactly.
    dx2 : float
        Velocity feedback of the input disturbance, ``d += dx2·ẋ`` (1/s; ``paper-sim``:
        ``dx2 = −25``, docs/model.md#paper-sim), folded in the same way.

    Returns
    -------
    PlantDiscretisation
    """
    # a tune asks for the same few discretisations dozens of times (scenarios x variants x
    # starts); the matrices are read-only, so one computation can be shared
    return _discretise_cached(plant.model if getattr(plant, "measured", None) is not None else plant,
                              float(ts_s), int(substeps), float(dx1), float(dx2))


@functools.lru_cache(maxsize=256)
def _discretise_cached(plant, ts_s, substeps, dx1, dx2) -> PlantDiscretisation:
    d = _discretise(plant, ts_s, substeps, dx1, dx2)
    for a in (d.Ad, d.G0, d.G1, d.Phi, d.C):
        a.setflags(write=False)
    return d


def _discretise(plant, ts_s: float, substeps: int = 1, dx1: float = 0.0, dx2: float = 0.0
                ) -> PlantDiscretisation:
    """The computation behind :func:`discretise_plant`."""
    A, Bv, Bd = _continuous(plant, dx1, dx2)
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
    C = np.zeros(A.shape[0])
    C[0::2] = 1.0
    return PlantDiscretisation(Ad, G0[:, 0], G1[:, 0], Phi, m, M, C, float(plant.feedthrough))


def _continuous(plant, dx1=0.0, dx2=0.0):
    """``(A, Bv, Bd)`` of the plant in the states ``[x_1, ẋ_1, …]``: input ``v`` and input
    disturbance ``d`` (acceleration of the design model, ``d/b`` as input of every mode)."""
    modes = plant.all_modes
    n = 2 * len(modes)
    A = np.zeros((n, n))
    Bv = np.zeros((n, 1))
    for i, (k, wn, z) in enumerate(modes):
        A[2 * i, 2 * i + 1] = 1.0
        A[2 * i + 1, 2 * i] = -wn * wn
        A[2 * i + 1, 2 * i + 1] = -2.0 * z * wn
        Bv[2 * i + 1, 0] = k * wn * wn
    if len(modes) == 1:
        # the design model itself: keep its coefficients exactly (a0, a1, b as the paper gives)
        A[1, 0], A[1, 1], Bv[1, 0] = -plant.a0, -plant.a1, plant.b
    Bd = Bv / plant.b
    if dx1 or dx2:
        A[:, 0::2] += Bd * dx1
        A[:, 1::2] += Bd * dx2
    return A, Bv, Bd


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
        ``A`` (n×n) with the plant states ``[x_1, ẋ_1, …]`` and, when the plant has a delay
        or a feed-through, the buffer of past inputs ``v_{k−1} … v_{k−m−1}``; ``B`` (n×1),
        ``C`` (1×n, the sampled output), ``D`` (1×1, zero).
    """
    disc = discretise_plant(plant, ts_s)
    nx, nvb = disc.nx, disc.n_vbuf
    n = nx + nvb
    A = np.zeros((n, n))
    B = np.zeros((n, 1))
    A[:nx, :nx] = disc.Ad
    C = np.zeros((1, n))
    C[0, :nx] = disc.C
    if nvb:
        # buffer holds v_{k-1}..v_{k-nvb}; the plant uses v_{k-m} and v_{k-m-1}
        for i, G in ((disc.m, disc.G0), (disc.m + 1, disc.G1)):
            if i == 0:
                B[:nx, 0] += G
            else:
                A[:nx, nx + i - 1] += G
        B[nx, 0] = 1.0
        for i in range(1, nvb):
            A[nx + i, nx + i - 1] = 1.0
        C[0, nx + disc.m] += disc.feedthrough
    else:
        B[:nx, 0] = disc.G0
    return A, B, C, np.zeros((1, 1))
