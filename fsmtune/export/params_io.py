"""Parameter documents for export: reading with the acceptance checks, and the TOML copy.

``params.json`` stays the source of truth. :func:`params_to_toml` writes the same document as
TOML (hand-written, no dependency) for firmware teams that keep calibration in TOML; it reads
back with :mod:`tomllib` to the same values, except that JSON ``null`` (e.g. ``u_max`` without
an actuator limit) has no TOML form and is left out with a comment saying so.

:func:`export_failures` is the rule by which ``fsmtune export`` refuses a set (exit 3): a
non-finite number among the gains or ``ts_s``/``u_max``, or a document that records a failed
validation — any ``diverged: true`` or non-finite ``rmse`` under ``predicted`` or
``robustness``, or a verdict ``accepted``/``passed``/``success: false`` at the top of
``solver``, ``acceptance`` or ``validation`` or in their ``acceptance``/``validation`` blocks
(``fsmtune tune`` writes ``solver.acceptance.accepted``); the history of rejected candidates a
tuner keeps in lists under ``solver`` is not a verdict on the set.
"""
from __future__ import annotations

import math
import re
from pathlib import Path

__all__ = ["load_params_document", "export_failures", "params_to_toml", "write_toml"]

_BARE = re.compile(r"[A-Za-z0-9_-]+")


def _nonfinite(v) -> bool:
    return isinstance(v, float) and not math.isfinite(v)


def export_failures(doc: dict) -> list:
    """Why a ``params.json`` document must not be exported (empty list: it may be).

    Parameters
    ----------
    doc : dict
        The parsed document (JSON may hold ``NaN``/``Infinity``; Python's reader accepts them).
    """
    out = []
    gains = doc.get("gains")
    # a number that is not finite (or null, which is how a non-finite value is written) is a
    # failed set; a value of another type is bad input, left to load_params (exit 2)
    for k, v in (gains.items() if isinstance(gains, dict) else ()):
        if v is None or _nonfinite(v):
            out.append(f"gain {k!r} is not a finite number ({v!r})")
    for k in ("ts_s", "u_max"):
        if _nonfinite(doc.get(k)):
            out.append(f"{k} is not finite ({doc.get(k)!r})")

    def walk(node, where, verdicts):
        # verdicts: whether accepted/passed/success keys here judge *this* set (not inside a
        # list, where a tuner keeps the history of rejected candidates)
        if isinstance(node, dict):
            for k, v in node.items():
                w = f"{where}.{k}"
                if k == "diverged" and v is True:
                    out.append(f"{where} diverged")
                elif k in ("accepted", "passed", "success") and v is False and verdicts:
                    out.append(f"{w} is false")
                elif k == "rmse" and where.startswith(("predicted", "robustness")) and (
                        v is None or _nonfinite(v)):
                    out.append(f"{w} is not finite")
                else:
                    walk(v, w, verdicts and k in ("acceptance", "validation"))
        elif isinstance(node, list) and where.startswith(("predicted", "robustness")):
            for i, v in enumerate(node):
                walk(v, f"{where}[{i}]", False)

    for sec in ("predicted", "robustness"):
        if sec in doc:
            walk(doc[sec], sec, False)
    for sec in ("solver", "acceptance", "validation"):
        if isinstance(doc.get(sec), dict):
            walk(doc[sec], sec, True)
    return out


def load_params_document(spec):
    """``(ParamSet, document, path or None)`` for ``spec``, a params.json path or a ``paper:…``
    preset.

    The document is the file's content (for a preset, :func:`params_document` of it).
    Raises :class:`~fsmtune.errors.AcceptanceError` (exit 3) when :func:`export_failures` finds
    a reason, :class:`~fsmtune.errors.InputError` (exit 2) for a file that is not a parameter set
    (every value checked by :func:`~fsmtune.controllers.presets.load_params`: types, the limits
    of docs/limits.md, the registry's gain ranges), too large or nested too deeply.

    Parameters
    ----------
    spec : str or Path
        A ``params.json`` path or a preset name (``paper:improved-adrc``, ...).
    """
    from ..controllers.presets import PRESETS, load_params, params_document
    from ..errors import AcceptanceError, InputError
    from ..validate import read_document

    if str(spec) in PRESETS:
        ps = PRESETS[str(spec)]
        return ps, params_document(ps), None
    path = Path(spec)
    doc = read_document(path)
    try:
        bad = export_failures(doc)
    except RecursionError:  # the verdict walk over sections nested near the parser's limit
        raise InputError(path, "invalid parameter file: sections nested too deeply") from None
    if bad:
        raise AcceptanceError(f"{path}: refusing to export: " + "; ".join(bad[:3])
                              + (f" (and {len(bad) - 3} more)" if len(bad) > 3 else ""),
                              payload={"file": str(path), "reasons": bad})
    return load_params(path), doc, path


def _key(k: str) -> str:
    k = str(k)
    return k if _BARE.fullmatch(k) else _string(k)


def _string(s: str) -> str:
    esc = (s.replace("\\", "\\\\").replace('"', '\\"').replace("\n", "\\n").replace("\t", "\\t")
           .replace("\r", "\\r"))
    esc = "".join(c if ord(c) >= 0x20 and ord(c) != 0x7F else f"\\u{ord(c):04x}" for c in esc)
    return f'"{esc}"'


def _value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        r = repr(v)
        return r if any(c in r for c in ".en") else r + ".0"
    if isinstance(v, str):
        return _string(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_value(x) for x in v if x is not None) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{_key(k)} = {_value(x)}" for k, x in v.items() if x is not None) + "}"
    raise TypeError(f"cannot write {type(v).__name__} as TOML")


def _is_table_array(v) -> bool:
    return isinstance(v, (list, tuple)) and len(v) > 0 and all(isinstance(x, dict) for x in v)


def _emit(lines, d: dict, path: tuple):
    # scalars (and inline arrays) first, then sub-tables, as TOML requires
    for k, v in d.items():
        if v is None:
            lines.append(f"# {_key(k)}: null in params.json (no TOML form)")
        elif not isinstance(v, dict) and not _is_table_array(v):
            lines.append(f"{_key(k)} = {_value(v)}")
    for k, v in d.items():
        if isinstance(v, dict):
            p = path + (_key(k),)
            lines += ["", f"[{'.'.join(p)}]"]
            _emit(lines, v, p)
        elif _is_table_array(v):
            p = path + (_key(k),)
            for item in v:
                lines += ["", f"[[{'.'.join(p)}]]"]
                _emit(lines, item, p)


def params_to_toml(doc: dict, source: str | None = None) -> str:
    """The TOML text of the parameter document ``doc`` (``params.json`` content, a dict).

    ``source`` (e.g. ``"params.json, sha256 …"``) is named in the leading comment. ``None``
    values have no TOML form: they are left out (with a comment saying so for a key of a
    table).
    """
    from .. import __version__

    lines = [f"# TOML copy of a fsmtune parameter set, written by fsmtune {__version__}.",
             "# params.json stays the source of truth" + (f" ({source})." if source else ".")]
    _emit(lines, doc, ())
    return "\n".join(lines) + "\n"


def write_toml(path, doc: dict, source: str | None = None) -> Path:
    """Write :func:`params_to_toml` of ``doc`` (with ``source`` in the leading comment)
    atomically to ``path``; returns the path."""
    from .._io import atomic_write_text

    return atomic_write_text(path, params_to_toml(doc, source))
