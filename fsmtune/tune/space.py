"""The tuner's search spaces: decision variables in log space with bounds, per controller kind.

A :class:`Space` is one continuous sub-problem: the free gains (each a :class:`Var` with bounds,
searched in ``log10``), the gains held fixed, and one combination of the kind's discrete choices
(observer model and discretisation; ILC architecture, lead, Q-filter, forgetting). The discrete
choices are enumerated (:func:`feedback_spaces`, :func:`ilc_spaces`) and each space is solved on its
own; the tuner keeps the best accepted one.

Bounds and why (paper plant units: µrad, V, s; ``Ts`` the controller period;
docs/tuning.md#search-spaces, docs/tuning.md#bounds):

* ESO bandwidth ``w0`` in ``[1, 1.9/Ts]`` rad/s: the Euler observer's error poles sit at
  ``1 − w0·Ts`` (``f0 = 0``), Schur-stable only for ``w0·Ts < 2`` — the discrete stability limit
  bounds the variable so the search never visits an observer that diverges on its own; for
  ``zoh`` the poles are ``exp(−w0·Ts)`` and the same range is used.
* ``b0`` in ``[10⁻², 10²]·b`` (plant-model observer) or ``[1, 10⁸]`` (``f0 = 0``, a tuning gain).
* SMC ``c``, ``λ1`` in ``[0.1, 10⁵]`` 1/s; ``μ1`` in ``[10⁻³, 10⁵]``; ``γ1`` in ``[10⁻⁴, 10³]``;
  ``D̂_max`` in ``[10⁻², 10⁵]`` (units of ``b0·u``).
* NLSEF ``β1`` in ``[1, 10⁸]``, ``β2`` in ``[10⁻², 10⁵]``, ``α1`` in ``[0.2, 1]``, ``α2`` in
  ``[1, 2]``, ``δ`` in ``[10⁻³, 10]`` µrad.
* PID (gains in units of ``1/k``): ``kp·k`` in ``[10⁻⁴, 2]``, ``ki·k`` in ``[1, 2/Ts]``,
  ``kd·k`` in ``[10⁻⁸, 10⁻²]`` s, ``tf`` in ``[Ts/10, 100·Ts]``.
* integrator ``g`` in ``[10⁻³, 2]``, ``g2`` in ``[10⁻⁶, 1]`` (normalised by ``k``).
* ILC ``P`` in ``[10⁻³, 2]``, ``Γ`` in ``[10⁻⁸, 10⁻²]`` s, constant forgetting ``φ`` in
  ``[10⁻⁴, 0.2]``; lead ``D + {0, 1, 2}``; ``serial`` and ``parallel``; Q half-width 0, 2, 5, 7 or 10.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Mapping

import numpy as np

from ..controllers.registry import KIND_NAMES, PAPER_GAINS

__all__ = ["Var", "Space", "quasi_random", "feedback_spaces", "ilc_spaces", "sinc_q_filters", "bandwidth_start",
           "paper_start", "FEEDBACK_KIND", "KIND_NAMES", "BUDGET_LIMITS", "check_budget"]

#: admissible values of the tuner's budget keys (``fsmtune.tune.BUDGETS``; docs/limits.md):
#: ``(kind, lo, hi)``, kind ``int``, ``float``, ``bool`` or ``ints``/``floats`` (a list of 1 to 5
#: such values, one per smoothing stage). The upper ends keep the largest budget to hours on one
#: core: DE evaluates ``popsize · dim · (maxiter + 1)`` candidates per space.
BUDGET_LIMITS = MappingProxyType({
    "popsize": ("int", 1, 100), "maxiter_global": ("int", 0, 1000),
    "maxiter_polish": ("ints", 0, 1000), "eps": ("floats", 0.0, 10.0),
    "per_space": ("int", 1, 20), "keep": ("int", 1, 20),
    "polish_spaces": ("int", 1, 64), "polish_spaces_ilc": ("int", 1, 64),
    "ilc_spaces": ("int", 1, 60), "ilc_popsize": ("int", 1, 100), "ilc_maxiter": ("int", 0, 1000),
    "jit": ("bool", None, None), "screen_start": ("bool", None, None), "global": ("bool", None, None),
    "variant_radius": ("float", 0.5, 1.0), "variant_radius_ilc": ("float", 0.5, 1.0),
    "polish_gap": ("float", 0.0, math.inf),
    "race_generations": ("int", 0, 1000), "race_gap": ("float", 0.0, math.inf),
    "analytic_popsize": ("int", 1, 100), "analytic_maxiter": ("int", 0, 1000),
    "analytic_pop_starts": ("int", 0, 20), "pop_starts": ("int", 0, 20),
    "rule_starts": ("int", 0, 20),
})


def check_budget(budget, *, path=None) -> dict:
    """The tuner budget ``budget`` (a mapping of :data:`BUDGET_LIMITS` keys) checked: every key
    known, every value of its type and within its range; returns a plain dict with lists as
    tuples. A bad entry is an :class:`~fsmtune.errors.InputError` naming ``path`` (the option
    or file it came from), the key and the range.

    Parameters
    ----------
    budget : mapping
        Budget keys to values (a name such as ``'fast'`` is resolved by the tuner first).
    path : str, optional
        What to name in the error (e.g. ``'--budget'``).
    """
    from .. import validate as v
    from ..errors import InputError

    budget = v.mapping(dict(budget) if isinstance(budget, Mapping) else budget, path=path,
                       key="budget")
    out = {}
    for key, val in budget.items():
        if key not in BUDGET_LIMITS:
            raise InputError(path, f"budget: unknown key {key!r}; valid: {', '.join(BUDGET_LIMITS)}")
        kind, lo, hi = BUDGET_LIMITS[key]
        k = f"budget.{key}"
        if kind == "bool":
            if not isinstance(val, bool):
                raise InputError(path, f"{k}: expected true or false, got {val!r}"[:120])
            out[key] = val
        elif kind == "int":
            out[key] = v.integer(val, path=path, key=k, lo=lo, hi=hi)
        elif kind == "float":
            if isinstance(val, float) and val == math.inf and hi == math.inf:
                out[key] = val
            else:
                out[key] = v.number(val, path=path, key=k, lo=lo, hi=None if hi == math.inf else hi,
                                    lo_open=(key == "eps"))
        else:
            items = v.sequence(val, path=path, key=k, max_len=5)
            if not items:
                raise InputError(path, f"{k}: expected 1 to 5 values, got none")
            one = v.integer if kind == "ints" else v.number
            kw = {"lo": lo, "hi": hi}
            out[key] = tuple(one(x, path=path, key=f"{k}[{i}]", **kw) for i, x in enumerate(items))
    if "eps" in out and any(e <= 0 for e in out["eps"]):
        raise InputError(path, "budget.eps: every smoothing width must be > 0 (allowed: (0, 10])")
    return out

#: the feedback kind an ILC kind learns on top of
FEEDBACK_KIND = {"improved-adrc-ilc": "improved-adrc"}


def quasi_random(n: int, dim: int, seed: int) -> np.ndarray:
    """``n`` points of the unit cube ``[0, 1)^dim`` (``dim`` dimensions): the Kronecker (R_d)
    sequence ``frac(u + i·α)``, ``α_j = φ_d^-(j+1)`` with ``φ_d`` the root of
    ``x^(d+1) = x + 1``, shifted by a ``u`` drawn from ``seed`` (a Cranley–Patterson rotation).

    Low discrepancy in any dimension and for any ``n``: the screen's and the global stage's
    initial population of the linear kinds on the analytic cost (docs/tuning.md#screen)."""
    phi = 2.0
    for _ in range(60):  # the fixed point of x = (1 + x)^(1/(d+1)), a contraction
        phi = (1.0 + phi) ** (1.0 / (dim + 1))
    alpha = phi ** -np.arange(1, dim + 1, dtype=float)
    u = np.random.default_rng(seed).random(dim)
    return np.mod(u + np.arange(1, n + 1, dtype=float)[:, None] * alpha, 1.0)


@dataclass(frozen=True)
class Var:
    """One decision variable, searched as ``log10(|value|)`` in ``[log10(lo), log10(hi)]``;
    ``sign`` (±1) is the value's sign — a gain that acts through the plant's gain takes the
    plant's sign (a mirror whose gain is negative, docs/tuning.md#bounds)."""

    name: str
    lo: float
    hi: float
    sign: float = 1.0

    def __post_init__(self):
        if not (0 < self.lo < self.hi and math.isfinite(self.hi)) or self.sign not in (1.0, -1.0):
            raise ValueError(f"bad bounds for {self.name}: [{self.lo}, {self.hi}], sign {self.sign}")

    def to_unit(self, v: float) -> float:
        """``|v|`` in ``[lo, hi]`` → ``[0, 1]`` in log space (values outside are clipped). The
        magnitude: a start written for a plant of the other sign maps to the same point."""
        v = abs(float(v))
        v = min(max(v, self.lo), self.hi)
        return (math.log10(v) - math.log10(self.lo)) / (math.log10(self.hi) - math.log10(self.lo))

    def from_unit(self, x: float) -> float:
        x = min(max(float(x), 0.0), 1.0)
        return self.sign * 10.0 ** (math.log10(self.lo) + x * (math.log10(self.hi) - math.log10(self.lo)))


@dataclass(frozen=True)
class Space:
    """A continuous sub-problem: ``variables`` free, ``fixed`` gains held, ``options`` set.

    ``label`` names the discrete choice (e.g. ``eso=none/zoh``) in progress lines and the
    solver report."""

    kind: str
    variables: tuple
    fixed: Mapping = field(default_factory=dict)
    options: Mapping = field(default_factory=dict)
    label: str = ""

    def __post_init__(self):
        object.__setattr__(self, "fixed", MappingProxyType(dict(self.fixed)))
        object.__setattr__(self, "options", MappingProxyType(dict(self.options)))

    def __reduce__(self):
        # picklable (the tuner's tasks on a process pool or Dask): the mappings as plain dicts
        return (Space, (self.kind, self.variables, dict(self.fixed), dict(self.options), self.label))

    @property
    def names(self) -> tuple:
        return tuple(v.name for v in self.variables)

    @property
    def dim(self) -> int:
        return len(self.variables)

    def to_unit(self, gains: Mapping) -> np.ndarray:
        return np.array([v.to_unit(gains[v.name]) for v in self.variables])

    def from_unit(self, x) -> np.ndarray:
        """Gain values (in :attr:`names` order) of a unit-cube point."""
        return np.array([v.from_unit(xi) for v, xi in zip(self.variables, np.asarray(x, dtype=float))])

    def unit_tangents(self, pv) -> np.ndarray:
        """``∂p_k/∂x_k`` at the gains ``pv``: ``p = ±10^(lo + x·(hi − lo))`` in log space, so
        ``p·ln 10·(log hi − log lo)`` (the chain rule of every gradient in the unit cube)."""
        span = np.array([math.log10(v.hi) - math.log10(v.lo) for v in self.variables])
        return np.asarray(pv, dtype=float) * math.log(10.0) * span

    def gains(self, x) -> dict:
        """All gains (fixed and free) of a unit-cube point."""
        return {**dict(self.fixed), **dict(zip(self.names, self.from_unit(x)))}

    def to_dict(self) -> dict:
        return {"label": self.label, "options": dict(self.options), "fixed": dict(self.fixed),
                "variables": [{"name": v.name, "lo": v.lo, "hi": v.hi, **({"sign": -1} if v.sign < 0 else {})}
                              for v in self.variables]}


def _adrc_common(plant, ts_s, model):
    w0 = Var("w0", 1.0, 1.9 / ts_s)
    sb = 1.0 if plant.b > 0 else -1.0
    b0 = (Var("b0", abs(plant.b) * 1e-2, abs(plant.b) * 1e2, sb) if model == "plant"
          else Var("b0", 1.0, 1e8, sb))
    fixed = {"r": PAPER_GAINS["r"], "h": PAPER_GAINS["h"]}
    if model == "plant":
        fixed.update(a0=plant.a0, a1=plant.a1)
    return [w0, b0], fixed


def feedback_spaces(kind: str, plant, ts_s: float = 1e-3, delay_frames: int = 1) -> list:
    """The continuous sub-problems of a feedback kind, one per discrete choice.

    ``improved-adrc-ilc`` gives the spaces of its feedback part (``improved-adrc`` gains with
    the ILC kind's options, learning off); :func:`ilc_spaces` adds the learning gains
    afterwards. See the module docstring for the bounds.

    Parameters
    ----------
    kind : str
        The controller kind (:data:`KIND_NAMES`).
    plant : PlantModel
        Its static gain ``k`` scales the PID bounds and the integrator's fixed ``k``; ``b``,
        ``a0``, ``a1`` give the plant-model observer's ``b0`` range and fixed model.
    ts_s : float
        Controller period (s); bounds ``w0 ≤ 1.9/Ts``, ``ki·k ≤ 2/Ts``, ``tf_s``, the PID's
        ``kaw = 1/(10·Ts)``.
    delay_frames : int
        The loop's camera delay (periods); the ADRC kinds' delay-compensated observer is on
        when it exceeds 1.

    Returns
    -------
    list of Space
        One for ``integrator`` and ``pid``; four for the ADRC kinds (observer model
        ``none``/``plant`` × discretisation ``euler``/``zoh``).
    """
    kind_fb = FEEDBACK_KIND.get(kind, kind)
    k = abs(plant.k)
    if kind_fb == "integrator":
        return [Space(kind, (Var("g", 1e-3, 2.0), Var("g2", 1e-6, 1.0)),
                      {"leak": 1.0, "k": plant.k}, {}, "double integrator")]
    if kind_fb == "pid":
        sk = 1.0 if plant.k > 0 else -1.0
        return [Space(kind, (Var("kp", 1e-4 / k, 2.0 / k, sk), Var("ki", 1.0 / k, 2.0 / ts_s / k, sk),
                             Var("kd", 1e-8 / k, 1e-2 / k, sk), Var("tf_s", ts_s / 10, 100 * ts_s)),
                      {"kaw": 1.0 / (10 * ts_s)}, {}, "pid")]
    out = []
    # discrete observer choices; the plant-model Euler observer is kept: its exclusion (spectral
    # radius > 1 at every w0 for a1·Ts = 6) is found by the ESO-stability check, not assumed
    choices = [("none", "euler"), ("none", "zoh"), ("plant", "zoh"), ("plant", "euler")]
    for model, disc in choices:
        common, fixed = _adrc_common(plant, ts_s, model)
        opts = {"eso_model": model, "eso_disc": disc, "eso_delay_comp": delay_frames > 1}
        if kind_fb == "adrc":
            vs = common + [Var("beta1", 1.0, 1e8), Var("beta2", 1e-2, 1e5), Var("alpha1", 0.2, 1.0),
                           Var("alpha2", 1.0, 2.0), Var("delta", 1e-3, 10.0)]
        else:
            vs = common + [Var("c", 0.1, 1e5), Var("lambda1", 0.1, 1e5), Var("mu1", 1e-3, 1e5),
                           Var("gamma1", 1e-4, 1e3), Var("d_max", 1e-2, 1e5)]
            fixed.update(q1=PAPER_GAINS["q1"], p1=PAPER_GAINS["p1"])
            opts["adaptive"] = "bounded"
        if kind == "improved-adrc-ilc":
            opts["ilc"] = False  # feedback part first; learning is added by ilc_spaces
        out.append(Space(kind, tuple(vs), fixed, opts, f"eso={model}/{disc}"))
    return out


#: Q-filter half-widths enumerated (samples). The wide ones (7, 10: Hann low-passes with their
#: first null at ~125 and ~90 Hz for Ts = 1 ms) let the learning gain stay high with a frame of
#: extra delay — the phase error grows with frequency, and only the passband must converge —
#: at the price of a residual 1 − Q(f) at the disturbance: at 20 Hz and Ts = 1 ms 0.9, 3.7, 6.4
#: and 11.9 % for 2, 5, 7 and 10; the list stops at 10 because a half-width of 20 would leave
#: 38 % (docs/controllers.md#q-filter).
ILC_Q_HALFWIDTHS = (0, 2, 5, 7, 10)
#: the windowed-sinc Q filters tried beside them (:func:`sinc_q_filters`): cutoffs at these
#: multiples of the highest frequency of the scenarios' periodic signals. Near 1 to half the
#: cutoff, they leave a small residual 1 − Q at the disturbance, and with a half-width of
#: ``1.2/(f_c·Ts)`` samples they are closed from 100 Hz up as the Hann filters of 10 samples are
#: (on paper-table1, 27 and 20 samples for 45 and 60 Hz; docs/controllers.md#q-filter)
ILC_Q_SINC_CUTOFFS = (2.25, 3.0)
_SINC_SPAN = 1.2


def sinc_q_filters(scenarios, ts_s: float, trial_len: int = 0) -> tuple:
    """``((halfwidth, cutoff_hz), …)`` of the windowed-sinc Q filters for ``scenarios`` at the
    period ``ts_s`` (:data:`ILC_Q_SINC_CUTOFFS`); empty when no scenario carries a periodic
    signal. A filter whose cutoff reaches 0.45/Ts, or whose taps would span half the trial
    (``trial_len``, else the shortest scenario trial), is left out.

    Parameters
    ----------
    scenarios : sequence of Scenario
        Their beam (``ccd``) or reference (``tracking``) sines set the top frequency.
    ts_s : float
        Controller period (s).
    trial_len : int
        The learning's trial length (samples; 0: the scenarios' own).
    """
    f_top, trials = 0.0, []
    for sc in scenarios:
        sines = sc.beam if sc.topology == "ccd" else sc.reference
        f_top = max([f_top] + [abs(float(s.freq_hz)) for s in sines if s.amplitude != 0])
        trials.append(int(trial_len) or sc.trial_len)
    n = min((t for t in trials if t > 0), default=0)
    out = []
    for mult in ILC_Q_SINC_CUTOFFS:
        fc = mult * f_top
        if not 0.0 < fc < 0.45 / ts_s:
            continue
        m = max(1, int(round(_SINC_SPAN / (fc * ts_s))))
        if m <= 1000 and (n == 0 or 2 * m + 1 <= n // 2):
            out.append((m, float(fc)))
    return tuple(out)


#: the serial learner's TD keeps this multiple of the periodic signal's size in its linear zone
SERIAL_TD_MARGIN = 10.0


def serial_td_speed(scenarios, h_s: float, r_td: float) -> float:
    """The TD speed factor ``r`` of a serial learner: at least ``r_td`` and large enough that
    the TD's linear zone ``|v1 − r + h·v2| ≤ r·h²`` holds :data:`SERIAL_TD_MARGIN` times the
    largest periodic signal of ``scenarios`` (the sum of its sines' amplitudes, with the
    reference offset for ``tracking``). A serial correction goes through the TD, which outside
    that zone limits its acceleration to ``r``: with the paper's ``r = 50`` a 1 µrad correction
    at 5 Hz is throttled to nothing while the linear norm says the learning converges
    (docs/tuning.md#ilc-stage).

    Parameters
    ----------
    scenarios : sequence of Scenario
        Their beam (``ccd``) or reference (``tracking``) sines.
    h_s : float
        The TD's filter factor ``h`` (s); ``r_td`` is kept when it is not positive.
    r_td : float
        The feedback set's speed factor (reference unit/s²).
    """
    if not h_s > 0:
        return float(r_td)
    size = 0.0
    for sc in scenarios:
        sines = sc.beam if sc.topology == "ccd" else sc.reference
        a = sum(abs(float(x.amplitude)) for x in sines)
        if sc.topology != "ccd":
            a += abs(float(sc.reference_offset))
        size = max(size, a)
    return float(max(r_td, SERIAL_TD_MARGIN * size / (h_s * h_s)))


def ilc_spaces(kind: str, feedback_gains: Mapping, feedback_options: Mapping, delay_frames: int = 1,
               trial_len: int = 0, q_filters=(), plant_sign: float = 1.0,
               serial_r: float | None = None) -> list:
    """ILC sub-problems on top of tuned feedback gains: one per architecture, lead, Q-filter and
    forgetting choice (docs/tuning.md#ilc-stage). Free: ``ilc_p``, ``ilc_gamma`` (and
    ``ilc_forget_phi`` with constant forgetting); the feedback gains and the trial length are
    held.

    Parameters
    ----------
    kind : str
        The learning kind (``improved-adrc-ilc``).
    feedback_gains : mapping of str to float
        The tuned feedback gains, held fixed.
    feedback_options : mapping of str to object
        The feedback part's options; ``ilc`` is set to true and ``ilc_arch``, ``ilc_forget``
        added per space.
    delay_frames : int
        The loop's camera delay (periods); the leads enumerated are ``D``, ``D + 1``, ``D + 2``
        samples.
    trial_len : int
        The trial length (samples) written as the gain ``ilc_trial_len``; 0: each scenario's
        own.
    q_filters : sequence of (int, float)
        Windowed-sinc Q filters ``(halfwidth, cutoff_hz)`` to try besides the Hann ones
        (:func:`sinc_q_filters`).
    plant_sign : float
        The sign (±1) of the plant's gain: the parallel architecture's ``ilc_p`` and
        ``ilc_gamma`` (input per output unit, acting through the plant) take it; the serial
        ones (a correction of the reference, dimensionless) do not.
    serial_r : float, optional
        The TD speed factor ``r`` held in the serial spaces (:func:`serial_td_speed`); default:
        the feedback set's.

    Returns
    -------
    list of Space
        ``serial``/``parallel`` × 3 leads × (:data:`ILC_Q_HALFWIDTHS` and ``q_filters``) ×
        ``none``/``const`` forgetting: 60 spaces without sinc filters.
    """
    out = []
    base_opts = {**dict(feedback_options), "ilc": True}
    for arch in ("serial", "parallel"):
        for lead in (delay_frames, delay_frames + 1, delay_frames + 2):
            for q, fc in [(q, 0.0) for q in ILC_Q_HALFWIDTHS] + [tuple(f) for f in q_filters]:
                for forget in ("none", "const"):
                    sg = float(math.copysign(1.0, plant_sign)) if arch == "parallel" else 1.0
                    vs = [Var("ilc_p", 1e-3, 2.0, sg), Var("ilc_gamma", 1e-8, 1e-2, sg)]
                    if forget == "const":
                        vs.append(Var("ilc_forget_phi", 1e-4, 0.2))
                    fixed = {**dict(feedback_gains), "ilc_lead": float(max(lead, 0)),
                             "ilc_q_halfwidth": float(q), "ilc_q_cutoff_hz": float(fc),
                             "ilc_trial_len": float(trial_len)}
                    if forget == "none":
                        fixed["ilc_forget_phi"] = 0.0
                    if arch == "serial" and serial_r is not None:
                        fixed["r"] = float(serial_r)
                    opts = {**base_opts, "ilc_arch": arch, "ilc_forget": forget}
                    out.append(Space(kind, tuple(vs), fixed, opts,
                                     f"ilc={arch}/lead{lead}/q{q}{f's{fc:g}' if fc else ''}/{forget}"))
    return out


def bandwidth_start(space: Space, plant, ts_s: float, delay_frames: int) -> dict:
    """A bandwidth-rule start: crossover ``wc`` a fraction of the delay-limited bandwidth
    (``wc ≈ 0.25/((D + 1.5)·Ts)``), observer ``w0 = 4·wc`` (at most ``1.5/Ts``),
    ``c = λ1 = wc`` (critically damped sliding dynamics), ``b0`` the plant's high-frequency
    gain ``b`` (plant model) or ``4·wc²·k`` for ``f0 = 0``; integrator/PID gains giving the same
    crossover (docs/tuning.md#starts).

    Parameters
    ----------
    space : Space
        The space; only its free gains get a value.
    plant : PlantModel
        Gives ``k`` (output unit per input unit) and ``b``.
    ts_s : float
        Controller period (s).
    delay_frames : int
        The loop's camera delay ``D`` (periods).

    Returns
    -------
    dict
        Gain values (not clipped to the bounds) for the free gains the rule covers.
    """
    wc = 0.25 / ((delay_frames + 1.5) * ts_s)
    k = plant.k
    g = {}
    names = space.names
    if "g" in names:  # integrator: loop gain g/(z−1) crosses at wc·Ts ≈ g
        g.update(g=wc * ts_s, g2=(wc * ts_s) ** 2 / 4)
    if "ki" in names:
        g.update(kp=0.1 / k, ki=wc / k, kd=1e-6 / k, tf_s=ts_s)
    if "w0" in names:
        g.update(w0=min(4 * wc, 1.5 / ts_s))
        g["b0"] = plant.b if space.options.get("eso_model") == "plant" else wc * wc * k * 4
    if "c" in names:
        g.update(c=wc, lambda1=wc, mu1=1.0, gamma1=1e-3, d_max=1.0)
    if "beta1" in names:
        g.update(beta1=wc * wc, beta2=2 * wc, alpha1=0.75, alpha2=1.25, delta=0.1)
    if "ilc_p" in names:
        g.update(ilc_p=0.3, ilc_gamma=1e-6, ilc_forget_phi=1e-3)
    return {n: float(g[n]) for n in names if n in g}


def paper_start(space: Space) -> dict | None:
    """The paper's gains (docs/controllers.md#presets) clipped to the bounds of the space
    (docs/tuning.md#starts): the ``paper:improved-adrc-ilc`` preset, with the NLSEF defaults
    for ``adrc``; the law's defaults for ``pid`` and ``integrator``.

    Parameters
    ----------
    space : Space
        The space; its free gains are looked up.

    Returns
    -------
    dict or None
        The start's free gains; ``None`` when the source lacks one of them.
    """
    from ..controllers.presets import PRESETS

    kind = space.kind
    src = dict(PRESETS["paper:improved-adrc-ilc"].gains)
    if kind in ("pid", "integrator"):
        from ..controllers.base import get_law

        src = dict(get_law(kind).defaults)
    elif kind == "adrc":
        from ..controllers.nlsef import NLSEF_DEFAULTS

        src.update(NLSEF_DEFAULTS)
    if space.options.get("eso_model") == "none" and "b0" in space.names:
        src["b0"] = min(src.get("b0", 1.0), 1e8)
    out = {}
    for v in space.variables:
        if v.name not in src:
            return None
        out[v.name] = min(max(float(src[v.name]), v.lo), v.hi)
    return out
