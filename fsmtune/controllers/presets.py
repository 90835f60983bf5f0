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
from .registry import GAINS, OPTIONS, PAPER_GAINS, check_options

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
         "ilc_forget_phi": 0.0, "ilc_q_halfwidth": 0.0, "ilc_q_cutoff_hz": 0.0},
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

    Errors are :class:`~fsmtune.errors.InputError` naming the file and the key, raised before
    anything is computed with the set: wrong schema, unknown controller kind, option or gain
    (with the valid ones), a value of the wrong type (a string or boolean for a number, a list
    for the kind), ``ts_s``/``delay_frames``/``u_max`` outside docs/limits.md, a gain outside
    its registry range (``ilc_trial_len`` among them), a file too large or nested too deeply.
    """
    from .. import validate as v
    from ..errors import InputError

    if isinstance(spec, ParamSet):
        return spec
    if str(spec) in PRESETS:
        return PRESETS[str(spec)]
    path = Path(spec)
    if str(spec).startswith("paper:") and not path.exists():
        raise InputError(path, f"unknown preset; valid: {', '.join(sorted(PRESETS))}")
    d = v.read_document(path)
    if d.get("schema") != PARAMS_SCHEMA:
        raise InputError(path, f"not a parameter file (schema {str(d.get('schema'))[:60]!r}, "
                               f"expected {PARAMS_SCHEMA!r})")
    kind = v.text(d.get("controller"), path=path, key="controller", max_len=64)
    if kind not in KINDS:
        raise InputError(path, f"controller: unknown controller {kind!r}; valid: "
                               f"{', '.join(sorted(KINDS))}")
    ts_s = v.number(d.get("ts_s", 1e-3), path=path, key="ts_s", lo=v.LIMITS["ts_s"][0],
                    hi=v.LIMITS["ts_s"][1])
    delay = v.integer(d.get("delay_frames", 1), path=path, key="delay_frames",
                      lo=v.LIMITS["delay_frames"][0], hi=v.LIMITS["delay_frames"][1])
    u_max = d.get("u_max")
    if u_max is not None:  # null: no actuator limit
        u_max = v.number(u_max, path=path, key="u_max (a number or null)", lo=0.0, lo_open=True)
    gains = v.mapping(d.get("gains", {}), path=path, key="gains")
    options = v.mapping(d.get("options", {}), path=path, key="options")
    bad = sorted(set(options) - set(OPTION_NAMES))
    if bad:
        raise InputError(path, f"options: unknown option {bad[0]!r}; valid: {', '.join(OPTION_NAMES)}")
    why = check_options(kind, options)
    if why:
        raise InputError(path, f"options: {why}")
    base = ParamSet(kind, ts_s, delay, math.inf if u_max is None else u_max, {}, options)
    law = get_law(kind)
    primary = _primary_names(law, base)
    own = {}
    for k, val in gains.items():
        if k in primary:
            own[k] = v.check_gain(GAINS[k], val, path=path, key=f"gains.{k}")
        else:  # a derived entry (informative, recomputed on load) must still be a number
            v.number(val, path=path, key=f"gains.{k}")
    try:
        derived = set(law.derive(NUMPY, base, own)) - set(primary)
        unknown = sorted(set(gains) - set(primary) - derived)
        if unknown:
            raise InputError(path, f"gains: unknown gain {unknown[0]!r} for {kind}; valid: "
                                   f"{', '.join(primary)}")
        ps = ParamSet(kind, base.ts_s, base.delay_frames, base.u_max, own, options)
        g = law.derive(NUMPY, ps, ps.gains)
    except InputError:
        raise
    except (TypeError, ValueError, ZeroDivisionError, OverflowError) as exc:
        raise InputError(path, f"invalid parameter set: {exc}") from None
    if not all(math.isfinite(float(x)) for x in g.values() if isinstance(x, (int, float))):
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
