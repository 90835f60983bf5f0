"""Iterative learning control (eq. 29) and its lifted convergence analysis
(docs/controllers.md#ilc).

Trial ``j = 1, 2, …`` has ``N = ilc_trial_len`` samples, indexed ``t = 0..N−1`` within the trial
(trials start at global sample 0, ``N``, ``2N``, …). Learned signal ``c_j`` (length ``N``)::

    c_{j+1} = Q·[ (1 − φ(j))·c_j + φ(j)·c_1 + P·e_j[t+l] + Γ·(e_j[t+l] − e_j[t+l−1])/Ts ]

all indices modulo ``N`` (periodic signals); ``l = ilc_lead``; ``e = r − y`` with ``r`` the
*original* reference (before any serial correction). Forgetting (option ``ilc_forget``):
``'paper'`` ``φ(j) = 1/j³`` (eq. 29), ``'const'`` ``φ = ilc_forget_phi``, ``'none'`` ``φ = 0``.
``Q`` is an optional zero-phase FIR (symmetric taps, half-width ``ilc_q_halfwidth`` samples,
unit DC gain) applied to the whole trial circularly; half-width 0 means no filter. The taps
are a Hann window, or, with a cutoff ``ilc_q_cutoff_hz > 0``, a Hann-windowed sinc low-pass
(flat below the cutoff: docs/controllers.md#q-filter).

Timing convention (docs/controllers.md#ilc-timing; the simulator, the tuner's graph and the C
port all follow it): the controller call at trial sample ``t`` applies the learned value
``c[(t+1) mod N]`` — as ``u_ff`` (``ilc_arch='parallel'``, added at the plant input before
saturation, so the ESO sees it) or added to ``r`` (``'serial'``) — and records ``e[t] = r − y``
of that same call. After the call at ``t = N−1`` the update above runs once (:func:`ilc_update`)
and trial ``j+1`` starts. For example ``c[i] += 0.3·e[i+2]`` is ``P = 0.3, Γ = 0, l = 2,
'none'``.

Lifted form. Let ``a[t] = c[(t+1) mod N]`` be the applied signal (``a = S·c``) and ``G`` the
``N×N`` circulant map from ``a`` to ``−e`` in periodic steady state (:func:`impulse_matrix`).
Then ``a_{j+1} = Q·((1 − φ)·a_j + L·e_j)`` with the circulant learning matrix
``L = S·L_raw``: ``(L·e)[t] = P·e[t+1+l] + Γ/Ts·(e[t+1+l] − e[t+l])``. Since circulant
matrices commute, ``e_{j+1} − e_∞`` and ``a_{j+1} − a_∞`` both evolve with
``M = Q·((1 − φ)·I − L·G)``, and the iteration converges monotonically in the 2-norm when
``‖M‖₂ < 1`` (with ``φ = 0`` this is ``‖Q·(I − L·G)‖₂``, docs/controllers.md#lifted-form and
docs/controllers.md#convergence-norm).
"""
from __future__ import annotations

import functools
import math

import numpy as np

from .registry import GAINS, OPTIONS

__all__ = ["ILC_GAINS", "ILC_DEFAULTS", "ILC_ARCHS", "ILC_FORGETS", "ilc_enabled", "ilc_arch",
           "learning_arch", "ilc_derive", "ilc_gains", "ilc_norm_from_response", "ilc_phi", "ilc_update", "ilc_index", "q_taps", "learning_matrix",
           "q_matrix", "impulse_matrix", "iteration_matrix", "ilc_convergence_spectrum",
           "ilc_convergence_norm"]

ILC_GAINS = ("ilc_p", "ilc_gamma", "ilc_lead", "ilc_trial_len", "ilc_forget_phi", "ilc_q_halfwidth",
             "ilc_q_cutoff_hz")
#: The paper's P = 1, Γ = 0.5. ``ilc_lead`` defaults to ``delay_frames + 1`` (see ilc_derive);
#: ``ilc_trial_len = 0`` means "the scenario's trial" (the simulator sets it per scenario).
ILC_DEFAULTS = {n: GAINS[n].default for n in ILC_GAINS if n != "ilc_lead"}
ILC_ARCHS = OPTIONS["ilc_arch"].values
ILC_FORGETS = OPTIONS["ilc_forget"].values


def _choice(ps, name, valid, default):
    v = ps.option(name, default)
    if v not in valid:
        raise ValueError(f"option {name}={v!r} is not valid; valid: {', '.join(map(repr, valid))}")
    return v


def ilc_enabled(ps) -> bool:
    """Whether the parameter set ``ps`` learns: option ``ilc``, by default true only for the
    kind ``improved-adrc-ilc``."""
    return bool(ps.option("ilc", ps.controller == "improved-adrc-ilc"))


def ilc_arch(ps) -> str:
    """Option ``ilc_arch`` of the parameter set ``ps``: ``'parallel'`` (learned signal →
    ``u_ff``, the default) or ``'serial'`` (→ added to ``r``); another value is a
    ``ValueError`` (docs/controllers.md#ilc-architectures)."""
    return _choice(ps, "ilc_arch", ILC_ARCHS, "parallel")


def learning_arch(ps):
    """``None`` when the parameter set ``ps`` does not learn, else where it applies the learned
    signal (:func:`ilc_arch`). The one rule the simulator, the analysis and the tuner use."""
    return ilc_arch(ps) if ilc_enabled(ps) else None


def _int_gain(x, name):
    try:
        v = float(x)
    except (TypeError, RuntimeError):
        raise ValueError(f"{name} is structural and must be a number, not a symbol") from None
    if v != int(v) or v < 0:
        raise ValueError(f"{name} must be a non-negative integer, got {v}")
    return int(v)


def q_taps(halfwidth, cutoff_hz=0.0, ts_s=None) -> np.ndarray:
    """Zero-phase Q-filter taps ``q_0..q_m`` (symmetric: ``q_{-k} = q_k``), unit DC gain.

    Hann window ``w_k = cos²(π·k/(2(m+1)))`` with ``m`` = ``halfwidth`` (samples, a
    non-negative integer, else ``ValueError``); ``m = 0`` gives ``[1]`` (no filter). With
    ``cutoff_hz`` above 0 the window tapers the ideal low-pass ``sinc(2·f_c·Ts·k)`` instead: a
    passband near 1 to about half the cutoff, where the window alone already droops
    (docs/controllers.md#q-filter); ``ts_s`` (the period, s) is then needed and ``f_c`` must
    lie below the Nyquist frequency.
    """
    m = _int_gain(halfwidth, "ilc_q_halfwidth")
    k = np.arange(m + 1)
    w = np.cos(np.pi * k / (2.0 * (m + 1))) ** 2
    fc = float(cutoff_hz)
    if not (math.isfinite(fc) and fc >= 0.0):
        raise ValueError(f"ilc_q_cutoff_hz must be a finite number >= 0, got {cutoff_hz!r}")
    if fc > 0.0:
        if ts_s is None:
            raise ValueError("a Q-filter cutoff (ilc_q_cutoff_hz) needs the period ts_s")
        if not fc < 0.5 / float(ts_s):
            raise ValueError(f"ilc_q_cutoff_hz {fc:g} must lie below the Nyquist frequency "
                             f"{0.5 / float(ts_s):g} Hz")
        w = w * np.sinc(2.0 * fc * float(ts_s) * k)
    return w / (w[0] + 2.0 * w[1:].sum())


def ilc_derive(ops, ps, g) -> dict:
    """Resolved ILC constants of the parameter set ``ps`` from the gains ``g``.

    The ILC gains of ``g`` (defaults from :data:`ILC_DEFAULTS`), ``ilc_lead`` (default
    ``delay_frames + 1``), the integer checks of ``ilc_lead``, ``ilc_trial_len`` and
    ``ilc_q_halfwidth`` (numbers, not symbols), the options ``ilc_forget`` and ``ilc_arch``
    validated, and the Q taps (:func:`q_taps` of ``ilc_q_halfwidth``, ``ilc_q_cutoff_hz``) as
    scalars ``ilc_q_0..ilc_q_m``. ``ops`` (the math namespace of
    the caller) is not needed by these constants.
    """
    _choice(ps, "ilc_forget", ILC_FORGETS, "paper")
    ilc_arch(ps)
    out = {k: g.get(k, ILC_DEFAULTS.get(k)) for k in ILC_GAINS}
    if out["ilc_lead"] is None:
        out["ilc_lead"] = float(ps.delay_frames + 1)
    out["ilc_lead"] = float(_int_gain(out["ilc_lead"], "ilc_lead"))
    out["ilc_trial_len"] = float(_int_gain(out["ilc_trial_len"], "ilc_trial_len"))
    out["ilc_q_cutoff_hz"] = float(out["ilc_q_cutoff_hz"])
    for i, q in enumerate(q_taps(out["ilc_q_halfwidth"], out["ilc_q_cutoff_hz"], ps.ts_s)):
        out[f"ilc_q_{i}"] = float(q)
    return out


def ilc_gains(ops, ps, g) -> dict:
    """The gains ``g`` completed with the resolved ILC constants of :func:`ilc_derive` for the
    math namespace ``ops`` and the parameter set ``ps``."""
    return {**g, **ilc_derive(ops, ps, g)}


def ilc_phi(ps, g, j):
    """Forgetting weight ``φ(j)`` of trial number ``j`` (1-based), of the parameter set ``ps``
    (docs/controllers.md#ilc-forgetting).

    Option ``ilc_forget`` of ``ps``: ``'paper'`` ``1/j³``, ``'const'`` the gain
    ``ilc_forget_phi`` of ``g``, ``'none'`` 0.
    """
    mode = _choice(ps, "ilc_forget", ILC_FORGETS, "paper")
    if mode == "paper":
        return 1.0 / float(j) ** 3
    if mode == "const":
        return g["ilc_forget_phi"]
    return 0.0


def ilc_index(t: int, n: int) -> int:
    """The index ``(t + 1) mod n`` of the learned value the controller call at trial sample
    ``t`` applies, for a trial of ``n`` samples (docs/controllers.md#ilc-timing)."""
    return (t + 1) % n


def _taps(g):
    taps = []
    while f"ilc_q_{len(taps)}" in g:
        taps.append(g[f"ilc_q_{len(taps)}"])
    return taps or [1.0]


def ilc_update(ops, ps, g, c_j, c_1, e_j, j, phi=None):
    """One trial update (eq. 29): ``c_{j+1}`` from ``c_j``, ``c_1``, the error ``e_j`` and ``j``.

    Parameters
    ----------
    ops : ops namespace
    ps : ParamSet
    g : derived gains (``law.derive``) — ``ilc_p``, ``ilc_gamma`` may be symbols; ``ilc_lead``
        and the Q taps are numbers.
    c_j, c_1, e_j : numpy arrays or CasADi column vectors of length ``N``
        Learned signal of trial ``j`` and of trial 1, error ``r − y`` recorded in trial ``j``
        (index ``t`` = trial sample).
    j : int
        Trial number (1-based).
    phi : optional
        The forgetting weight instead of ``ilc_phi(ps, g, j)`` (a symbol of a graph that
        makes the update once for every trial).
    """
    lead = int(float(g["ilc_lead"]))
    el = ops.circshift(e_j, lead)
    el1 = ops.circshift(e_j, lead - 1)
    phi = ilc_phi(ps, g, j) if phi is None else phi
    w = (1.0 - phi) * c_j + phi * c_1 + g["ilc_p"] * el + (g["ilc_gamma"] / ps.ts_s) * (el - el1)
    taps = _taps(g)
    if len(taps) == 1 and float(taps[0]) == 1.0:
        return w
    out = taps[0] * w
    for k in range(1, len(taps)):
        out = out + taps[k] * (ops.circshift(w, k) + ops.circshift(w, -k))
    return out


# ---- lifted matrices ---------------------------------------------------------------------

def _circulant_from_row_offsets(n, entries):
    """``M[t, (t+k) mod n] += v`` for each ``(k, v)``."""
    M = np.zeros((n, n))
    t = np.arange(n)
    for k, v in entries:
        np.add.at(M, (t, (t + k) % n), v)
    return M


def learning_matrix(ps, g, n) -> np.ndarray:
    """Lifted learning matrix ``L`` (``n×n`` circulant, ``n`` the trial length) from ``e`` to
    the applied correction: ``(L·e)[t] = P·e[t+1+l] + Γ/Ts·(e[t+1+l] − e[t+l])`` (the ``+1``
    is the timing convention). ``P``, ``Γ``, ``l`` from the derived gains ``g``, ``Ts`` from
    ``ps``."""
    p, gam, lead = float(g["ilc_p"]), float(g["ilc_gamma"]) / ps.ts_s, int(float(g["ilc_lead"]))
    return _circulant_from_row_offsets(n, [(1 + lead, p + gam), (lead, -gam)])


def q_matrix(g, n) -> np.ndarray:
    """Lifted zero-phase Q-filter (``n×n`` circulant, symmetric, ``n`` the trial length) of the
    taps ``ilc_q_i`` in the derived gains ``g`` (none: the identity)."""
    taps = [float(q) for q in _taps(g)]
    entries = [(0, taps[0])] + [(s * k, taps[k]) for k in range(1, len(taps)) for s in (1, -1)]
    return _circulant_from_row_offsets(n, entries)


def impulse_matrix(g_impulse) -> np.ndarray:
    """Circulant ``G[t, τ] = g[(t − τ) mod N]`` from the periodic impulse response ``g``
    (``g_impulse``, length ``N``).

    ``g[n]`` is the change of ``−e`` (= of ``y``) at the controller call ``t + n`` caused by a
    unit learned value applied at the call ``t`` (``a[t] = 1``), folded modulo ``N``:
    ``g_N[n] = Σ_m g[n + m·N]``. Parallel: process sensitivity ``P·S``; serial: ``T``.
    """
    g = np.asarray(g_impulse, dtype=float).ravel()
    n = g.size
    idx = (np.arange(n)[:, None] - np.arange(n)[None, :]) % n
    return g[idx]


def iteration_matrix(ps, g, g_impulse) -> np.ndarray:
    """``M = Q·((1 − φ∞)·I − L·G)``; ``φ∞`` is the forgetting as ``j → ∞`` (0 for 'paper').

    ``ps`` gives ``Ts`` and ``ilc_forget``, ``g`` the derived gains (numbers), ``g_impulse``
    the folded impulse response of :func:`impulse_matrix` (its length is the trial length).
    """
    G = impulse_matrix(g_impulse)
    n = G.shape[0]
    mode = _choice(ps, "ilc_forget", ILC_FORGETS, "paper")
    phi = float(g["ilc_forget_phi"]) if mode == "const" else 0.0
    return q_matrix(g, n) @ ((1.0 - phi) * np.eye(n) - learning_matrix(ps, g, n) @ G)


def ilc_convergence_spectrum(ps, g, g_impulse):
    """Per-frequency gains of the trial-to-trial map: ``(f_hz, |λ_m|)`` for ``m = 0..N−1``.

    ``M`` is circulant, so each DFT bin ``f_m = m/(N·Ts)`` (folded to ``[−1/(2Ts), 1/(2Ts))``)
    evolves independently, multiplied by ``λ_m`` per trial; the 2-norm is ``max |λ_m|``. Useful
    to see *where* the iteration grows (e.g. near Nyquist, which a Q-filter removes, or at the
    disturbance frequencies, which decides whether ILC helps at all). Arguments as
    :func:`iteration_matrix`: ``ps``, the derived gains ``g`` and ``g_impulse``.
    """
    M = iteration_matrix(ps, g, g_impulse)
    n = M.shape[0]
    return np.fft.fftfreq(n, ps.ts_s), np.abs(np.fft.fft(M[:, 0]))


def ilc_norm_from_response(ps, g, G_k) -> float:
    """``‖Q·((1 − φ∞)·I − L·G)‖₂`` from the loop's frequency response at the trial's DFT bins.

    ``G_k`` (complex, length ``N``) ``= H(e^{jω_k})``, ``ω_k = 2πk/N``, ``k = 0..N−1``, with
    ``H`` the map from the applied learned value to the measurement the controller sees (``N``
    the trial length; ``Ts`` and ``ilc_forget`` are those of the parameter set ``ps``): for a
    stable loop these are exactly the eigenvalues of the folded impulse matrix of
    :func:`impulse_matrix`, so the norm is ``max_k |Q_k·((1 − φ∞) − L_k·G_k)|`` with
    ``L_k = (P + Γ/Ts)·e^{jω_k(1+l)} − (Γ/Ts)·e^{jω_k l}`` and
    ``Q_k = q_0 + 2·Σ q_m·cos(m·ω_k)``. O(N) instead of the O(N²) lifted matrix;
    :func:`ilc_convergence_norm` is the dense computation (the test oracle).
    ``g`` are derived gains (numbers, :func:`ilc_gains`).
    """
    G_k = np.asarray(G_k, dtype=complex).ravel()
    n = G_k.size
    P = float(g["ilc_p"])
    gam = float(g["ilc_gamma"]) / ps.ts_s
    lead = int(float(g["ilc_lead"]))
    taps = [float(q) for q in _taps(g)]
    mode = _choice(ps, "ilc_forget", ILC_FORGETS, "paper")
    phi = float(g["ilc_forget_phi"]) if mode == "const" else 0.0
    wk = 2.0 * np.pi * np.arange(n) / n
    L_k = (P + gam) * np.exp(1j * wk * (1 + lead)) - gam * np.exp(1j * wk * lead)
    return float(np.max(np.abs(_q_response(tuple(taps), n) * ((1.0 - phi) - L_k * G_k)))) if n else math.nan


@functools.lru_cache(maxsize=64)
def _q_response(taps: tuple, n: int) -> np.ndarray:
    """``Q_k = q_0 + 2·Σ q_m·cos(m·ω_k)`` at the ``n`` DFT bins (read-only; a screen asks for the
    same filter at every gain of its grid)."""
    wk = 2.0 * np.pi * np.arange(n) / n
    Q_k = taps[0] + 2.0 * sum(taps[m] * np.cos(m * wk) for m in range(1, len(taps)))
    Q_k = np.asarray(Q_k, dtype=float)
    Q_k.setflags(write=False)
    return Q_k


def ilc_convergence_norm(ps, g, g_impulse) -> float:
    """``‖Q·((1 − φ∞)·I − L·G)‖₂`` — monotone convergence of the trials when < 1.

    ``ps`` gives ``Ts`` and ``ilc_forget``; ``g`` are derived gains (numbers); ``g_impulse`` as
    in :func:`impulse_matrix`, length ``N`` (docs/controllers.md#convergence-norm).
    """
    M = iteration_matrix(ps, g, g_impulse)
    # circulant, hence normal: the 2-norm is the largest |eigenvalue| = max |DFT of its column|
    return float(np.max(np.abs(np.fft.fft(M[:, 0])))) if M.size else math.nan
