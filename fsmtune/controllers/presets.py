"""Parameter-set presets and ``params.json`` (schema ``fsmtune.params/1``) reading/writing.

Presets (docs/controllers.md#presets): ``paper:improved-adrc`` and ``paper:improved-adrc-ilc`` —
the paper's gains: TD ``r = 50``, ``h = 0.01``; ESO ``w0 = 10`` with the plant model of the paper
plant (``b0 = b = 2.26e7``, ``a0 = 1.42e7``, ``a1 = 6.03e3``), Euler; SMC ``c = 100``,
``λ1 = 200``, ``μ1 = 300``, ``p1 = 7``, ``q1 = 5``, ``γ1 = 1`` (not given by the paper),
bounded ``D̂`` with ``d_max = 1e5`` (never reached in the paper's scenarios, so identical to
eq. 20 there); ILC ``P = 1``, ``Γ = 0.5``, lead ``delay_frames + 1 = 2``, parallel, ``φ = 1/j³``,
trial length from the scenario. ``Ts = 1 ms``, one frame of delay, no actuator limit (the
paper gives none).

``params.json`` keys (docs/formats.md#parameter-file): ``schema``, ``version``, ``controller``,
``ts_s``, ``delay_frames``, ``u_max`` (``null`` = no limit), ``gains`` (every gain the kind
uses, plus the derived constants such as ``beta01``; derived entries are informative and
recomputed on load), ``options`` (the kind's discrete choices: ``eso_model``, ``eso_disc``,
``eso_form``, ``eso_delay_comp``, ``adaptive``, ``ilc``, ``ilc_arch``, ``ilc_forget``), and
optionally ``predicted``, ``baseline``, ``robustness``, ``solver``.
"""
from __future__ import annotations

import math
from pathlib import Path

from .base import KINDS, NUMPY, ParamSet, get_law
from .registry import OPTIONS, PAPER_GAINS

__all__ = ["PRESETS", "PARAMS_SCHEMA", "OPTION_NAMES", "preset", "load_params", "params_document"]

PARAMS_SCHEMA = "fsmtune.params/1"
#: every option any kind understands; a params.json with another key is rejected.
OPTION_NAMES = tuple(OPTIONS)

_PAPER_GAINS = dict(PAPER_GAINS)
_PAPER_OPTIONS = {"eso_model": "plant", "eso_disc": "euler", "eso_delay_comp": False,
                  "adaptive": "bounded"}

PRESETS = {
    "paper:improved-adrc": ParamSet("improved-adrc", 1e-3, 1, math.inf, _PAPER_GAINS, _PAPER_OPTIONS),
    "paper:improved-adrc-ilc": ParamSet(
        "improved-adrc-ilc", 1e-3, 1, math.inf,
        {**_PAPER_GAINS, "ilc_p": 1.0, "ilc_gamma": 0.5, "ilc_lead": 2.0, "ilc_trial_len": 0.0,
         "ilc_forget_phi": 0.0, "ilc_q_halfwidth": 0.0},
        {**_PAPER_OPTIONS, "ilc": True, "ilc_arch": "parallel", "ilc_forget": "paper"}),
}


def preset(name: str) -> ParamSet:
    """The preset :class:`ParamSet` called ``name`` (a key of :data:`PRESETS`); an unknown
    name is a ``ValueError`` listing the valid ones."""
    try:
        return PRESETS[name]
    except KeyError:
        raise ValueError(f"unknown preset {name!r}; valid: {', '.join(sorted(PRESETS))}") from None


def _primary_names(law, ps) -> tuple:
    from .ilc import ILC_GAINS, ilc_enabled

    names = tuple(law.gain_names)
    if ilc_enabled(ps):
        names += tuple(n for n in ILC_GAINS if n not in names)
    return names


def load_params(spec) -> ParamSet:
    """A :class:`ParamSet` from ``spec``: a preset name (``paper:…``), the path of a
    ``params.json`` (docs/formats.md#reading-a-parameter-file) or a :class:`ParamSet`, returned
    as it is.

    Errors are :class:`~fsmtune.errors.InputError` naming the file: wrong schema, unknown
    controller kind, option or gain (with the valid ones), non-numeric gains, invalid values.
    """
    from .._io import read_json
    from ..errors import InputError

    if isinstance(spec, ParamSet):
        return spec
    if str(spec) in PRESETS:
        return PRESETS[str(spec)]
    path = Path(spec)
    if str(spec).startswith("paper:") and not path.exists():
        raise InputError(path, f"unknown preset; valid: {', '.join(sorted(PRESETS))}")
    d = read_json(path)
    if d.get("schema") != PARAMS_SCHEMA:
        raise InputError(path, f"not a parameter file (schema {d.get('schema')!r}, expected {PARAMS_SCHEMA!r})")
    kind = d.get("controller")
    if kind not in KINDS:
        raise InputError(path, f"unknown controller {kind!r}; valid: {', '.join(sorted(KINDS))}", column="controller")
    gains, options = d.get("gains", {}), d.get("options", {})
    if not isinstance(gains, dict):
        raise InputError(path, "'gains' must be an object", column="gains")
    if not isinstance(options, dict):
        raise InputError(path, "'options' must be an object", column="options")
    bad = sorted(set(options) - set(OPTION_NAMES))
    if bad:
        raise InputError(path, f"unknown option {bad[0]!r}; valid: {', '.join(OPTION_NAMES)}", column="options")
    for k, v in gains.items():
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise InputError(path, f"gain {k!r} must be a finite number, got {v!r}", column="gains")
    u_max = d.get("u_max")
    if u_max is not None and (isinstance(u_max, bool) or not isinstance(u_max, (int, float))):
        raise InputError(path, f"u_max must be a number or null, got {u_max!r}", column="u_max")
    try:
        base = ParamSet(kind, float(d.get("ts_s", 1e-3)), d.get("delay_frames", 1),
                        math.inf if u_max is None else float(u_max), {}, options)
        law = get_law(kind)
        primary = _primary_names(law, base)
        derived = set(law.derive(NUMPY, base, {k: v for k, v in gains.items() if k in primary})) - set(primary)
        unknown = sorted(set(gains) - set(primary) - derived)
        if unknown:
            raise InputError(path, f"unknown gain {unknown[0]!r} for {kind}; valid: {', '.join(primary)}",
                             column="gains")
        ps = ParamSet(kind, base.ts_s, base.delay_frames, base.u_max,
                      {k: v for k, v in gains.items() if k in primary}, options)
        g = law.derive(NUMPY, ps, ps.gains)
    except InputError:
        raise
    except (TypeError, ValueError, ZeroDivisionError) as exc:
        raise InputError(path, f"invalid parameter set: {exc}") from None
    if not all(math.isfinite(float(v)) for v in g.values() if isinstance(v, (int, float))):
        raise InputError(path, "gains give non-finite derived constants")
    return ps


def params_document(ps: ParamSet, **sections) -> dict:
    """The ``params.json`` dict of the parameter set ``ps`` (schema ``fsmtune.params/1``).

    ``gains`` holds every primary gain (defaults filled in) followed by the derived constants
    (``beta01``, ..., computed with numpy); ``options`` the effective options of the kind.
    ``sections``: any of ``predicted``, ``baseline``, ``robustness``, ``solver`` (passed
    through; ``None`` values are left out; another name is a ``TypeError``). Write it with
    :func:`fsmtune._io.write_json`.
    """
    from .._io import header

    allowed = ("predicted", "baseline", "robustness", "solver")
    bad = [k for k in sections if k not in allowed]
    if bad:
        raise TypeError(f"params_document() got unknown section {bad[0]!r}; valid: {', '.join(allowed)}")
    law = ps.law
    options = {**getattr(law, "default_options", {}), **dict(ps.options)}
    eff = ps.with_options(**options)
    g = law.derive(NUMPY, eff, ps.gains)
    primary = _primary_names(law, eff)
    gains = {k: float(g[k]) for k in primary if k in g}
    gains.update({k: float(v) for k, v in g.items() if k not in gains})
    doc = {**header(PARAMS_SCHEMA), "controller": ps.controller, "ts_s": ps.ts_s,
           "delay_frames": ps.delay_frames, "u_max": ps.u_max if math.isfinite(ps.u_max) else None,
           "gains": gains, "options": options}
    doc.update({k: v for k, v in sections.items() if v is not None})
    return doc
