"""Linear start of the modal fit: vector fitting (docs/model.md#plant-identification).

All the poles of an order-``N`` model at once, from a linear relaxation (Gustavsen and
Semlyen's vector fitting, itself a Sanathanan–Koerner iteration written in partial fractions):
with the delay removed, ``F = H·e^(s·tau)``, and trial poles ``a_n`` (complex pairs),

    F(s)·(1 + Σ_n c̃_n/(s − a_n)) ≈ Σ_n c_n/(s − a_n) + d

is linear in ``c, d, c̃``; the zeros of ``σ(s) = 1 + Σ c̃_n/(s − a_n)`` (eigenvalues of
``A − b·c̃ᵀ``) are the next poles, unstable ones reflected. Rows are weighted by ``1/|H|``
(times the fit's weights), so the error the iteration minimises is relative, close to the
complex log residual of the nonlinear fit. The first poles sit at the frequencies of ``N``
evenly spaced points of the band (the grid's density, linear or logarithmic), damping 1 %;
the relocation stops early once the poles no longer move (1e-9 relative).

A pole pair with its residues is ``(b + c·s)/(s² + 2·zeta·wn·s + wn²)``; the modal model has
no ``c·s`` term, so the modes' gains ``k_i`` and the feed-through are refitted linearly with
the poles fixed (:func:`modal_start`), and the nonlinear refinement takes it from there.
Only normal equations of a few dozen unknowns are solved (see :mod:`.plant_fit_modal` on tall
factorisations under a loaded multi-threaded BLAS), from designs stored transposed (one row
per unknown) so that the float view of the complex rows is the real-stacked system.
"""
from __future__ import annotations

import math

import numpy as np

from .plant_fit_modal import _normal_t

#: pole relocation iterations (vector fitting converges in a few on a smooth response)
N_ITER = 8


def _lsq_t(At, q):
    """Weighted linear least squares ``min Σ q²·|A·x − y|²`` for real ``x`` from the
    transposed complex design ``At = [Aᵀ; yᵀ]`` (unknowns, then the data, over the points;
    C-contiguous, overwritten by its weighted form): normal equations
    (:func:`.plant_fit_modal._normal_t`; the data row gives ``Aᵀy`` in the same product)
    with column scaling; ``None`` if singular."""
    At *= q
    B = _normal_t(At)
    if not np.all(np.isfinite(B)):  # a non-finite design or data value reaches the products
        return None
    AtA, g = B[:-1, :-1], B[:-1, -1]
    sc = np.sqrt(np.diag(AtA))
    sc[sc == 0] = 1.0
    AtA = AtA / np.outer(sc, sc)
    try:
        x = np.linalg.solve(AtA + 1e-13 * np.eye(AtA.shape[0]), g / sc) / sc
    except np.linalg.LinAlgError:
        return None
    return x if np.all(np.isfinite(x)) else None


def _basis_t(s, poles, out):
    """Real-coefficient partial fractions of the pole pairs ``poles`` (upper half-plane) into
    the rows ``out`` (``2·len(poles) × len(s)``): ``1/(s − a) + 1/(s − a*)`` and
    ``j·(1/(s − a) − 1/(s − a*))`` for each pair."""
    a = 1.0 / (s - poles[:, None])
    b = 1.0 / (s - np.conj(poles)[:, None])
    np.add(a, b, out=out[0::2])
    np.subtract(a, b, out=out[1::2])
    out[1::2] *= 1j
    return out


def _rational_t(s, poles):
    """Design rows (partial fractions, then the constant) of the rational model with the
    pole pairs ``poles``, with one spare row for the data."""
    n = poles.size
    At = np.empty((2 * n + 2, s.size), dtype=complex)
    _basis_t(s, poles, At[:2 * n])
    At[2 * n] = 1.0
    return At


def vector_fit_poles(w, F, q, n_pairs, n_iter=N_ITER):
    """Poles (rad/s, one of each conjugate pair) of an order-``2·n_pairs`` rational fit of
    ``F`` at ``w`` by vector fitting, or ``None`` when the linear problem is singular.

    Parameters
    ----------
    w : numpy.ndarray
        Frequencies (rad/s, increasing).
    F : numpy.ndarray
        Response at ``w`` (delay removed).
    q : numpy.ndarray
        Row weights (``1/|H|`` for a relative error).
    n_pairs : int
        Complex pole pairs.
    n_iter : int
        Relocation iterations.

    Returns
    -------
    numpy.ndarray or None
    """
    ws = float(w[-1])
    s = 1j * w / ws  # frequency-normalised for conditioning
    idx = np.linspace(0, w.size - 1, n_pairs + 2)[1:-1].round().astype(int)
    beta = w[idx] / ws
    poles = -beta / 100.0 + 1j * beta
    n2 = 2 * n_pairs
    At = np.empty((2 * n2 + 2, w.size), dtype=complex)
    for _ in range(n_iter):
        # rows: the partial fractions, the constant, −F times the partial fractions, F
        _basis_t(s, poles, At[:n2])
        At[n2] = 1.0
        np.multiply(At[:n2], -F, out=At[n2 + 1:2 * n2 + 1])
        At[-1] = F
        x = _lsq_t(At, q)
        if x is None:
            return None
        ct = x[n2 + 1:]
        Am = np.zeros((n2, n2))
        b = np.zeros(n2)
        for i, a in enumerate(poles):
            Am[2 * i:2 * i + 2, 2 * i:2 * i + 2] = [[a.real, a.imag], [-a.imag, a.real]]
            b[2 * i] = 2.0
        z = np.linalg.eigvals(Am - np.outer(b, ct))
        if not np.all(np.isfinite(z)):
            return None
        z = -np.abs(z.real) + 1j * z.imag  # unstable zeros reflected into the left half-plane
        pairs = list(z[z.imag > 0])
        # real zeros, taken two by two, become a heavily damped pair at their mean
        real = np.sort(z[z.imag == 0].real)
        for j in range(0, real.size - 1, 2):
            m = 0.5 * (real[j] + real[j + 1])
            pairs.append(m + 1j * max(abs(m), 1e-6))
        while len(pairs) < n_pairs:
            pairs.append(poles[len(pairs)])
        new = np.asarray(pairs[:n_pairs], dtype=complex)
        # settled: the next relocations would move them by rounding only
        done = new.size == poles.size and np.all(
            np.abs(np.sort_complex(new) - np.sort_complex(poles)) <= 1e-9 * np.abs(new))
        poles = new
        if done:
            break
    return poles * ws


def modal_start(w, F, q, poles, wn_lo, wn_hi, zeta_lo=1.1e-4, zeta_hi=19.0):
    """Modes ``[(k, wn, zeta)]`` and feed-through ``d`` for the poles ``poles``: ``wn = |p|``,
    ``zeta = −Re p/|p|`` (moved into the search box), then ``k_i`` and ``d`` by weighted
    linear least squares of ``Σ k_i·wn_i²/(s² + 2·zeta_i·wn_i·s + wn_i²) + d`` to ``F``;
    ``None`` when singular.

    Parameters
    ----------
    w, F, q : numpy.ndarray
        Frequencies (rad/s), response (delay removed), row weights.
    poles : numpy.ndarray
        One pole of each pair (rad/s).
    wn_lo, wn_hi : float
        The box of ``wn`` (rad/s).
    zeta_lo, zeta_hi : float
        The box of ``zeta``.

    Returns
    -------
    (list of (float, float, float), float) or None
    """
    wn = np.clip(np.abs(poles), wn_lo * 1.001, wn_hi / 1.001)
    z = np.clip(-poles.real / np.maximum(np.abs(poles), 1e-300), zeta_lo, zeta_hi)
    s = 1j * w
    At = np.empty((wn.size + 2, w.size), dtype=complex)
    np.divide((wn * wn)[:, None], (s * s) + (2.0 * z * wn)[:, None] * s + (wn * wn)[:, None],
              out=At[:wn.size])
    At[wn.size] = 1.0
    At[-1] = F
    x = _lsq_t(At, q)
    if x is None:
        return None
    return [(float(x[i]), float(wn[i]), float(z[i])) for i in range(wn.size)], float(x[-1])


def start(w, H, q, tau, n_modes, wn_lo, wn_hi):
    """The vector-fitting start of ``n_modes`` modes with the delay ``tau`` removed:
    ``(modes, d)`` or ``None``.

    Parameters
    ----------
    w, H, q : numpy.ndarray
        Frequencies (rad/s), measured response, row weights.
    tau : float
        Delay removed first (s).
    n_modes : int
        Modes (pole pairs).
    wn_lo, wn_hi : float
        The box of ``wn`` (rad/s).

    Returns
    -------
    (list of (float, float, float), float) or None
    """
    F = H * np.exp(1j * w * tau)
    poles = vector_fit_poles(w, F, q, n_modes)
    if poles is None or not np.all(np.isfinite(poles)):
        return None
    out = modal_start(w, F, q, poles, wn_lo, wn_hi)
    if out is None or not all(math.isfinite(m[0]) and m[0] != 0 for m in out[0]):
        return None
    return out


def _log_rms(F, G):
    r = np.log(F / G)
    return float(np.sqrt(np.mean(r.real ** 2 + np.angle(np.exp(1j * r.imag)) ** 2)))


def _rational(w, F, q, n_pairs, n_iter):
    """Log rms of the vector fit (poles and residues, with the ``c·s`` terms) of ``F``."""
    poles = vector_fit_poles(w, F, q, n_pairs, n_iter)
    if poles is None:
        return math.inf
    s = 1j * w / w[-1]
    At = _rational_t(s, poles / w[-1])
    At[-1] = F
    rows = At[:-1].copy()
    x = _lsq_t(At, q)
    if x is None:
        return math.inf
    model = np.add.reduce(rows * x[:, None], axis=0)
    with np.errstate(all="ignore"):
        e = _log_rms(F, model)
    return e if math.isfinite(e) else math.inf


def delay(w, H, q, n_pairs, tau_max, n_coarse=12, n_fine=4, n_iter=5):
    """The delay (s) whose removal lets an order-``2·n_pairs`` vector fit match ``H`` best
    (its complex log rms): a coarse grid over ``[0, tau_max]``, then a finer one around the
    best point, twice. The single-mode fit's delay is no guide with several modes: it takes up the
    phase of the modes it lacks.

    Parameters
    ----------
    w, H, q : numpy.ndarray
        Frequencies (rad/s), measured response, row weights.
    n_pairs : int
        Pole pairs of the trial fits.
    tau_max : float
        Upper end of the search (s).
    n_coarse, n_fine : int
        Points of the two grids.
    n_iter : int
        Pole relocations per trial fit.

    Returns
    -------
    float
    """
    # a rational fit absorbs a delay error of about a radian at the top of the band: the grid
    # need not be finer than that
    step = max(tau_max / max(n_coarse - 1, 1), 1.0 / w[-1])
    taus = np.arange(0.0, tau_max + 0.5 * step, step)[:4 * n_coarse]
    errs = [_rational(w, H * np.exp(1j * w * t), q, n_pairs, n_iter) for t in taus]
    i = int(np.argmin(errs))
    tau, err = float(taus[i]), errs[i]
    for width in (step, 0.2 * step):  # two finer grids around the best point
        fine = np.clip(tau + np.linspace(-0.5, 0.5, n_fine + 2)[1:-1] * width, 0.0, tau_max)
        ef = [_rational(w, H * np.exp(1j * w * t), q, n_pairs, n_iter) for t in fine]
        j = int(np.argmin(ef))
        if ef[j] < err:
            tau, err = float(fine[j]), ef[j]
    return tau
