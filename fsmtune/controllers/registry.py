"""The law registry: every controller kind with its gains and options, declared once.

A gain is declared by a :class:`GainSpec` (default, admissible range, unit), an option by an
:class:`OptionSpec` (allowed values, default); a kind (:class:`KindSpec`) lists which of them it
uses, the module object of its law and the ``FSM_KIND_*`` identifier of the firmware header.
Everything that names a kind, a gain or an option — :class:`~fsmtune.controllers.base.ParamSet`,
params files, the tuner's budgets and spaces, the CLI's choices, the C header, the paper's
presets — reads it from here, and a name that is not here is rejected with the valid ones.

The admissible ranges are those for which the law is defined (a positive observer bandwidth,
``0 < q1 ≤ p1``, an integer ILC lead), not search bounds: the tuner's bounds depend on the plant
and live in :mod:`fsmtune.tune.space`. Equations: docs/controllers.md.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from types import MappingProxyType

from ..validate import LIMITS

__all__ = ["GainSpec", "OptionSpec", "KindSpec", "GAINS", "OPTIONS", "KINDS", "KIND_NAMES",
           "PAPER_GAINS", "kind_spec", "gain_names", "option_names", "check_kind", "check_gains",
           "check_options", "check_names"]


@dataclass(frozen=True)
class GainSpec:
    """One gain: name, default, admissible range and unit.

    ``lo``/``hi`` are inclusive unless ``open_lo``/``open_hi``; ``nonzero`` excludes 0 (a gain
    that is divided by and may carry the plant's sign); ``integer`` gains are whole numbers."""

    name: str
    default: float
    lo: float = -math.inf
    hi: float = math.inf
    unit: str = ""
    doc: str = ""
    open_lo: bool = False
    open_hi: bool = False
    nonzero: bool = False
    integer: bool = False

    def describe(self) -> str:
        """The admissible range as text, e.g. ``(0, inf)`` or ``integer in [0, 20000]``."""
        rng = f"{'(' if self.open_lo else '['}{self.lo:g}, {self.hi:g}{')' if self.open_hi else ']'}"
        rng = rng.replace("[-inf", "(-inf").replace("inf]", "inf)")
        return ("integer in " if self.integer else "") + rng + (", not 0" if self.nonzero else "")

    def check(self, value) -> str | None:
        """``None`` when ``value`` is admissible, else the reason (one line)."""
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            return f"gain {self.name} must be a number, got {value!r}"
        v = float(value)
        ok = (math.isfinite(v) and (v > self.lo if self.open_lo else v >= self.lo)
              and (v < self.hi if self.open_hi else v <= self.hi)
              and not (self.nonzero and v == 0.0) and not (self.integer and v != int(v)))
        return None if ok else f"gain {self.name}={v!r} is outside its range {self.describe()}"


@dataclass(frozen=True)
class OptionSpec:
    """One discrete design choice: its allowed values and default."""

    name: str
    values: tuple
    default: object
    doc: str = ""

    def check(self, value) -> str | None:
        """``None`` when ``value`` is one of :attr:`values` (of the same type: ``1`` is not
        ``True``), else the reason (one line)."""
        if any(value == v and type(value) is type(v) for v in self.values):
            return None
        return (f"option {self.name}={value!r} is not valid; valid: "
                f"{', '.join(repr(v) for v in self.values)}")


def _g(*specs):
    return MappingProxyType({s.name: s for s in specs})


_POS = dict(lo=0.0, open_lo=True)
_NONNEG = dict(lo=0.0)

#: every gain any law uses; defaults of the TD, ESO and SMC gains are the paper's
GAINS = _g(
    # tracking differentiator (docs/controllers.md#tracking-differentiator)
    GainSpec("r", 50.0, unit="1/s²", doc="TD speed factor (0: the TD holds still)", **_NONNEG),
    GainSpec("h", 0.01, unit="s", doc="TD filter factor (0: the bang-bang limit)", **_NONNEG),
    # extended state observer (docs/controllers.md#extended-state-observer)
    GainSpec("w0", 10.0, unit="rad/s", doc="observer bandwidth", **_POS),
    GainSpec("b0", 2.26e7, unit="output/(input·s²)", doc="input gain of the model", nonzero=True),
    GainSpec("a0", 1.42e7, unit="1/s²", doc="plant model wn²"),
    GainSpec("a1", 6.03e3, unit="1/s", doc="plant model 2·zeta·wn"),
    # sliding-mode law with adaptive gain (docs/controllers.md#improved-adrc-law)
    GainSpec("c", 100.0, unit="1/s", doc="sliding surface slope", **_POS),
    GainSpec("lambda1", 200.0, unit="1/s", doc="linear reaching gain", **_NONNEG),
    GainSpec("mu1", 300.0, doc="fractional reaching gain", **_NONNEG),
    GainSpec("q1", 5.0, doc="fractional power numerator (q1 <= p1)", **_POS),
    GainSpec("p1", 7.0, doc="fractional power denominator", **_POS),
    GainSpec("gamma1", 1.0, doc="adaptation rate of D-hat", **_NONNEG),
    GainSpec("d_max", 1.0e5, unit="b0·input", doc="bound of D-hat (adaptive='bounded')", **_NONNEG),
    # Han's NLSEF (docs/controllers.md#nlsef)
    GainSpec("beta1", 2.0e4, doc="error gain", **_NONNEG),
    GainSpec("beta2", 300.0, doc="error-rate gain", **_NONNEG),
    GainSpec("alpha1", 0.75, doc="fal power of the error", **_POS),
    GainSpec("alpha2", 1.25, doc="fal power of the error rate", **_POS),
    GainSpec("delta", 0.01, unit="output", doc="fal linear zone", **_POS),
    # PID (docs/controllers.md#pid)
    GainSpec("kp", 0.05, unit="input/output", doc="proportional gain"),
    GainSpec("ki", 214.0, unit="input/(output·s)", doc="integral gain"),
    GainSpec("kd", 0.0, unit="input·s/output", doc="derivative gain"),
    GainSpec("tf_s", 1.0e-3, unit="s", doc="derivative filter time constant", **_NONNEG),
    GainSpec("kaw", 200.0, unit="1/s", doc="anti-windup back-calculation gain", **_NONNEG),
    # integrator (docs/controllers.md#integrator)
    GainSpec("g", 0.34, doc="integrator gain (normalised by k)"),
    GainSpec("g2", 0.05, doc="second integrator gain (0: single integrator)"),
    GainSpec("leak", 1.0, lo=0.0, hi=1.0, doc="leak factor (1: pure integrator)"),
    GainSpec("k", 1.0, unit="output/input", doc="plant static gain used to normalise", nonzero=True),
    # iterative learning control (docs/controllers.md#ilc)
    GainSpec("ilc_p", 1.0, doc="learning gain P"),
    GainSpec("ilc_gamma", 0.5, unit="s", doc="learning gain Gamma (derivative)"),
    GainSpec("ilc_lead", math.nan, lo=0.0, hi=1000.0, unit="samples", integer=True,
             doc="lead l (default delay_frames + 1)"),
    GainSpec("ilc_trial_len", 0.0, lo=0.0, hi=float(LIMITS["ilc_trial_len"][1]), unit="samples",
             integer=True,
             doc="trial length N (0: the scenario's own trial)"),
    GainSpec("ilc_forget_phi", 0.0, lo=0.0, hi=1.0, doc="constant forgetting (ilc_forget='const')"),
    GainSpec("ilc_q_halfwidth", 0.0, lo=0.0, hi=1000.0, unit="samples", integer=True,
             doc="Q-filter half-width (0: none)"),
    GainSpec("ilc_q_cutoff_hz", 0.0, lo=0.0, hi=1e6, unit="Hz",
             doc="Q-filter cutoff: a Hann-windowed sinc (0: the Hann window alone)"),
)

#: every option any kind understands
OPTIONS = MappingProxyType({s.name: s for s in (
    OptionSpec("eso_model", ("plant", "none"), "plant", "model part f0 of the observer"),
    OptionSpec("eso_disc", ("euler", "zoh"), "euler", "observer discretisation"),
    OptionSpec("eso_form", ("han", "current"), None, "observer update form (default by eso_disc)"),
    OptionSpec("eso_delay_comp", (False, True), False, "predict over the camera delay"),
    OptionSpec("adaptive", ("bounded", "eq20"), "bounded", "adaptive switching gain"),
    OptionSpec("ilc", (False, True), False, "learn between trials"),
    OptionSpec("ilc_arch", ("parallel", "serial"), "parallel", "where the learned signal enters"),
    OptionSpec("ilc_forget", ("paper", "const", "none"), "paper", "forgetting factor"),
)})

_TD = ("r", "h")
_ESO = ("w0", "b0", "a0", "a1")
_SMC = ("c", "lambda1", "mu1", "q1", "p1", "gamma1", "d_max")
_NLSEF = ("beta1", "beta2", "alpha1", "alpha2", "delta")
_ILC = ("ilc_p", "ilc_gamma", "ilc_lead", "ilc_trial_len", "ilc_forget_phi", "ilc_q_halfwidth",
        "ilc_q_cutoff_hz")
_ESO_OPTS = ("eso_model", "eso_disc", "eso_form", "eso_delay_comp")
_ILC_OPTS = ("ilc", "ilc_arch", "ilc_forget")


@dataclass(frozen=True)
class KindSpec:
    """A controller kind: its gains (without the ILC ones), options, law object and C id."""

    name: str
    law: str
    gains: tuple
    options: tuple
    c_id: int
    learns: bool = False
    doc: str = ""

    def gain_names(self, learning: bool | None = None) -> tuple:
        """The kind's gains, with the ILC gains when the set learns (default: the kind's own)."""
        learn = self.learns if learning is None else learning
        return self.gains + (_ILC if learn else ())

    @property
    def accepted_gains(self) -> tuple:
        """Every gain a set of this kind may carry: its own and, since any kind can learn
        (option ``ilc``), the ILC gains."""
        return self.gains + _ILC


KINDS = MappingProxyType({k.name: k for k in (
    KindSpec("adrc", "fsmtune.controllers.adrc:ADRC", _TD + _ESO + _NLSEF, _ESO_OPTS + _ILC_OPTS,
             1, doc="traditional ADRC: TD + ESO + NLSEF"),
    KindSpec("improved-adrc", "fsmtune.controllers.adrc:IMPROVED_ADRC", _TD + _ESO + _SMC,
             _ESO_OPTS + ("adaptive",) + _ILC_OPTS, 2, doc="TD + ESO + sliding mode, adaptive gain"),
    KindSpec("improved-adrc-ilc", "fsmtune.controllers.adrc:IMPROVED_ADRC_ILC", _TD + _ESO + _SMC,
             _ESO_OPTS + ("adaptive",) + _ILC_OPTS, 3, learns=True,
             doc="improved ADRC with iterative learning"),
    KindSpec("pid", "fsmtune.controllers.pid:LAW", ("kp", "ki", "kd", "tf_s", "kaw"), _ILC_OPTS, 4,
             doc="PID baseline, filtered derivative, anti-windup"),
    KindSpec("integrator", "fsmtune.controllers.integrator:LAW", ("g", "g2", "leak", "k"), _ILC_OPTS,
             5, doc="adaptive-optics integrator baseline"),
)})
KIND_NAMES = tuple(KINDS)

#: the paper's improved-ADRC gains (γ1 is not given there: 1), the plant-model observer on the
#: paper plant; presets and the tuner's paper start read them from here
PAPER_GAINS = MappingProxyType({n: GAINS[n].default for n in _TD + _ESO + _SMC})


def kind_spec(kind) -> KindSpec:
    """The :class:`KindSpec` of ``kind``; an unknown kind lists the valid ones."""
    try:
        return KINDS[kind]
    except (KeyError, TypeError):
        raise ValueError(f"unknown controller kind {kind!r}; valid: {', '.join(KIND_NAMES)}") from None


def _learning(spec: KindSpec, options) -> bool:
    return bool(options.get("ilc", spec.learns))


def gain_names(kind, options=None) -> tuple:
    """The gain names a set of ``kind`` with ``options`` takes (ILC gains when it learns).

    ``options`` is a mapping of option name to value (only ``ilc`` matters here; default: the
    kind's own choice). An unknown kind is a ``ValueError`` listing the valid ones.
    """
    spec = kind_spec(kind)
    return spec.gain_names(_learning(spec, dict(options or {})))


def option_names(kind) -> tuple:
    """The option names the controller kind ``kind`` understands (:attr:`KindSpec.options`)."""
    return kind_spec(kind).options


def check_kind(kind) -> str | None:
    """``None`` when ``kind`` is a controller kind of :data:`KINDS`, else the reason (with the
    valid kinds)."""
    return None if kind in KINDS else f"unknown controller kind {kind!r}; valid: {', '.join(KIND_NAMES)}"


def check_options(kind, options) -> str | None:
    """``None`` when every entry of ``options`` (name -> value) is an option of ``kind`` with
    an allowed value, else the reason (one line, with the valid names or values)."""
    spec = kind_spec(kind)
    for name, value in dict(options).items():
        if name not in spec.options:
            return f"unknown option {name!r} for {kind}; valid: {', '.join(spec.options)}"
        why = OPTIONS[name].check(value)
        if why:
            return why
    return None


def check_gains(kind, gains) -> str | None:
    """``None`` when every entry of ``gains`` (name -> number) is a gain ``kind`` accepts
    (:attr:`KindSpec.accepted_gains`) with an admissible value and ``q1 <= p1``, else the
    reason (one line, with the valid names or the range)."""
    names = kind_spec(kind).accepted_gains
    for name, value in dict(gains).items():
        if name not in names:
            return f"unknown gain {name!r} for {kind}; valid: {', '.join(names)}"
        why = GAINS[name].check(value)
        if why:
            return why
    q1, p1 = dict(gains).get("q1"), dict(gains).get("p1")
    if q1 is not None and p1 is not None and not float(q1) <= float(p1):
        return f"gain q1={q1!r} must not exceed p1={p1!r} (the power q1/p1 is at most 1)"
    return None


def check_names(what: str, given, valid) -> None:
    """Raise ``ValueError`` naming the first of ``given`` that is not in ``valid`` (a budget key,
    a scenario key, ...), with the valid ones; ``what`` names the kind of name in the message
    (``"unknown {what} 'x'; valid: ..."``)."""
    for name in given:
        if name not in valid:
            raise ValueError(f"unknown {what} {name!r}; valid: {', '.join(valid)}")
