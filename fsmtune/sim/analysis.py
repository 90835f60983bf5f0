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

Everything here works on one realisation, :func:`closed_loop_ss` (inputs ``[w, r, c]``,
outputs ``[y_true, y_seen, u]``; :mod:`fsmtune.sim.linear_loop`), and one set of numeric tools
that the tuner's linear checks (:mod:`fsmtune.tune.constraints`) call too
(:mod:`fsmtune.sim.lti`): :func:`excitable_radius` (stability over the modes the inputs can
excite: a controller state that nothing feeds, such as a second integrator with zero gain, keeps
its initial value and is not an instability), :func:`freq_response` and :func:`peak_gain` (the
one ``Ms`` computation); and :func:`fsmtune.controllers.ilc.ilc_norm_from_response` for the
lifted ILC norm. The closed-form steady state of a linear loop (the tuner's analytic cost,
:func:`steady_state_terms`, :func:`h2_squared`, :func:`analytic_applies`) is in
:mod:`fsmtune.sim.steady`. The functions of those three modules are importable from here too.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..controllers.base import ParamSet, linearize_law
from ..controllers.ilc import ilc_gains
from .discretise import plant_ss
# the realisation, the numeric tools and the steady state live in their own modules; their
# functions stay importable from here
from .linear_loop import assemble_closed_loop, closed_loop_ss
from .lti import EXCITABLE_RTOL, excitable_radius, freq_grid, freq_response, peak_gain  # noqa: F401
from .steady import analytic_applies, h2_squared, steady_state_terms  # noqa: F401

__all__ = ["LoopAnalysis", "analyse_loop", "sensitivity_peak", "closed_loop_ss",
           "assemble_closed_loop", "excitable_radius", "freq_response", "freq_grid", "peak_gain",
           "ilc_norm", "ilc_norm_of_loop", "ilc_loop_response", "ilc_impulse", "h2_squared",
           "steady_state_terms", "analytic_applies"]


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
    data : DataLoopAnalysis or None
        The same figures on the measured FRF when the plant carries it
        (:func:`fsmtune.sim.data_loop.analyse_on_data`).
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
    data: object = field(default=None, compare=False, repr=False)

    def summary(self) -> dict:
        """The ``analysis`` block of the simulation JSON (docs/formats.md#simulation-json)."""
        d = {"stable": self.stable, "sensitivity_peak": _num(self.ms),
             "gain_margin": _num(self.gain_margin), "phase_margin_deg": _num(self.phase_margin_deg)}
        if self.data is not None:
            d["on_data"] = self.data.to_dict()
        return d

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
        The plant (exact ZOH at the period).
    ps : ParamSet
        The controller as designed; its linear part is analysed.
    scenarios : sequence of Scenario, optional
        Their beam (``ccd``) or reference (``tracking``) frequencies give ``rejection``; their
        ``delay_frames``/``ts_s`` are used unless given here.
    delay_frames : int, optional
        The loop's camera delay (default: the first scenario's, else the ParamSet's).
    ts_s : float, optional
        The period (default: the first scenario's, else the ParamSet's).
    gains : mapping, optional
        Gains to use instead of ``ps.gains``.

    Returns
    -------
    LoopAnalysis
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
    data = None
    if getattr(plant, "measured", None) is not None and stable:
        data = _on_data(plant, ps, Dn, ts, gains, tuple(rej))
    return LoopAnalysis(ms, mt, wms, float(gm), float(pm), stable, rej, ts, Dn, L, data)


def sensitivity_peak(plant, ps: ParamSet, delay_frames=None, ts_s=None, gains=None) -> float:
    """``Ms = max |S(e^{jωTs})|`` of the linear part of the loop (``inf`` when unstable;
    docs/model.md#sensitivity-and-margins).

    Parameters
    ----------
    plant : PlantModel
        The plant.
    ps : ParamSet
        The controller as designed.
    delay_frames : int, optional
        The loop's camera delay in periods (default ``ps.delay_frames``).
    ts_s : float, optional
        The period (s; default ``ps.ts_s``).
    gains : mapping of str to float, optional
        Gains to use instead of ``ps.gains``.

    Returns
    -------
    float
        The peak of ``|S|`` over ``(0, π/Ts]`` (dimensionless), :func:`peak_gain` on the map
        ``w → y_true`` of :func:`closed_loop_ss`; for a plant that carries its measured FRF
        (``plant.measured``) the worse of the model's and the data's
        (docs/model.md#robustness-on-the-data).
    """
    A, B, C, D = closed_loop_ss(plant, ps, delay_frames, ts_s, gains)
    ts = ps.ts_s if ts_s is None else ts_s
    with np.errstate(all="ignore"):
        if not excitable_radius(A, B) < 1.0:
            return math.inf
        ms = peak_gain(A, B[:, 0], C[0], D[0, 0], ts)[0]
    if getattr(plant, "measured", None) is not None:
        ms = max(ms, _on_data(plant, ps, delay_frames, ts, gains).ms)
    return ms


def _on_data(plant, ps, delay_frames, ts, gains=None, freqs_hz=()):
    from .data_loop import analyse_on_data

    if gains is not None:
        ps = ParamSet(ps.controller, ps.ts_s, ps.delay_frames, ps.u_max,
                      {k: float(v) for k, v in dict(gains).items()}, ps.options)
    w, H = plant.measured
    D = ps.delay_frames if delay_frames is None else int(delay_frames)
    return analyse_on_data(w, H, plant.model, ps, D, ts, freqs_hz)


def ilc_norm_of_loop(A, B, C, D, ps: ParamSet, g, n: int) -> float:
    """The lifted ILC norm ``‖Q·((1 − φ∞)·I − L·G)‖₂`` on a trial of ``n`` samples, from the
    closed loop's response at the trial's DFT bins (docs/controllers.md#convergence-norm).

    Parameters
    ----------
    A, B, C, D : numpy.ndarray
        The closed loop ``A``, ``B``, ``C``, ``D`` of :func:`closed_loop_ss` (or
        :func:`assemble_closed_loop`); its map from ``c`` (input 2) to ``y_seen`` (output 1) is
        the ``G`` of the norm.
    ps : ParamSet
        The learning set (its period, forgetting and architecture).
    g : dict
        Derived gains with the ILC constants (:func:`~fsmtune.controllers.ilc.ilc_gains`).
    n : int
        Trial length (samples).

    Returns
    -------
    float
        The norm (< 1: monotone convergence of the trials); ``inf`` when the loop is unstable.
    """
    from ..controllers.ilc import ilc_norm_from_response

    G = ilc_loop_response(A, B, C, D, n)
    return math.inf if G is None else ilc_norm_from_response(ps, g, G)


def ilc_loop_response(A, B, C, D, n: int):
    """The map from the learned value ``c`` (input 2) to ``y_seen`` (output 1) of the closed
    loop at the DFT bins of a trial — the ``G_k`` of
    :func:`~fsmtune.controllers.ilc.ilc_norm_from_response` — or ``None`` when the loop is
    unstable. It does not depend on the learning gains: the tuner keeps it per loop.

    Parameters
    ----------
    A, B, C, D : numpy.ndarray
        The closed loop of :func:`closed_loop_ss` (inputs ``[w, r, c]``, outputs
        ``[y_true, y_seen, u]``).
    n : int
        Trial length (samples).
    """
    if not excitable_radius(A, B) < 1.0:
        return None
    zk = np.exp(2j * np.pi * np.arange(int(n)) / int(n))
    return freq_response(A, B[:, 2], C[1], D[1, 2], zk)


def ilc_norm(plant, ps: ParamSet, scenario, trial_len=None) -> float:
    """The lifted convergence norm ``‖Q·((1 − φ∞)·I − L·G)‖₂`` of ``ps`` on ``scenario``
    (docs/controllers.md#convergence-norm): :func:`ilc_norm_of_loop` on
    :func:`closed_loop_ss` with the scenario's delay and period.

    Parameters
    ----------
    plant : PlantModel
        The plant.
    ps : ParamSet
        A learning parameter set (its gains give ``P``, ``Γ``, lead, Q-filter, forgetting).
    scenario : Scenario
        Gives the loop's ``delay_frames`` and ``ts_s`` (s).
    trial_len : int, optional
        Trial length in samples (default: the set's trial on that scenario,
        :func:`fsmtune.sim.loop.trial_length`); ``ValueError`` when not positive.

    Returns
    -------
    float
        The norm (< 1: monotone convergence); ``inf`` when the feedback loop itself is unstable.
    """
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
    sensitivity (``r`` correction → ``y_seen``). With
    :func:`fsmtune.controllers.ilc.ilc_convergence_norm` this is the dense, time-domain
    computation of the lifted norm: the test oracle of :func:`ilc_norm`
    (docs/controllers.md#convergence-norm).

    Parameters
    ----------
    plant : PlantModel
        The plant.
    ps : ParamSet
        The parameter set; its ILC architecture chooses the input.
    n : int
        Trial length (samples), the folding period; ``ValueError`` when not positive.
    delay_frames : int, optional
        The loop's camera delay in periods (default ``ps.delay_frames``).
    ts_s : float, optional
        The period (s; default ``ps.ts_s``).
    tol : float
        Stop once, after at least four trials' worth of samples and at a whole trial, the state
        times ``max(1, max|c|)`` is below ``tol`` times the peak of the response.
    max_periods : int
        At most ``n·max_periods`` samples of the response are folded in.

    Returns
    -------
    numpy.ndarray, shape (n,)
        The folded response (output unit per unit of ``c``); NaN-filled when the linear loop is
        unstable.
    """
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
