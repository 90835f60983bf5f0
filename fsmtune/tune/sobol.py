"""Scrambled Sobol points without importing ``scipy.stats``.

The global stage's initial population and the screen of a simulated kind are scrambled Sobol
points (Joe and Kuo's direction numbers, a left linear matrix scramble and a digital shift,
drawn in Gray-code order): the construction of SciPy's ``scipy.stats.qmc.Sobol``, from the
same random draws and the same direction-number table, so the same points bit for bit. Importing
``scipy.stats`` for them costs 0.5-0.8 s in every worker of a tune, before its first task; the
table is read here from SciPy's own data file (a few milliseconds); where a SciPy lays its
files out otherwise, ``scipy.stats.qmc`` makes them.

Reference: S. Joe and F. Y. Kuo, "Remark on algorithm 659: implementing Sobol's quasirandom
sequence generator", ACM TOMS 29(1), 2003; P. Bratley and B. L. Fox, "Algorithm 659", ACM TOMS
14(1), 1988; J. Matoušek, "On the L2-discrepancy for anchored boxes", J. Complexity 14, 1998
(the linear matrix scramble).
"""
from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np

__all__ = ["sobol_points", "de_sobol_population"]

BITS = 30
_TABLE = None


def _table():
    """``(poly, vinit)`` of the direction numbers (SciPy's packaged Joe–Kuo table)."""
    global _TABLE
    if _TABLE is None:
        spec = importlib.util.find_spec("scipy")
        path = Path(next(iter(spec.submodule_search_locations))) / "stats" / "_sobol_direction_numbers.npz"
        with np.load(path) as z:
            _TABLE = (z["poly"].astype(np.int64), z["vinit"].astype(np.int64))
    return _TABLE


def _direction_numbers(dim: int) -> np.ndarray:
    """``dim × BITS`` direction integers, column ``j`` scaled by ``2^(BITS-1-j)``."""
    poly, vinit = _table()
    v = np.zeros((dim, BITS), dtype=np.int64)
    if dim == 0:
        return v
    v[0, :] = 1
    for d in range(1, dim):
        p = int(poly[d])
        m = p.bit_length() - 1  # degree of the primitive polynomial
        v[d, :m] = vinit[d, :m]
        for j in range(m, BITS):
            new = int(v[d, j - m])
            for k in range(m):
                if (p >> (m - 1 - k)) & 1:
                    new ^= int(v[d, j - k - 1]) << (k + 1)
            v[d, j] = new
    return v * (2 ** np.arange(BITS - 1, -1, -1, dtype=np.int64))


def _integers(rng, size) -> np.ndarray:
    """0/1 draws as SciPy's ``rng_integers(rng, 2, size, dtype=uint32)`` makes them."""
    if isinstance(rng, np.random.Generator):
        return rng.integers(0, 2, size=size, dtype=np.uint32).astype(np.int64)
    return rng.randint(0, 2, size=size, dtype=np.uint32).astype(np.int64)


def _scrambled(dim: int, rng) -> tuple[np.ndarray, np.ndarray]:
    """``(direction integers after the linear matrix scramble, digital shift)``; draws the
    shift's bits, then the lower-triangular matrices', from ``rng``."""
    v = _direction_numbers(dim)
    shift = _integers(rng, (dim, BITS)) @ (2 ** np.arange(BITS, dtype=np.int64))
    ltm = np.tril(_integers(rng, (dim, BITS, BITS)))
    ltm[:, np.arange(BITS), np.arange(BITS)] = 1
    # row p of a matrix, read as a binary number with its first column as the top bit
    rows = ltm @ (2 ** np.arange(BITS - 1, -1, -1, dtype=np.int64))  # (dim, BITS)
    bits = (v[:, :, None] >> np.arange(BITS)) & 1  # (dim, BITS of v, bit k)
    out = np.zeros_like(v)
    for p in range(BITS):
        # bit (BITS-1-p) of the scrambled number: parity of the row's bits and v's bits
        rb = (rows[:, p, None] >> np.arange(BITS)) & 1  # (dim, bit k)
        par = np.sum(bits * rb[:, None, :], axis=2) & 1
        out += par << (BITS - 1 - p)
    return out, shift


def _draw(n: int, v: np.ndarray, shift: np.ndarray) -> np.ndarray:
    """The first ``n`` points of the sequence with direction integers ``v``, shifted by
    ``shift`` (Gray-code order: point ``i+1`` flips the direction of the lowest zero bit of
    ``i``)."""
    dim = v.shape[0]
    out = np.empty((n, dim), dtype=np.float64)
    if n == 0:
        return out
    q = shift.astype(np.int64).copy()
    scale = 1.0 / 2 ** BITS
    out[0] = q * scale
    for i in range(n - 1):
        low0 = ((~i) & (i + 1)).bit_length() - 1  # position of the lowest zero bit of i
        q ^= v[:, low0]
        out[i + 1] = q * scale
    return out


def _scipy_table_missing() -> bool:
    try:
        _table()
        return False
    except (OSError, KeyError, TypeError, StopIteration):  # another SciPy layout
        return True


def sobol_points(n: int, dim: int, seed: int) -> np.ndarray:
    """``qmc.Sobol(dim, scramble=True, seed=seed).random(n)``: ``n`` scrambled Sobol points of
    ``[0, 1)^dim`` (the screen's), ``dim`` the dimension and ``seed`` that of the scramble's
    random draws (``numpy.random.default_rng(seed)``)."""
    if _scipy_table_missing():
        from scipy.stats import qmc

        return qmc.Sobol(dim, scramble=True, seed=seed).random(n)
    v, shift = _scrambled(dim, np.random.default_rng(seed))
    return _draw(n, v, shift)


def de_sobol_population(n: int, dim: int, rng: np.random.Generator) -> np.ndarray:
    """The initial population of SciPy's ``differential_evolution(init='sobol', rng=rng)`` of
    ``n`` (a power of two) members in ``dim`` dimensions: the points of a generator spawned
    from ``rng``'s seed sequence, as SciPy spawns it (``rng``'s own stream is not drawn
    from)."""
    if _scipy_table_missing():
        from scipy.stats import qmc

        return qmc.Sobol(dim, scramble=True, seed=rng).random(n)  # (spawns as below)
    bg = rng.bit_generator
    ss = getattr(bg, "seed_seq", None) or bg._seed_seq  # (public from NumPy 1.25)
    child = np.random.Generator(type(bg)(ss.spawn(1)[0]))
    v, shift = _scrambled(dim, child)
    return _draw(n, v, shift)
