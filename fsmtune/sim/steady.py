"""The periodic steady state of a linear loop in closed form: the tuner's analytic cost.

For a loop without nonlinear terms, on ``ccd`` scenarios of beam sines and white camera noise,
the window mean squares that a simulation measures have a closed form once the transient has
died (docs/tuning.md#analytic-cost): each sine contributes through the sensitivity at its
frequency, the noise through an H2 norm. :func:`analytic_applies` says when that holds,
:func:`steady_state_terms` computes the terms, :func:`h2_squared` is its H2 norm, and
:func:`steady_state_vjp` gives the terms' exact gradient with respect to the loop's matrices.
The closed loop ``(A, B, C, D)`` is the one of :func:`fsmtune.sim.analysis.closed_loop_ss`
(inputs ``[w, r, c]``, outputs ``[y_true, y_seen, u]``). The first three are also importable
from :mod:`fsmtune.sim.analysis`.
"""
from __future__ import annotations

import math

import numpy as np

__all__ = ["h2_squared", "analytic_applies", "steady_state_terms", "steady_state_vjp"]


def _lyapunov(A, Q):
    """``(P, adjoint)``: ``P = A·P·Aᵀ + Q`` and ``adjoint(W)``, the ``Y`` of ``Y = Aᵀ·Y·A + W``.

    The arithmetic of scipy's ``solve_discrete_lyapunov`` (the Kronecker system for fewer than
    10 states, bit for bit; its bilinear method otherwise), with the LU factors kept: the
    adjoint's system is the transpose of the same one. A singular or non-finite system gives a
    NaN ``P``."""
    m = A.shape[0]
    if m >= 10:
        from scipy.linalg import solve_discrete_lyapunov

        return solve_discrete_lyapunov(A, Q), lambda W: solve_discrete_lyapunov(A.T, W)
    from scipy.linalg.lapack import dgetrf, dgetrs

    lhs = np.eye(m * m) - np.kron(A, A)
    if not np.all(np.isfinite(lhs)):
        return np.full((m, m), np.nan), lambda W: np.full((m, m), np.nan)
    lu, piv, info = dgetrf(lhs)
    if info != 0:
        return np.full((m, m), np.nan), lambda W: np.full((m, m), np.nan)
    P = dgetrs(lu, piv, np.asarray(Q, dtype=float).ravel())[0].reshape(m, m)
    return P, lambda W: dgetrs(lu, piv, np.asarray(W, dtype=float).ravel(), trans=1)[0].reshape(m, m)


def _h2(A, b, c, d):
    """:func:`h2_squared` as an array of one value per row of ``c``, with the Gramian ``P`` and
    the adjoint solver of :func:`_lyapunov`."""
    import warnings

    b = np.asarray(b, dtype=float).reshape(-1, 1)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # ill-conditioned near the stability edge; checked below
        P, adjoint = _lyapunov(np.asarray(A, dtype=float), b @ b.T)
    c = np.atleast_2d(np.asarray(c, dtype=float))
    d = np.atleast_1d(np.asarray(d, dtype=float))
    out = d * d + np.einsum("ij,jk,ik->i", c, P, c)
    return np.where(np.isfinite(out) & (out >= 0), out, np.inf), P, adjoint


def h2_squared(A, b, c, d):
    """``Σ_k h_k²`` of the impulse response of ``(A, b, c, d)``, a stable discrete system with
    one input: ``d² + c·P·cᵀ`` with ``P = A·P·Aᵀ + b·bᵀ`` — the output variance per unit white
    input (docs/tuning.md#analytic-cost).

    Parameters
    ----------
    A : array_like, shape (n, n)
        State matrix (discrete time); must be Schur-stable for the result to mean anything.
    b : array_like, shape (n,) or (n, 1)
        Input column.
    c : array_like, shape (n,) or (m, n)
        One output row, or ``m`` rows for ``m`` outputs at once.
    d : float or array_like, shape (m,)
        Feedthrough, one entry per output row.

    Returns
    -------
    float or numpy.ndarray
        The squared H2 norm (output unit² per input unit²), an array of ``m`` values when ``c``
        has several rows; ``inf`` where the Lyapunov equation is singular or its solution gives
        a negative or non-finite value (a loop at or beyond the edge of stability).
    """
    out = _h2(A, b, c, d)[0]
    return out if out.size > 1 else float(out[0])


def analytic_applies(scenarios, hysteresis=None) -> bool:
    """Whether :func:`steady_state_terms` gives the steady state of these runs exactly for a
    linear loop.

    It does for ``ccd`` scenarios (beam sines and camera noise only, no input disturbance) and
    no hysteresis; the metric window is taken to start late enough for the transient to have
    died (``paper-table1``: the last of 4 s, docs/model.md#paper-table1).

    Parameters
    ----------
    scenarios : iterable of Scenario
        The runs; each must be ``ccd`` without ``disturbance`` sines, ``disturbance_noise``,
        ``disturbance_x1`` or ``disturbance_x2``.
    hysteresis : object or None
        The hysteresis model in front of the plant, if any (then never: the loop is not
        linear).

    Returns
    -------
    bool
    """
    if hysteresis is not None:
        return False
    for sc in scenarios:
        if sc.topology != "ccd" or sc.disturbance or sc.disturbance_noise or sc.disturbance_x1 \
                or sc.disturbance_x2:
            return False
    return True


def steady_state_terms(A, B, C, D, scenarios) -> list:
    """``[(mean e², mean Δu²)]`` per scenario of the linear closed loop ``(A, B, C, D)`` in the
    periodic steady state of ``ccd`` scenarios.

    A beam sine of amplitude ``a`` at ``ω`` contributes ``a²·|S(e^{jωTs})|²/2`` to the mean
    square of ``e = −(x + w)`` and ``a²·|1 − e^{−jωTs}|²·|U(e^{jωTs})|²/2`` to that of the
    command increment (a sine of zero frequency is weighted ``a²``, as the constant ``a``,
    whatever its phase); white camera noise of rms ``σ`` contributes ``σ²`` times the squared
    H2 norms of ``S − 1`` and of ``(1 − z⁻¹)·U`` (``U`` the map from ``w`` — or the noise — to
    ``u``). Microseconds per candidate against milliseconds for a simulation; the tuner uses it
    for loops that are linear (docs/tuning.md#analytic-cost, :func:`analytic_applies`).

    Parameters
    ----------
    A, B, C, D : numpy.ndarray
        The closed loop of :func:`fsmtune.sim.analysis.closed_loop_ss` or
        :func:`~fsmtune.sim.analysis.assemble_closed_loop`: ``A`` (n×n), ``B`` (n×3, inputs
        ``[w, r, c]``), ``C`` (3×n) and ``D`` (3×3, outputs ``[y_true, y_seen, u]``). Only the
        ``w`` column and the ``y_true`` and ``u`` rows are used. It must be stable.
    scenarios : iterable of Scenario
        ``ccd`` scenarios sharing one ``ts_s`` (s), the period of the loop; their ``beam`` sines
        (output unit, Hz) and ``noise_rms`` (output unit) are used, nothing else.

    Returns
    -------
    list of (float, float)
        Per scenario, the steady-state mean square of the error (output unit²) and of the
        command increment ``Δu`` (input unit²); an empty list for no scenario.
    """
    return _steady(A, B, C, D, scenarios)[0]


def steady_state_vjp(A, B, C, D, scenarios):
    """:func:`steady_state_terms` and its exact gradient with respect to the loop's matrices.

    The gradient is reverse mode: for weights ``g_e``, ``g_du`` per scenario, ``vjp(g_e, g_du)``
    is the derivative of ``Σ_i g_e[i]·mean e²_i + g_du[i]·mean Δu²_i`` with respect to ``A``,
    ``B``, ``C`` and ``D`` — through one linear solve per sine with the transposed resolvent
    and, for the noise, one adjoint Lyapunov equation ``Y = Aᵀ·Y·A + Q`` on the factorisation
    of the forward one (docs/tuning.md#analytic-cost). The tuner's exact gradient of its
    analytic objective (:class:`fsmtune.tune.analytic.LinearProblem`) is built on it.

    Parameters
    ----------
    A, B, C, D : numpy.ndarray
        The closed loop, as for :func:`steady_state_terms`.
    scenarios : iterable of Scenario
        As for :func:`steady_state_terms`.

    Returns
    -------
    terms : list of (float, float)
        What :func:`steady_state_terms` returns, the same numbers.
    vjp : callable
        ``vjp(g_e, g_du) -> (dA, dB, dC, dD)``, arrays of the shapes of ``A``, ``B``, ``C``,
        ``D`` (only the ``w`` column of ``B`` and the ``y_true`` and ``u`` rows of ``C`` and
        ``D`` are non-zero); ``g_e`` and ``g_du`` are sequences of one float per scenario.
        Meaningful where the terms are finite.
    """
    return _steady(A, B, C, D, scenarios, tape=True)


def _steady(A, B, C, D, scenarios, tape=False):
    """``(terms, vjp)`` of :func:`steady_state_vjp`; ``vjp`` is ``None`` unless ``tape``."""
    scenarios = tuple(scenarios)
    if not scenarios:
        return [], (lambda g_e, g_du: (np.zeros_like(A), np.zeros_like(B), np.zeros_like(C),
                                       np.zeros_like(D))) if tape else None
    ts = scenarios[0].ts_s
    n = A.shape[0]
    b = B[:, 0]
    amps, freqs, owner = [], [], []
    for i, sc in enumerate(scenarios):
        for s in sc.beam:
            if s.amplitude != 0:
                amps.append(float(s.amplitude))
                freqs.append(float(s.freq_hz))
                owner.append(i)
    ms_e = np.zeros(len(scenarios))
    ms_du = np.zeros(len(scenarios))
    sines = None
    if freqs:
        z = np.exp(1j * 2.0 * math.pi * np.asarray(freqs) * ts)
        M = z[:, None, None] * np.eye(n)[None] - A[None]
        x = np.linalg.solve(M, np.broadcast_to(b.astype(complex), (len(z), n))[..., None])[..., 0]
        Se = (x * C[0][None, :]).sum(axis=1) + D[0, 0]
        Ue = (x * C[2][None, :]).sum(axis=1) + D[2, 0]
        half = np.where(np.asarray(freqs) > 0, 0.5, 1.0) * np.asarray(amps) ** 2
        lag = np.abs(1.0 - 1.0 / z) ** 2
        np.add.at(ms_e, owner, half * np.abs(Se) ** 2)
        np.add.at(ms_du, owner, half * np.abs((1.0 - 1.0 / z) * Ue) ** 2)
        sines = (M, x, Se, Ue, half, lag, np.asarray(owner))
    var = np.array([sc.noise_rms ** 2 for sc in scenarios])
    noise = None
    if np.any(var > 0):
        # (1 − z⁻¹)·U: the previous command as one more state
        Aa = np.zeros((n + 1, n + 1))
        Aa[:n, :n] = A
        Aa[n, :n] = C[2]
        ba = np.concatenate([b, [D[2, 0]]])
        ca = np.concatenate([C[2], [-1.0]])
        ce = np.concatenate([C[0], [0.0]])
        dd = np.array([D[0, 0] - 1.0, D[2, 0]])
        (he, hdu), P, adjoint = _h2(Aa, ba, np.vstack([ce, ca]), dd)
        ms_e += var * he
        ms_du += var * hdu
        noise = (Aa, ba, ce, ca, dd, P, adjoint)
    terms = list(zip(ms_e.tolist(), ms_du.tolist()))
    if not tape:
        return terms, None

    def vjp(g_e, g_du):
        g_e = np.asarray(g_e, dtype=float)
        g_du = np.asarray(g_du, dtype=float)
        dA, dB, dC, dD = (np.zeros_like(m, dtype=float) for m in (A, B, C, D))
        if sines is not None:
            M, x, Se, Ue, half, lag, own = sines
            we = g_e[own] * half
            wu = g_du[own] * half * lag
            # d|S|² = 2·Re(conj(S)·dS), dS = λᵀ·(dA·x + db) + dc·x + dd with λ = (zI − A)⁻ᵀ·cᵀ
            lam = np.linalg.solve(np.swapaxes(M, 1, 2),
                                  np.broadcast_to(np.stack([C[0], C[2]], axis=1).astype(complex),
                                                  (len(we), n, 2)))
            ae = we * np.conj(Se)
            au = wu * np.conj(Ue)
            mu = ae[:, None] * lam[:, :, 0] + au[:, None] * lam[:, :, 1]
            dA += 2.0 * np.einsum("ki,kj->ij", mu, x).real
            dB[:, 0] += 2.0 * mu.sum(axis=0).real
            dC[0] += 2.0 * (ae[:, None] * x).sum(axis=0).real
            dC[2] += 2.0 * (au[:, None] * x).sum(axis=0).real
            dD[0, 0] += 2.0 * ae.sum().real
            dD[2, 0] += 2.0 * au.sum().real
        if noise is not None:
            Aa, ba, ce, ca, dd, P, adjoint = noise
            We, Wd = float(g_e @ var), float(g_du @ var)
            # tr(Q·P) with P = Aa·P·Aaᵀ + ba·baᵀ: its adjoint Y = Aaᵀ·Y·Aa + Q
            Y = adjoint(We * np.outer(ce, ce) + Wd * np.outer(ca, ca))
            dAa = Y @ Aa @ P.T + Y.T @ Aa @ P
            dba = (Y + Y.T) @ ba
            Ps = P + P.T
            dce = We * (Ps @ ce)
            dca = Wd * (Ps @ ca)
            dA += dAa[:n, :n]
            dC[2] += dAa[n, :n] + dca[:n]
            dC[0] += dce[:n]
            dB[:, 0] += dba[:n]
            dD[2, 0] += dba[n] + 2.0 * Wd * dd[1]
            dD[0, 0] += 2.0 * We * dd[0]
        return dA, dB, dC, dD

    return terms, vjp
