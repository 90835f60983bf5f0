"""Numeric tools on discrete state spaces: excitable spectral radius, frequency response, the
``Ms`` grid and peak.

One set of tools for the loop analysis (:mod:`fsmtune.sim.analysis`, which re-exports them) and
the tuner's linear checks (:mod:`fsmtune.tune.constraints`), so that the report, the acceptance
test and the optimiser compute stability and ``Ms`` the same way
(docs/model.md#stability, docs/model.md#sensitivity-and-margins). Pure numpy (and
``scipy.linalg`` for the left eigenvectors, the balancing and the Schur form).

:func:`peak_gain` evaluates ``H`` on its ~800 grid points from one eigendecomposition (a sum of
first-order terms, :func:`modal_response`; for a defective or nearly defective ``A``, back
substitution on its Schur form) instead of one linear solve per point, to find the largest
sample; the values it returns are solved (:func:`freq_response`) at the samples near the
maximum and on the refinement, so they are those of the solve over the whole grid.
"""
from __future__ import annotations

import contextlib
import math

import numpy as np

__all__ = ["EXCITABLE_RTOL", "MODAL_COND_MAX", "excitable_radius", "freq_response", "freq_grid",
           "modal_response", "peak_gain"]

#: relative tolerance of the controllability test in :func:`excitable_radius`
EXCITABLE_RTOL = 1e-9

#: largest condition number (1-norm) of the eigenvector matrix that :func:`modal_response`
#: accepts (the error of the modal sum grows with it, ~cond·1e-16 of the residues on nearly
#: defective blocks); :func:`peak_gain` uses the Schur form beyond it
MODAL_COND_MAX = 1e6

# samples whose located |H| is within the fraction _PEAK_TIE (+ cond·_PEAK_TIE_COND for the
# modal sum) of the located maximum are re-evaluated by the solve in peak_gain. On ~1200 random
# stable loops of the tuner's spaces (one to three frames) the modal sum and the Schur form
# differ from the solve by at most 3e-9 of the peak, mostly < 1e-10 (loops with a lightly damped
# pole next to z = 1 are ill-conditioned for every method): thirty times less, so the solve's
# own argmax is among them.
_PEAK_TIE = 1e-7
_PEAK_TIE_COND = 1e-14

# set by :func:`solve_path` (the reference the modal path is tested and benchmarked against)
_SOLVE_ONLY = False


@contextlib.contextmanager
def solve_path():
    """Within this context :func:`peak_gain` always uses the batched solve of
    :func:`freq_response` (the reference for tests and benchmarks of the modal path)."""
    global _SOLVE_ONLY
    old, _SOLVE_ONLY = _SOLVE_ONLY, True
    try:
        yield
    finally:
        _SOLVE_ONLY = old


def excitable_radius(A, B, rtol: float = EXCITABLE_RTOL) -> float:
    """Spectral radius of ``A`` over the modes that the inputs ``B`` can excite.

    An eigenvalue on or outside the unit circle is left out only when it is simple and its left
    eigenvector ``w`` is orthogonal to every input, ``|wᴴ·b_j| ≤ rtol·‖w‖·‖b_j‖`` (the Hautus
    test, insensitive to the very different scales of plant and observer states). Such a mode
    starts at zero in every run of the loop and stays there (a second integrator with zero gain,
    a PID integral with ``ki = 0``). Inside the unit circle nothing is left out, so a stable
    loop's radius is exactly ``max |eig(A)|`` (docs/model.md#stability).

    Parameters
    ----------
    A : array_like, shape (n, n)
        State matrix of a discrete-time system (e.g. a closed loop of
        :func:`fsmtune.sim.analysis.closed_loop_ss`).
    B : array_like, shape (n,) or (n, m)
        Its input columns (all the inputs that drive the loop, e.g. ``[w, r, c]``); zero
        columns are ignored.
    rtol : float
        Relative tolerance of the orthogonality test (:data:`EXCITABLE_RTOL`).

    Returns
    -------
    float
        The radius (< 1: stable over the excitable modes); ``inf`` for non-finite matrices, 0
        for an empty one. When every mode on or outside the circle is left out, the largest
        modulus inside it (0 if none).
    """

    A = np.asarray(A, dtype=float)
    n = A.shape[0]
    if n == 0:
        return 0.0
    B = np.asarray(B, dtype=float).reshape(n, -1)
    if not (np.all(np.isfinite(A)) and np.all(np.isfinite(B))):
        return math.inf
    lam = np.linalg.eigvals(A)
    mag = np.abs(lam)
    if np.max(mag) < 1.0:
        return float(np.max(mag))
    return _hautus_radius(A, B, rtol)


def _hautus_radius(A, B, rtol=EXCITABLE_RTOL):
    """The part of :func:`excitable_radius` for a finite ``A`` (n ≥ 1) with an eigenvalue on or
    outside the unit circle, ``B`` of shape (n, m): the Hautus test on its left eigenvectors."""
    from scipy.linalg import eig

    n = A.shape[0]
    lam, W = eig(A, left=True, right=False)
    mag = np.abs(lam)
    cols = np.linalg.norm(B, axis=0)
    Bn = B[:, cols > 0] / cols[cols > 0]
    keep = np.ones(n, dtype=bool)
    out = np.flatnonzero(mag >= 1.0)
    # all the modes at once; a mode whose test value is within 1e-6 of rtol (far more than the
    # rounding differences between the two evaluations) is decided one by one as before
    simple = (np.abs(lam[None, :] - lam[out, None])
              <= 1e-8 * np.maximum(1.0, mag[out])[:, None]).sum(axis=1) == 1
    if Bn.shape[1] == 0:
        keep[out[simple]] = False
        out = out[:0]
    else:
        Wo = W[:, out]
        t = np.abs((Wo / np.linalg.norm(Wo, axis=0)).conj().T @ Bn).max(axis=1)
        keep[out[simple & (t < rtol * (1.0 - 1e-6))]] = False
        out = out[simple & (np.abs(t - rtol) <= 1e-6 * rtol)]
    for i in out:
        w = W[:, i] / np.linalg.norm(W[:, i])
        if np.max(np.abs(w.conj() @ Bn)) <= rtol:
            keep[i] = False
    return float(np.max(mag[keep])) if np.any(keep) else float(np.max(mag[mag < 1.0], initial=0.0))


def freq_response(A, b, c, d, z):
    """``c·(zI − A)⁻¹·b + d`` at the complex points ``z`` (one batched solve).

    Parameters
    ----------
    A : numpy.ndarray, shape (n, n)
        State matrix (discrete time).
    b : array_like, shape (n,)
        One input column.
    c : array_like, shape (n,)
        One output row.
    d : float
        Feedthrough from that input to that output.
    z : complex or array_like of complex
        Points of the z-plane, typically ``exp(j·ω·Ts)`` with ``ω`` in rad/s and ``Ts`` in s.

    Returns
    -------
    numpy.ndarray of complex
        The transfer function at each point (shape of ``np.atleast_1d(z)``), in the output's
        unit per input unit.
    """

    z = np.atleast_1d(np.asarray(z, dtype=complex))
    n = A.shape[0]
    if n == 0:
        return np.full(z.shape, complex(d))
    M = z[:, None, None] * np.eye(n)[None] - A[None]
    rhs = np.ascontiguousarray(np.broadcast_to(np.asarray(b, dtype=complex), (len(z), n)))[..., None]
    x = np.linalg.solve(M, rhs)[..., 0]
    # elementwise product, not ``x @ c``: a BLAS call here is slowed badly by thread
    # contention on a loaded 2-core machine (measured 6x)
    return (x * np.asarray(c)[None, :]).sum(axis=1) + d


# _core by the nonzero patterns of (A, b, c): within one tuning run they hardly change
_CORES: dict = {}


def _core(A, b, c):
    """Indices of the states that ``b`` reaches and that reach ``c`` through the nonzero pattern
    of ``A``. The others do not enter ``c·(zI − A)⁻¹·b`` at all (they stay exactly zero, or
    are never seen): dropping them is exact, and it removes the loop's decoupled defective
    blocks (a tracking differentiator's double pole, unused states at 0) that would make the
    eigenvector matrix singular."""
    S = A != 0
    key = (A.shape[0], S.tobytes(), (b != 0).tobytes(), (c != 0).tobytes())
    hit = _CORES.get(key)
    if hit is not None:
        return hit

    def closure(S, seed):
        r = seed
        while True:
            r2 = r | S[:, r].any(axis=1)
            if np.array_equal(r2, r):
                return r
            r = r2

    hit = np.flatnonzero(closure(S, b != 0) & closure(S.T, c != 0))
    if len(_CORES) >= 1024:
        _CORES.clear()
    _CORES[key] = hit
    return hit


def _balanced_core(A, b, c):
    """``(Ab, bb, cb)``: the states of :func:`_core`, balanced by powers of two without
    permutation (``Ab = T⁻¹·A_k·T`` exactly, ``bb = T⁻¹·b_k``, ``cb = c_k·T``), or ``None`` for
    non-finite matrices."""
    from scipy.linalg.lapack import dgebal

    A = np.asarray(A, dtype=float)
    b = np.asarray(b, dtype=float)
    c = np.asarray(c, dtype=float)
    if not (np.all(np.isfinite(A)) and np.all(np.isfinite(b)) and np.all(np.isfinite(c))):
        return None
    k = _core(A, b, c)
    if k.size == 0:
        return np.zeros((0, 0)), np.zeros(0), np.zeros(0)
    Ab, _, _, s, info = dgebal(A[np.ix_(k, k)], scale=1, permute=0)
    if info != 0:
        return None
    return Ab, b[k] / s, c[k] * s


def _modal(core, max_cond=MODAL_COND_MAX):
    """``(λ, r, cond)`` of a :func:`_balanced_core`: ``cb·(zI − Ab)⁻¹·bb = Σ_i r_i/(z − λ_i)``
    and ``cond`` the condition number of the eigenvector matrix; ``None`` beyond ``max_cond``."""
    Ab, bb, cb = core
    if Ab.shape[0] == 0:
        return np.zeros(0, dtype=complex), np.zeros(0, dtype=complex), 1.0
    try:
        lam, V = np.linalg.eig(Ab)
        Vi = np.linalg.inv(V)
    except np.linalg.LinAlgError:
        return None
    cond = np.abs(V).sum(axis=0).max() * np.abs(Vi).sum(axis=0).max()
    if not cond <= max_cond:
        return None
    return lam, (cb @ V) * (Vi @ bb), float(cond)


def _modal_eval(modal, d, z):
    lam, r, _ = modal
    # elementwise and summed, not a matrix product (see freq_response)
    return (r[None, :] / (z[:, None] - lam[None, :])).sum(axis=1) + d


def _schur_eval(T, g, h, d, z):
    """``h·(zI − T)⁻¹·g + d`` for an upper triangular ``T``: back substitution, vectorised
    over the points ``z``."""
    n = T.shape[0]
    R = np.empty((n, len(z)), dtype=complex)
    R[:] = g[:, None]
    out = np.full(len(z), complex(d))
    for k in range(n - 1, -1, -1):
        xk = R[k] / (z - T[k, k])
        out += h[k] * xk
        if k:
            R[:k] += T[:k, k, None] * xk[None, :]
    return out


def _locator(A, b, c, d):
    """``(H, tie)``: an evaluation of ``c·(zI − A)⁻¹·b + d`` at many points for the search of
    :func:`peak_gain`, and the fraction of the peak within which it may misorder samples
    against the solve; ``None`` for non-finite matrices. The modal sum where the eigenvector
    matrix is well conditioned, else back substitution on the complex Schur form (any ``A``,
    defective ones included: the loops with a delay-compensated observer)."""
    from scipy.linalg import schur

    core = _balanced_core(A, b, c)
    if core is None:
        return None
    modal = _modal(core)
    if modal is not None:
        return (lambda z: _modal_eval(modal, d, z)), _PEAK_TIE + modal[2] * _PEAK_TIE_COND
    Ab, bb, cb = core
    T, Q = schur(Ab, output="complex")
    g, h = Q.conj().T @ bb, cb @ Q
    return (lambda z: _schur_eval(T, g, h, d, z)), _PEAK_TIE


def modal_response(A, b, c, d, max_cond=MODAL_COND_MAX):
    """``c·(zI − A)⁻¹·b + d`` as a sum of first-order terms ``Σ_i r_i/(z − λ_i) + d`` from one
    eigendecomposition, or ``None`` where that is not accurate.

    Only the states that ``b`` reaches and ``c`` sees (through the nonzero pattern of ``A``)
    are kept, and their matrix is balanced (an exact diagonal similarity by powers of two)
    before ``A = V·Λ·V⁻¹``; then ``r_i = (c·V)_i·(V⁻¹·b)_i``. The evaluation at ``N`` points
    costs ``N·n`` divisions instead of ``N`` linear solves.

    Parameters
    ----------
    A : numpy.ndarray, shape (n, n)
        State matrix (discrete time).
    b : array_like, shape (n,)
        One input column.
    c : array_like, shape (n,)
        One output row.
    d : float
        Feedthrough from that input to that output.
    max_cond : float
        Largest accepted condition number (1-norm) of the eigenvector matrix of the kept,
        balanced states (:data:`MODAL_COND_MAX`).

    Returns
    -------
    callable or None
        ``H(z)`` for an array of complex points ``z`` (the values of :func:`freq_response`
        to rounding), or ``None`` when the matrices are not finite, the kept part of ``A`` is
        defective or its eigenvector matrix is worse conditioned than ``max_cond``.
    """
    core = _balanced_core(A, b, c)
    modal = None if core is None else _modal(core, max_cond)
    if modal is None:
        return None
    d = complex(d)
    return lambda z: _modal_eval(modal, d, np.atleast_1d(np.asarray(z, dtype=complex)))


def freq_grid(ts_s, n_log=500, n_lin=300):
    """The frequency grid of the ``Ms`` computation: log-spaced over four decades below
    Nyquist plus linear, so that both low-frequency and near-Nyquist peaks are sampled.

    Parameters
    ----------
    ts_s : float
        Sampling period (s); Nyquist is ``π/ts_s`` rad/s.
    n_log : int
        Log-spaced points from ``1e-4·π/ts_s`` to ``π/ts_s``.
    n_lin : int
        Linearly spaced points from ``π/(n_lin·ts_s)`` to ``π/ts_s``.

    Returns
    -------
    numpy.ndarray
        Sorted, unique angular frequencies (rad/s).
    """

    wn = math.pi / ts_s
    return np.unique(np.concatenate([np.logspace(math.log10(wn) - 4, math.log10(wn), n_log),
                                     np.linspace(wn / n_lin, wn, n_lin)]))


def peak_gain(A, b, c, d, ts_s, grid=None):
    """``(max_ω |H(e^{jωTs})|, ω at the peak)``, on :func:`freq_grid` and refined on 41 points
    between the grid neighbours of the largest sample (sharp peaks of lightly damped loops).
    The one ``Ms`` computation of the package (docs/model.md#sensitivity-and-margins).
    The largest grid sample is located with :func:`modal_response` when that accepts the
    system, else on the Schur form of ``A``; every value returned is computed by
    :func:`freq_response`, as if it had been applied to the whole grid.

    Parameters
    ----------
    A, b, c, d : arrays and a float
        The single-input single-output system ``H`` (as for :func:`freq_response`): ``A``
        (n×n), ``b`` (n), ``c`` (n), ``d`` a scalar; for ``Ms``, the map from ``w`` to
        ``y_true`` of the closed loop.
    ts_s : float
        Sampling period (s).
    grid : array_like, optional
        Angular frequencies (rad/s, sorted) to use instead of ``freq_grid(ts_s)``.

    Returns
    -------
    (float, float)
        The peak gain (output unit per input unit; for ``S`` dimensionless) and its angular
        frequency (rad/s).
    """

    w = freq_grid(ts_s) if grid is None else grid
    return _peak_gain(A, b, c, d, ts_s, w, np.exp(1j * w * ts_s))


def _peak_gain(A, b, c, d, ts_s, w, z):
    """:func:`peak_gain` on the grid ``w`` with its points ``z = exp(j·w·Ts)`` given."""
    loc = None if _SOLVE_ONLY else _locator(A, b, c, d)
    Hm = None if loc is None else np.abs(loc[0](z))
    if Hm is None or not np.all(np.isfinite(Hm)):
        H = np.abs(freq_response(A, b, c, d, z))
        i = int(np.argmax(H))
        wf = np.linspace(w[max(i - 1, 0)], w[min(i + 1, len(w) - 1)], 41)
        Hf = np.abs(freq_response(A, b, c, d, np.exp(1j * wf * ts_s)))
        j = int(np.argmax(Hf))
        best = (float(H[i]), float(w[i])) if H[i] >= Hf[j] else (float(Hf[j]), float(wf[j]))
        return _other_peaks(A, b, c, d, ts_s, w, H, i, best)
    # The solve's argmax (first maximum, as np.argmax) is among the samples whose located value
    # is within the tie band of the located maximum: only those are solved, on the grid and on
    # the refinement, so the indices and values are the full solve's.
    evaluate, tie = loc
    cand = np.flatnonzero(Hm >= np.max(Hm) * (1.0 - tie))
    Hi = None
    if cand.size == 1:
        i = int(cand[0])
    else:
        Hc = np.abs(freq_response(A, b, c, d, z[cand]))
        j = int(np.argmax(Hc))
        i, Hi = int(cand[j]), Hc[j]
    wf = np.linspace(w[max(i - 1, 0)], w[min(i + 1, len(w) - 1)], 41)
    zf = np.exp(1j * wf * ts_s)
    Hfm = np.abs(evaluate(zf))
    fc = (np.flatnonzero(Hfm >= np.max(Hfm) * (1.0 - tie)) if np.all(np.isfinite(Hfm))
          else np.arange(len(zf)))
    Hs = np.abs(freq_response(A, b, c, d, zf[fc] if Hi is not None else np.concatenate([z[i:i + 1], zf[fc]])))
    if Hi is None:
        Hi, Hs = Hs[0], Hs[1:]
    jj = int(np.argmax(Hs))
    j = int(fc[jj])
    best = (float(Hi), float(w[i])) if Hi >= Hs[jj] else (float(Hs[jj]), float(wf[j]))
    return _other_peaks(A, b, c, d, ts_s, w, Hm if np.all(np.isfinite(Hm)) else None, i, best)


#: secondary grid peaks refined besides the largest one, and how far below it they may be
_OTHER_PEAKS, _OTHER_BAND = 2, 0.9


def _other_peaks(A, b, c, d, ts_s, w, H, i, best):
    """``best`` or a larger peak found by refining the next-largest local maxima of the grid
    samples ``H`` (within :data:`_OTHER_BAND` of the largest). Two nearly equal resonances
    then give the larger one whichever grid sample happens to be highest, so the peak is a
    continuous function of the loop (a jump between them would stall a gradient search)."""
    if H is None or len(H) < 3:
        return best
    inner = (H[1:-1] >= H[:-2]) & (H[1:-1] >= H[2:])
    peaks = np.flatnonzero(inner) + 1
    peaks = peaks[(np.abs(peaks - i) > 1) & (H[peaks] >= _OTHER_BAND * H[i])]
    if peaks.size == 0:
        return best
    for k in peaks[np.argsort(H[peaks])[::-1][:_OTHER_PEAKS]]:
        wf = np.linspace(w[k - 1], w[k + 1], 41)
        Hf = np.abs(freq_response(A, b, c, d, np.exp(1j * wf * ts_s)))
        j = int(np.argmax(Hf))
        if Hf[j] > best[0]:
            best = (float(Hf[j]), float(wf[j]))
    return best
