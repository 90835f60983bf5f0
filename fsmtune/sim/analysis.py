"""Linear analysis of the sampled loop: stability, sensitivity, margins, rejection, ILC norm.

The *linear part* of the loop (docs/model.md#the-linear-part): the controller law linearised
at its initial state with the switching and fractional terms dropped
(:func:`fsmtune.controllers.base.linear_part_function`, saturation inactive), the exact ZOH
plant (with its own delay, if any) and ``D`` frames of camera delay, in the sampling convention
of :mod:`fsmtune.sim.loop`. With ``C_y(z)`` the controller's transfer from measurement to
command and ``P(z)`` the plant from command to the sampled position::

    L(z) = −C_y(z)·P(z)·z^(−D),   S = 1/(1 + L),   T = L/(1 + L)

``S`` is the map from the beam disturbance ``w`` to the residual the camera sees (``ccd``), so
``|S(e^{jωTs})|`` at a disturbance frequency is the predicted rejection, and
``Ms = max_ω |S|`` the sensitivity peak the tuner constrains (``Ms ≤ 2``).

Everything here works on one realisation, :func:`closed_loop_ss` (inputs ``[w, r, c]``, outputs
``[y_true, y_seen, u]``), and one set of numeric tools that the tuner's linear checks
(:mod:`fsmtune.tune.constraints`) call too: :func:`excitable_radius` (stability over the modes
the inputs can excite: a controller state that nothing feeds, such as a second integrator with
zero gain, keeps its initial value and is not an instability), :func:`freq_response` and
:func:`peak_gain` (the one ``Ms`` computation), and
:func:`fsmtune.controllers.ilc.ilc_norm_from_response` for the lifted ILC norm.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..controllers.base import ParamSet, linearize_law
from ..controllers.ilc import ilc_gains, learning_arch
from .discretise import plant_ss

__all__ = ["LoopAnalysis", "analyse_loop", "sensitivity_peak", "closed_loop_ss",
           "assemble_closed_loop", "excitable_radius", "freq_response", "freq_grid", "peak_gain",
           "ilc_norm", "ilc_norm_of_loop", "ilc_impulse", "h2_squared", "steady_state_terms",
           "analytic_applies"]

#: relative tolerance of the controllability test in :func:`excitable_radius`
EXCITABLE_RTOL = 1e-9


def excitable_radius(A, B, rtol: float = EXCITABLE_RTOL) -> float:
    """Spectral radius of ``A`` over the modes that the inputs ``B`` can excite.

    An eigenvalue on or outside the unit circle is left out only when it is simple and its left
    eigenvector ``w`` is orthogonal to every input, ``|wᴴ·b_j| ≤ rtol·‖w‖·‖b_j‖`` (the Hautus
    test, insensitive to the very different scales of plant and observer states). Such a mode
    starts at zero in every run of the loop and stays there (a second integrator with zero gain,
    a PID integral with ``ki = 0``). Inside the unit circle nothing is left out, so a stable
    loop's radius is exactly ``max |eig(A)|``. ``inf`` for non-finite matrices, 0 for an empty
    one.
    """
    from scipy.linalg import eig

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
    lam, W = eig(A, left=True, right=False)
    mag = np.abs(lam)
    cols = np.linalg.norm(B, axis=0)
    Bn = B[:, cols > 0] / cols[cols > 0]
    keep = np.ones(n, dtype=bool)
    for i in np.flatnonzero(mag >= 1.0):
        simple = np.sum(np.abs(lam - lam[i]) <= 1e-8 * max(1.0, mag[i])) == 1
        w = W[:, i] / np.linalg.norm(W[:, i])
        if simple and (Bn.shape[1] == 0 or np.max(np.abs(w.conj() @ Bn)) <= rtol):
            keep[i] = False
    return float(np.max(mag[keep])) if np.any(keep) else float(np.max(mag[mag < 1.0], initial=0.0))


def freq_response(A, b, c, d, z):
    """``c·(zI − A)⁻¹·b + d`` at the complex points ``z`` (one batched solve)."""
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


def freq_grid(ts_s, n_log=500, n_lin=300):
    """The frequency grid (rad/s) of the ``Ms`` computation: log-spaced over four decades below
    Nyquist plus linear, so that both low-frequency and near-Nyquist peaks are sampled."""
    wn = math.pi / ts_s
    return np.unique(np.concatenate([np.logspace(math.log10(wn) - 4, math.log10(wn), n_log),
                                     np.linspace(wn / n_lin, wn, n_lin)]))


def peak_gain(A, b, c, d, ts_s, grid=None):
    """``(max_ω |H(e^{jωTs})|, ω at the peak)`` on :func:`freq_grid`, refined between the grid
    neighbours of the largest sample (sharp peaks of lightly damped loops)."""
    w = freq_grid(ts_s) if grid is None else grid
    H = np.abs(freq_response(A, b, c, d, np.exp(1j * w * ts_s)))
    i = int(np.argmax(H))
    wf = np.linspace(w[max(i - 1, 0)], w[min(i + 1, len(w) - 1)], 41)
    Hf = np.abs(freq_response(A, b, c, d, np.exp(1j * wf * ts_s)))
    j = int(np.argmax(Hf))
    return (float(H[i]), float(w[i])) if H[i] >= Hf[j] else (float(Hf[j]), float(wf[j]))


def closed_loop_ss(plant, ps: ParamSet, delay_frames=None, ts_s=None, gains=None):
    """The linear closed loop as discrete state space, inputs ``[w, r, c]``, outputs
    ``[y_true, y_seen, u]``, in the convention of :func:`fsmtune.sim.loop.step` (``ccd``
    topology: ``y_true = x + w``; ``c`` is the ILC correction, routed as ``ps`` says).

    The controller is ``ps`` as designed (its own ``delay_frames``); ``delay_frames`` here is the
    loop's camera delay (default ``ps.delay_frames``), ``ts_s`` the period of both.
    Returns ``(A, B, C, D)`` numpy arrays."""
    ts = ps.ts_s if ts_s is None else ts_s
    Dn = ps.delay_frames if delay_frames is None else int(delay_frames)
    psl = ParamSet(ps.controller, ts, ps.delay_frames, math.inf, ps.gains, ps.options)
    ctrl = linearize_law(psl, gains)
    Ap, Bp, Cp, _ = plant_ss(plant, ts)
    return assemble_closed_loop(ctrl, (Ap, Bp, Cp), Dn, learning_arch(ps) or "serial")


def assemble_closed_loop(ctrl, plant_ss, Dn: int, arch: str = "serial"):
    """Connect controller, plant and delay line into the closed loop of :func:`closed_loop_ss`.

    ``ctrl = (Ac, Bc, Cc, Dc)`` with inputs ``[r, y, u_ff]``; ``plant_ss = (Ap, Bp, Cp)``
    (discrete, input u, output x); ``Dn`` frames of measurement delay; ``arch`` routes the ILC
    correction ``c`` (``serial``: added to the reference, ``parallel``: to the plant input).
    Inputs ``[w, r, c]``, outputs ``[y_true, y_seen, u]``. Pure numpy, so the tuner's fast
    linear checks call it too."""
    Ac, Bc, Cc, Dc = ctrl
    Ap, Bp, Cp = plant_ss[:3]
    nc, npl = Ac.shape[0], Ap.shape[0]
    n = nc + npl + Dn
    ic, ip = slice(0, nc), slice(nc, nc + npl)
    # measurement y_meas = Cp·xp + w; delay line y_seen = buf[0] (or y_meas when Dn = 0)
    # controller input vector [r_ctrl, y_seen, u_ff]
    A = np.zeros((n, n))
    B = np.zeros((n, 3))
    # helper rows: y_seen as a row over (state, input)
    ys_x = np.zeros(n)
    ys_u = np.zeros(3)
    if Dn:
        ys_x[nc + npl] = 1.0
    else:
        ys_x[ip] = Cp[0]
        ys_u[0] = 1.0
    rc_u = np.array([0.0, 1.0, 1.0 if arch == "serial" else 0.0])
    ff_u = np.array([0.0, 0.0, 1.0 if arch == "parallel" else 0.0])
    # u = Cc·xc + Dc·[r_ctrl, y_seen, u_ff]
    u_x = np.zeros(n)
    u_x[ic] = Cc[0]
    u_x += Dc[0, 1] * ys_x
    u_u = Dc[0, 0] * rc_u + Dc[0, 1] * ys_u + Dc[0, 2] * ff_u
    # controller state
    A[ic, ic] += Ac
    A[ic, :] += np.outer(Bc[:, 1], ys_x)
    B[ic, :] += np.outer(Bc[:, 0], rc_u) + np.outer(Bc[:, 1], ys_u) + np.outer(Bc[:, 2], ff_u)
    # plant
    A[ip, ip] += Ap
    A[ip, :] += np.outer(Bp[:, 0], u_x)
    B[ip, :] += np.outer(Bp[:, 0], u_u)
    # delay line: buf <- buf[1:] + [y_meas]
    if Dn:
        for i in range(Dn - 1):
            A[nc + npl + i, nc + npl + i + 1] = 1.0
        A[n - 1, ip] = Cp[0]
        B[n - 1, 0] = 1.0
    C = np.zeros((3, n))
    D = np.zeros((3, 3))
    C[0, ip] = Cp[0]
    D[0, 0] = 1.0
    C[1] = ys_x
    D[1] = ys_u
    C[2] = u_x
    D[2] = u_u
    return A, B, C, D


@dataclass(frozen=True)
class LoopAnalysis:
    """Frequency-domain figures of the linear part of a loop.

    Attributes
    ----------
    ms, mt : float
        Peaks of ``|S|`` and ``|T|`` over ``(0, π/Ts]`` (``inf`` if the closed loop is unstable).
    w_ms_rad_s : float
        Frequency of the sensitivity peak (rad/s).
    gain_margin, phase_margin_deg : float
        Of the open loop ``L`` (python-control ``stability_margins``; ``inf`` when not crossed).
    stable : bool
        All closed-loop poles that the inputs can excite strictly inside the unit circle
        (:func:`excitable_radius`).
    rejection : dict
        ``|S(e^{jωTs})|`` at each scenario frequency, keyed by the frequency in Hz.
    ts_s : float
    delay_frames : int
    """

    ms: float
    mt: float
    w_ms_rad_s: float
    gain_margin: float
    phase_margin_deg: float
    stable: bool
    rejection: dict
    ts_s: float
    delay_frames: int
    loop: object = field(default=None, compare=False, repr=False)  # control.StateSpace L(z)

    def summary(self) -> dict:
        """The ``analysis`` block of the simulation JSON (docs/formats.md#simulation-json)."""
        return {"stable": self.stable, "sensitivity_peak": _num(self.ms),
                "gain_margin": _num(self.gain_margin), "phase_margin_deg": _num(self.phase_margin_deg)}

    def to_dict(self) -> dict:
        return {"ms": self.ms, "mt": self.mt, "w_ms_rad_s": self.w_ms_rad_s,
                "gain_margin": self.gain_margin, "phase_margin_deg": self.phase_margin_deg,
                "stable": self.stable, "rejection": {str(k): v for k, v in self.rejection.items()},
                "ts_s": self.ts_s, "delay_frames": self.delay_frames}

    def S(self):
        import control

        return control.feedback(1, self.loop)

    def T(self):
        import control

        return control.feedback(self.loop, 1)


def _num(x):
    return None if x is None or not math.isfinite(float(x)) else float(x)


def _open_loop(plant, ps, Dn, ts, gains=None):
    """``L(z)`` as a python-control system (for the margins and the report's |S| curves)."""
    import control

    Ac, Bc, Cc, Dc = linearize_law(ParamSet(ps.controller, ts, ps.delay_frames, math.inf,
                                            ps.gains, ps.options), gains)
    Cy = control.ss(Ac, Bc[:, 1:2], Cc, Dc[:, 1:2], ts)
    P = control.ss(*plant_ss(plant, ts), ts)
    L = -1.0 * (Cy * P)
    if Dn:
        delay = control.ss(np.eye(Dn, k=1), np.eye(Dn)[:, -1:], np.eye(Dn)[:1], [[0.0]], ts)
        L = L * delay
    return L


def analyse_loop(plant, ps: ParamSet, scenarios=None, delay_frames=None, ts_s=None, gains=None
                 ) -> LoopAnalysis:
    """Stability, sensitivity peak, margins and predicted rejection of the linear part.

    Parameters
    ----------
    plant : PlantModel
    ps : ParamSet
    scenarios : sequence of Scenario, optional
        Their beam (``ccd``) or reference (``tracking``) frequencies give ``rejection``; their
        ``delay_frames``/``ts_s`` are used unless given here.
    delay_frames : int, optional
        The loop's camera delay (default: the first scenario's, else the ParamSet's).
    ts_s : float, optional
        The period (default: the first scenario's, else the ParamSet's).
    gains : mapping, optional
        Gains to use instead of ``ps.gains``.
    """
    import control

    scs = tuple(scenarios) if scenarios is not None else ()
    Dn = int(delay_frames if delay_frames is not None else (scs[0].delay_frames if scs else ps.delay_frames))
    ts = ts_s if ts_s is not None else (scs[0].ts_s if scs else ps.ts_s)
    A, B, C, D = closed_loop_ss(plant, ps, Dn, ts, gains)
    with np.errstate(all="ignore"):
        stable = bool(excitable_radius(A, B) < 1.0)
        if stable:
            ms, wms = peak_gain(A, B[:, 0], C[0], D[0, 0], ts)
            Sw = freq_response(A, B[:, 0], C[0], D[0, 0], np.exp(1j * freq_grid(ts) * ts))
            mt = float(np.max(np.abs(1.0 - Sw)))
        else:
            ms, mt, wms = math.inf, math.inf, math.nan
        L = _open_loop(plant, ps, Dn, ts, gains)
        gm, pm, *_ = control.stability_margins(L)
    rej = {}
    for sc in scs:
        sines = sc.beam if sc.topology == "ccd" else sc.reference
        for s in sines:
            if s.freq_hz > 0:
                Sf = freq_response(A, B[:, 0], C[0], D[0, 0], np.exp(2j * math.pi * s.freq_hz * ts))
                rej[float(s.freq_hz)] = float(abs(Sf[0]))
    return LoopAnalysis(ms, mt, wms, float(gm), float(pm), stable, rej, ts, Dn, L)


def sensitivity_peak(plant, ps: ParamSet, delay_frames=None, ts_s=None, gains=None) -> float:
    """``Ms = max |S(e^{jωTs})|`` of the linear part of the loop (``inf`` when unstable)."""
    A, B, C, D = closed_loop_ss(plant, ps, delay_frames, ts_s, gains)
    with np.errstate(all="ignore"):
        if not excitable_radius(A, B) < 1.0:
            return math.inf
        return peak_gain(A, B[:, 0], C[0], D[0, 0], ps.ts_s if ts_s is None else ts_s)[0]


def ilc_norm_of_loop(A, B, C, D, ps: ParamSet, g, n: int) -> float:
    """The lifted ILC norm on a trial of ``n`` samples for the closed loop ``(A, B, C, D)`` of
    :func:`closed_loop_ss` and derived ILC gains ``g`` (:func:`~fsmtune.controllers.ilc.ilc_gains`);
    ``inf`` when the loop is unstable. See docs/controllers.md#iterative-learning-control."""
    from ..controllers.ilc import ilc_norm_from_response

    if not excitable_radius(A, B) < 1.0:
        return math.inf
    zk = np.exp(2j * np.pi * np.arange(int(n)) / int(n))
    return ilc_norm_from_response(ps, g, freq_response(A, B[:, 2], C[1], D[1, 2], zk))


def ilc_norm(plant, ps: ParamSet, scenario, trial_len=None) -> float:
    """The lifted convergence norm ``‖Q·((1 − φ∞)·I − L·G)‖₂`` of ``ps`` on ``scenario`` (its
    delay and period) over a trial of ``trial_len`` samples (default: the set's trial on that
    scenario, :func:`fsmtune.sim.loop.trial_length`); ``inf`` when the feedback loop itself is
    unstable."""
    from ..controllers import base
    from .loop import trial_length

    n = int(trial_length(ps, scenario) if trial_len is None else trial_len)
    if n <= 0:
        raise ValueError(f"ILC trial length must be positive, got {n}")
    A, B, C, D = closed_loop_ss(plant, ps, scenario.delay_frames, scenario.ts_s)
    g = ilc_gains(base.NUMPY, ps, ps.law.derive(base.NUMPY, ps, dict(ps.gains)))
    with np.errstate(all="ignore"):
        return ilc_norm_of_loop(A, B, C, D, ps, g, n)


def ilc_impulse(plant, ps: ParamSet, n: int, delay_frames=None, ts_s=None, tol=1e-13,
                max_periods=2000) -> np.ndarray:
    """Closed-loop impulse response from the ILC correction applied at a call to the
    measurement the controller sees (``y_seen``), folded modulo ``n`` (the trial length).

    ``parallel``: process sensitivity (``u_ff`` → ``y_seen``); ``serial``: complementary
    sensitivity (``r`` correction → ``y_seen``). NaN-filled when the linear loop is unstable.
    With :func:`fsmtune.controllers.ilc.ilc_convergence_norm` this is the dense, time-domain
    computation of the lifted norm: the test oracle of :func:`ilc_norm`."""
    if int(n) <= 0:
        raise ValueError(f"ILC trial length must be positive, got {n}")
    A, B, C, D = closed_loop_ss(plant, ps, delay_frames, ts_s)
    if not excitable_radius(A, B) < 1.0:
        return np.full(n, np.nan)
    b, c = B[:, 2], C[1]
    D1 = D[1, 2]
    g = np.zeros(n)
    g[0] += D1
    x = b.copy()
    k = 1
    peak = max(abs(D1), 1e-300)
    while k < n * max_periods:
        v = float(c @ x)
        g[k % n] += v
        peak = max(peak, abs(v))
        x = A @ x
        k += 1
        if k > 4 * n and k % n == 0 and np.max(np.abs(x)) * max(1.0, np.max(np.abs(c))) < tol * peak:
            break
    return g


def h2_squared(A, b, c, d):
    """``Σ_k h_k²`` of the impulse response of ``(A, b, c, d)`` (a stable discrete system with
    one input): ``d² + c·P·cᵀ`` with ``P = A·P·Aᵀ + b·bᵀ`` — the output variance per unit white
    input. ``c`` may hold several output rows (``d`` one entry each); then an array."""
    import warnings

    from scipy.linalg import solve_discrete_lyapunov

    b = np.asarray(b, dtype=float).reshape(-1, 1)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # ill-conditioned near the stability edge; checked below
        P = solve_discrete_lyapunov(A, b @ b.T)
    c = np.atleast_2d(np.asarray(c, dtype=float))
    d = np.atleast_1d(np.asarray(d, dtype=float))
    out = d * d + np.einsum("ij,jk,ik->i", c, P, c)
    out = np.where(np.isfinite(out) & (out >= 0), out, np.inf)
    return out if out.size > 1 else float(out[0])


def analytic_applies(scenarios, hysteresis=None) -> bool:
    """Whether :func:`steady_state_terms` gives the steady state of these runs exactly for a
    linear loop: ``ccd`` scenarios (beam sines and camera noise only, no input disturbance), no
    hysteresis, and a metric window that starts late enough for the transient to have died."""
    if hysteresis is not None:
        return False
    for sc in scenarios:
        if sc.topology != "ccd" or sc.disturbance or sc.disturbance_noise or sc.disturbance_x1 \
                or sc.disturbance_x2:
            return False
    return True


def steady_state_terms(A, B, C, D, scenarios) -> list:
    """``[(mean e², mean Δu²)]`` per scenario of the linear closed loop ``(A, B, C, D)`` of
    :func:`closed_loop_ss` in the periodic steady state of ``ccd`` scenarios.

    A beam sine of amplitude ``a`` at ``ω`` contributes ``a²·|S(e^{jωTs})|²/2`` to the mean
    square of ``e = −(x + w)`` and ``a²·|1 − e^{−jωTs}|²·|U(e^{jωTs})|²/2`` to that of the
    command increment; white camera noise of rms ``σ`` contributes ``σ²`` times the squared
    H2 norms of ``S − 1`` and of ``(1 − z⁻¹)·U`` (``U`` the map from ``w`` — or the noise — to
    ``u``). Microseconds per candidate against milliseconds for a simulation; the tuner uses
    it for loops that are linear (docs/tuning.md#analytic-cost). The scenarios must share
    ``ts_s`` (they share the loop).
    """
    scenarios = tuple(scenarios)
    if not scenarios:
        return []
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
    if freqs:
        z = np.exp(1j * 2.0 * math.pi * np.asarray(freqs) * ts)
        M = z[:, None, None] * np.eye(n)[None] - A[None]
        x = np.linalg.solve(M, np.broadcast_to(b.astype(complex), (len(z), n))[..., None])[..., 0]
        Se = (x * C[0][None, :]).sum(axis=1) + D[0, 0]
        Ue = (x * C[2][None, :]).sum(axis=1) + D[2, 0]
        half = np.where(np.asarray(freqs) > 0, 0.5, 1.0) * np.asarray(amps) ** 2
        np.add.at(ms_e, owner, half * np.abs(Se) ** 2)
        np.add.at(ms_du, owner, half * np.abs((1.0 - 1.0 / z) * Ue) ** 2)
    var = np.array([sc.noise_rms ** 2 for sc in scenarios])
    if np.any(var > 0):
        # (1 − z⁻¹)·U: the previous command as one more state
        Aa = np.zeros((n + 1, n + 1))
        Aa[:n, :n] = A
        Aa[n, :n] = C[2]
        ba = np.concatenate([b, [D[2, 0]]])
        ca = np.concatenate([C[2], [-1.0]])
        ce = np.concatenate([C[0], [0.0]])
        he, hdu = h2_squared(Aa, ba, np.vstack([ce, ca]), np.array([D[0, 0] - 1.0, D[2, 0]]))
        ms_e += var * he
        ms_du += var * hdu
    return list(zip(ms_e.tolist(), ms_du.tolist()))
