"""The generated firmware header ``fsm_gains.h`` (docs/formats.md#gains-header).

:func:`gains_layout` turns a :class:`~fsmtune.controllers.base.ParamSet` into the C constants
that the shipped ``fsm_ctrl.c`` reads: the compile-time structure (kind, options, array sizes)
as ``#define``s and every number as a field of ``fsm_gains_t``. The numbers are the law's own
``derive(NUMPY, ...)`` output — observer matrices of either discretisation, ``1/b0``,
``q1/p1``, ``δ^(1−α)``, ``Γ/Ts``, Q-filter taps — so the C does no design work, and they are
written as ``float`` literals that parse back to exactly the float32 value of the double.

Layout of ``fsm_gains_t`` (fields present only for the kinds that use them)::

    ts, u_max                                   all kinds (s; actuator unit, FLT_MAX = none)
    td_r, td_h                                  ADRC kinds: TD (eq. 3-6)
    eso_ad[3][3], eso_bd[3], eso_l[3]           ADRC kinds: discrete ESO (eq. 9, 13), Bd·b0
    ctl_m[3], ctl_inv_b                         ADRC kinds: F = m·z = f0 + z3, 1/b0 (eq. 18)
    nlsef_beta1/2, nlsef_alpha1/2, nlsef_delta,
    nlsef_dpow1/2                               adrc: NLSEF, dpow = δ^(1−α)
    smc_c, smc_lambda1, smc_mu1, smc_q_over_p,
    smc_gamma1, smc_d_max                       improved kinds: eq. 14-20
    pid_kp, pid_ki, pid_kaw, pid_d_pole, pid_d_gain          pid
    int_g, int_g2, int_leak, int_inv_k                       integrator
    ilc_p, ilc_gamma_ts, ilc_phi, ilc_q[FSM_ILC_Q_LEN]       ILC (eq. 29), any kind
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass

import numpy as np

from .. import __version__
from ..controllers.base import NUMPY, ParamSet
from ..controllers.registry import KINDS as _KIND_SPECS

__all__ = ["KIND_IDS", "NonFiniteGain", "CField", "GainsLayout", "c_float", "effective_params", "gains_layout",
           "render_gains_header"]

#: ``FSM_KIND_*`` values (stable: firmware may test them).
KIND_IDS = {name: spec.c_id for name, spec in _KIND_SPECS.items()}
_FORGET_IDS = {"none": 0, "paper": 1, "const": 2}
_FLT_MAX = float(np.finfo(np.float32).max)
_ADRC_KINDS = ("adrc", "improved-adrc", "improved-adrc-ilc")


class NonFiniteGain(ValueError):
    """A constant that would be written as NaN or infinity (``fsmtune export`` exits 3)."""


def c_float(value) -> str:
    """A C ``float`` literal (``f`` suffix) for ``value`` rounded to float32.

    The shortest decimal that parses back to the same float32 (numpy's ``unique`` repr), so the
    C compiler reproduces exactly ``numpy.float32(value)``. Refuses NaN and infinities (also a
    finite double beyond the float range, which would round to infinity).
    """
    v = float(value)
    x = np.float32(v) if math.isfinite(v) and abs(v) <= _FLT_MAX else np.float32(np.inf)
    if not np.isfinite(x):
        raise ValueError(f"{v!r} is not a finite float32")
    a = abs(float(x))
    if a == 0.0 or 1e-4 <= a < 1e7:
        s = np.format_float_positional(x, unique=True, trim="0")  # '0.001', '100.0'
    else:
        s = np.format_float_scientific(x, unique=True, trim="0")  # '2.26e+07', '1.0e-05'
    return s + "f"


@dataclass(frozen=True)
class CField:
    """One field of ``fsm_gains_t``: C name, values (1 for a scalar; a flat row-major list
    with ``shape`` for arrays), the array dimensions as C text, and a comment (units)."""

    name: str
    values: tuple
    shape: tuple = ()
    dims: str = ""
    comment: str = ""

    def declaration(self) -> str:
        return f"    float {self.name}{self.dims};"

    def initializer(self) -> str:
        if not self.shape:
            return c_float(self.values[0])
        if len(self.shape) == 1:
            return "{" + ", ".join(c_float(v) for v in self.values) + "}"
        n = self.shape[1]
        rows = [self.values[i:i + n] for i in range(0, len(self.values), n)]
        return "{" + ", ".join("{" + ", ".join(c_float(v) for v in r) + "}" for r in rows) + "}"


@dataclass(frozen=True)
class GainsLayout:
    """What ``fsm_gains.h`` holds for one parameter set: ``defines`` (name, C text, comment),
    ``fields`` (:class:`CField`), plus descriptive ``options`` and the primary ``gains``."""

    kind: str
    defines: tuple
    fields: tuple
    options: dict
    gains: dict
    ilc_trial_len: int

    def field(self, name) -> CField:
        for f in self.fields:
            if f.name == name:
                return f
        raise KeyError(name)

    def define(self, name) -> str:
        for n, v, _ in self.defines:
            if n == name:
                return v
        raise KeyError(name)


def effective_params(ps: ParamSet) -> ParamSet:
    """``ps`` with the kind's default options filled in (what the law actually runs)."""
    law = ps.law
    return ps.with_options(**{**getattr(law, "default_options", {}), **dict(ps.options)})


def _scalar(g, name, what):
    try:
        return float(g[name])
    except KeyError:
        raise ValueError(f"the {what} needs the derived constant {name!r}") from None


def gains_layout(ps: ParamSet, ilc_trial_len: int | None = None) -> GainsLayout:
    """The defines and ``fsm_gains_t`` fields of a parameter set.

    Parameters
    ----------
    ps : ParamSet
    ilc_trial_len : int, optional
        ILC trial length in samples, overriding ``gains['ilc_trial_len']`` (which is 0 when the
        set takes "the scenario's trial"; firmware needs a fixed number).

    Raises
    ------
    ValueError
        Unknown kind/option, an ILC set without a trial length, or a derived constant that is
        not a finite float32.
    """
    if ps.controller not in KIND_IDS:
        raise ValueError(f"kind {ps.controller!r} has no firmware port; valid: {', '.join(KIND_IDS)}")
    ps = effective_params(ps)
    law = ps.law
    g = law.derive(NUMPY, ps, dict(ps.gains))
    kind = ps.controller
    defs, fields = _common_entries(ps)
    options = {}
    if kind in _ADRC_KINDS:
        adrc_defs, adrc_fields, options = _adrc_entries(ps, g, kind)
        defs += adrc_defs
        fields += adrc_fields
    elif kind == "pid":
        fields += _pid_fields(g)
    else:  # integrator
        fields += _integrator_fields(g)
    ilc_defs, ilc_fields, ilc_options, n_trial = _ilc_entries(ps, g, ilc_trial_len)
    defs += ilc_defs
    fields += ilc_fields
    options.update(ilc_options)
    defs.insert(1, ("FSM_ILC_TRIAL_LEN", str(n_trial), "ILC trial length (samples); 0: no ILC"))
    _check_finite(fields)  # refuse before anything is written
    primary = {k: float(v) for k, v in ps.gains.items()}
    return GainsLayout(kind, tuple(defs), tuple(fields), options, primary, n_trial)


def _common_entries(ps: ParamSet):
    """``(defines, fields)`` of every kind: controller period, design delay, actuator limit."""
    defs = [("FSM_TS_S", c_float(ps.ts_s), "controller period (s)"),
            ("FSM_DELAY_FRAMES", str(ps.delay_frames), "measurement delay the set was designed for (samples)")]
    fields = [CField("ts", (ps.ts_s,), comment="controller period (s)"),
              CField("u_max", (ps.u_max if math.isfinite(ps.u_max) else _FLT_MAX,),
                     comment="actuator limit |u| <= u_max" + ("" if math.isfinite(ps.u_max)
                                                               else " (none: FLT_MAX)"))]
    return defs, fields


def _adrc_entries(ps: ParamSet, g, kind: str):
    """``(defines, fields, options)`` of the ADRC kinds: TD, discrete ESO and ``F = m·z``,
    then the NLSEF (``adrc``) or the sliding-mode law (improved kinds)."""
    from ..controllers import eso as _eso

    model, disc, comp = _eso.eso_options(ps)
    form = _eso.eso_form(ps)
    nb = ps.delay_frames if comp else 1
    options = dict(eso_model=model, eso_disc=disc, eso_form=form, eso_delay_comp=comp)
    defs = [("FSM_ESO_FORM_CURRENT", "1" if form == "current" else "0",
             "ESO form: 0 Han's (z1 - y with the previous estimate), 1 current estimator"),
            ("FSM_ESO_NB", str(nb), "stored commands: 1, or delay_frames with delay compensation")]
    fields = [CField("td_r", (g["r"],), comment="TD speed factor r (reference unit/s^2), eq. 3-6"),
              CField("td_h", (g["h"],), comment="TD filter factor h (s)")]
    fields += _eso_fields(g, model, disc)
    if kind == "adrc":
        fields += _nlsef_fields(g)
    else:
        smc_defs, smc_fields, options["adaptive"] = _smc_entries(ps, g)
        defs += smc_defs
        fields += smc_fields
    return defs, fields, options


def _eso_fields(g, model: str, disc: str) -> list:
    """The discrete ESO (``Ad``, ``Bd``, ``L``) and the control law's ``m`` and ``1/b0``."""
    ad = [_scalar(g, f"eso_ad_{i}{j}", "ESO") for i in (1, 2, 3) for j in (1, 2, 3)]
    return [CField("eso_ad", tuple(ad), (3, 3), "[3][3]",
                   f"ESO state matrix Ad ({disc}, model {model}), eq. 9/13"),
            CField("eso_bd", tuple(_scalar(g, f"eso_bd_{i}", "ESO") for i in (1, 2, 3)), (3,), "[3]",
                   "ESO input vector Bd (includes b0)"),
            CField("eso_l", tuple(_scalar(g, f"eso_l_{i}", "ESO") for i in (1, 2, 3)), (3,), "[3]",
                   "ESO gain L (Euler: Ts*[beta01, beta02, beta03])"),
            CField("ctl_m", tuple(_scalar(g, f"ctl_m{i}", "ESO") for i in (1, 2, 3)), (3,), "[3]",
                   "F = m1*z1 + m2*z2 + m3*z3 = f0(z1, z2) + z3 (m1 = -a0, m2 = -a1 with the plant model)"),
            CField("ctl_inv_b", (g["ctl_inv_b"],), comment="1/b0 (actuator unit per output unit/s^2)")]


def _nlsef_fields(g) -> list:
    """Han's nonlinear state-error feedback (``adrc``), with ``dpow = delta^(1 - alpha)``."""
    fields = [CField(f"nlsef_{nm}", (g[nm],), comment=f"NLSEF {nm}")
              for nm in ("beta1", "beta2", "alpha1", "alpha2", "delta")]
    return fields + [CField("nlsef_dpow1", (g["delta"] ** (1.0 - g["alpha1"]),), comment="delta^(1 - alpha1)"),
                     CField("nlsef_dpow2", (g["delta"] ** (1.0 - g["alpha2"]),), comment="delta^(1 - alpha2)")]


def _smc_entries(ps: ParamSet, g):
    """``(defines, fields, adaptive option)`` of the sliding-mode law (eq. 14-20)."""
    from ..controllers.smc import adaptive_option

    adaptive = adaptive_option(ps)
    defs = [("FSM_ADAPTIVE_BOUNDED", "1" if adaptive == "bounded" else "0",
             "1: D-hat projected onto [0, d_max]; 0: eq. 20 as written")]
    fields = [CField("smc_c", (g["c"],), comment="sliding surface s = c*e + e' (1/s), eq. 14"),
              CField("smc_lambda1", (g["lambda1"],), comment="reaching law lambda1 (1/s), eq. 18"),
              CField("smc_mu1", (g["mu1"],), comment="reaching law mu1, eq. 18"),
              CField("smc_q_over_p", (g["q1"] / g["p1"],), comment="exponent q1/p1 of sig(s), eq. 15"),
              CField("smc_gamma1", (g["gamma1"],), comment="adaptation rate gamma1 of eq. 20"),
              CField("smc_d_max", (g["d_max"],), comment="bound of D-hat (b0*u units)")]
    return defs, fields, adaptive


def _pid_fields(g) -> list:
    """The PID gains (derivative as a discrete first-order filter)."""
    return [CField("pid_kp", (g["kp"],), comment="proportional gain"),
            CField("pid_ki", (g["ki"],), comment="integral gain (1/s)"),
            CField("pid_kaw", (g["kaw"],), comment="anti-windup tracking rate (1/s)"),
            CField("pid_d_pole", (g["d_pole"],), comment="tf/(tf + Ts)"),
            CField("pid_d_gain", (g["d_gain"],), comment="kd/(tf + Ts)")]


def _integrator_fields(g) -> list:
    """The (double) integrator gains."""
    return [CField("int_g", (g["g"],), comment="integrator gain g"),
            CField("int_g2", (g["g2"],), comment="double-integrator gain g2 (0: single)"),
            CField("int_leak", (g["leak"],), comment="leak (1: pure integrator)"),
            CField("int_inv_k", (g["inv_k"],), comment="1/k, plant static gain normalisation")]


def _ilc_entries(ps: ParamSet, g, ilc_trial_len):
    """``(defines, fields, options, trial length)`` of the ILC (eq. 29) of any kind; nothing
    and trial length 0 when the set does not learn."""
    from ..controllers import ilc as _ilc

    if not _ilc.ilc_enabled(ps):
        return [], [], {}, 0
    arch = _ilc.ilc_arch(ps)
    forget = ps.option("ilc_forget", "paper")
    n_trial = int(ilc_trial_len) if ilc_trial_len else int(float(g["ilc_trial_len"]))
    if n_trial <= 0:
        raise ValueError("ILC set without a trial length (ilc_trial_len = 0 means 'the scenario's "
                         "trial'); firmware needs a fixed one: give --ilc-trial-len N")
    taps = [float(g[f"ilc_q_{i}"]) for i in range(int(float(g["ilc_q_halfwidth"])) + 1)]
    options = dict(ilc_arch=arch, ilc_forget=forget)
    defs = [("FSM_ILC_LEAD", str(int(float(g["ilc_lead"]))), "ILC lead l (samples), eq. 29"),
            ("FSM_ILC_ARCH_SERIAL", "1" if arch == "serial" else "0",
             "0: parallel (learned signal at the plant input), 1: serial (added to the reference)"),
            ("FSM_ILC_FORGET", f"FSM_ILC_FORGET_{forget.upper()}", "forgetting phi(j)"),
            ("FSM_ILC_Q_LEN", str(len(taps)), "Q-filter taps q0..qm (1: no filter)")]
    fields = [CField("ilc_p", (g["ilc_p"],), comment="ILC P gain, eq. 29"),
              CField("ilc_gamma_ts", (g["ilc_gamma"] / ps.ts_s,), comment="ILC Gamma/Ts (1/s), eq. 29"),
              CField("ilc_phi", (g["ilc_forget_phi"],), comment="constant forgetting (ilc_forget = const)"),
              CField("ilc_q", tuple(taps), (len(taps),), "[FSM_ILC_Q_LEN]",
                     "zero-phase Q-filter taps q0..qm (q-k = qk), applied circularly")]
    return defs, fields, options, n_trial


def _check_finite(fields) -> None:
    """:class:`NonFiniteGain` for the first value of ``fields`` that is not a finite float32."""
    for f in fields:
        for v in f.values:
            try:
                c_float(v)
            except ValueError:
                raise NonFiniteGain(f"constant {f.name} = {float(v)!r} is not a finite float32") from None


def _ident(prefix: str) -> str:
    """``prefix`` if it is a C identifier of at most 64 characters (docs/formats.md#prefix:
    file names and every identifier are built from it), else ``ValueError``."""
    if not isinstance(prefix, str) or not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]{0,63}", prefix):
        shown = prefix if not isinstance(prefix, str) or len(prefix) <= 40 else prefix[:37] + "..."
        raise ValueError(f"prefix {shown!r} is not a C identifier of at most 64 characters")
    return prefix


def render_gains_header(layout: GainsLayout, *, source_name: str = "<preset>", source_sha256: str = "",
                        units: tuple | None = None, caveats=(), prefix: str = "fsm") -> str:
    """The text of ``<prefix>_gains.h``.

    Parameters
    ----------
    layout : GainsLayout
    source_name : str
        Name of the params file the set came from (for the header comment).
    source_sha256 : str
        Its sha256, also written in the comment (empty: left out).
    units : (output unit, input unit), optional
        Units of reference/measurement and of the command; default: the plant's (params.json
        does not record them).
    caveats : sequence of str
        Design warnings (``fsmtune.controllers.base.caveats``), copied into the comment.
    prefix : str
        Identifier prefix (``fsm`` gives ``FSM_GAINS``, ``fsm_gains_t``, ``FSM_GAINS_H``).
    """
    _ident(prefix)
    P, p = prefix.upper(), prefix
    ts = float(layout.field("ts").values[0])
    out_u, in_u = units or ("the plant's output unit (urad for the paper plant)",
                            "the plant's input unit (V for the paper plant)")
    lines = [f"/* {p}_gains.h -- generated by fsmtune {__version__} (`fsmtune export`); do not edit.",
             f" * Source: {source_name}" + (f", sha256 {source_sha256}" if source_sha256 else ""),
             f" * Controller: {layout.kind}" + "".join(f", {k}={_optstr(v)}" for k, v in layout.options.items()),
             f" * Sample time: {ts:g} s ({1.0 / ts:g} Hz); ILC trial {layout.ilc_trial_len} samples.",
             f" * Units: reference and measurement in {out_u}, command in {in_u}, time in s.",
             " * Primary gains (params.json): "]
    items = [f"{k} = {v:.9g}" for k, v in layout.gains.items()]
    for i in range(0, len(items), 5):
        lines.append(" *   " + ", ".join(items[i:i + 5]))
    for c in caveats:
        lines.append(" * CAVEAT: " + str(c).replace("*/", "* /"))
    lines.append(" * Every value below is a float literal; no NaN or infinity is ever written. */")
    lines += [f"#ifndef {P}_GAINS_H", f"#define {P}_GAINS_H", "", "#include <stdint.h>", ""]
    for nm, val in KIND_IDS.items():
        lines.append(f"#define {P}_KIND_{nm.upper().replace('-', '_')} {val}")
    for nm, val in _FORGET_IDS.items():
        lines.append(f"#define {P}_ILC_FORGET_{nm.upper()} {val}")
    lines += ["", f"#define {P}_KIND {P}_KIND_{layout.kind.upper().replace('-', '_')}",
              f'#define {P}_KIND_NAME "{layout.kind}"']
    for nm, val, com in layout.defines:
        nm = P + nm[3:]
        val = val.replace("FSM_", P + "_")
        lines.append(f"#define {nm} {val} /* {com} */")
    lines += ["", "typedef struct {"]
    for f in layout.fields:
        lines.append(f"{f.declaration().replace('FSM_', P + '_'):<40} /* {f.comment} */")
    lines += [f"}} {p}_gains_t;", "", f"static const {p}_gains_t {P}_GAINS = {{"]
    for i, f in enumerate(layout.fields):
        sep = "," if i + 1 < len(layout.fields) else ""
        lines.append(f"    .{f.name} = {f.initializer()}{sep}")
    lines += ["};", "", f"#endif /* {P}_GAINS_H */", ""]
    return "\n".join(lines)


def _optstr(v) -> str:
    return ("true" if v else "false") if isinstance(v, bool) else str(v)
