"""The one validation layer for documents and options (docs/formats.md#limits).

Every value that comes from a file or the command line passes through one of these checks
before it reaches a computation, so a bad value is an :class:`~fsmtune.errors.InputError`
that names the file (or the option), the key and the allowed range, and no computation starts
on a value that would hang it or allocate without bound. The stated limits are
:data:`LIMITS`; docs/formats.md lists them for users.
"""
from __future__ import annotations

import math
import numbers

from .errors import InputError

__all__ = ["LIMITS", "number", "integer", "text", "mapping", "sequence", "one_of", "limit"]

#: Stated limits of inputs: name -> (low, high), both inclusive. Chosen so that the largest
#: admissible input still runs in minutes on one core and allocates well under 1 GB.
LIMITS = {
    "duration_s": (1e-3, 3600.0),
    "ts_s": (1e-6, 1.0),
    "delay_frames": (0, 100),
    "substeps": (1, 1000),
    "ilc_trial_len": (0, 2000),
    "operators": (1, 1000),
    "file_bytes": (0, 200 * 1024 * 1024),
    "samples": (1, 20_000_000),
    "delay_s": (0.0, 1.0),
    "wn_rad_s": (1e-3, 1e7),
    "freq_hz": (0.0, 1e6),
    "noise_rms": (0.0, 1e12),
    "amplitude": (-1e12, 1e12),
    "hold_s": (1e-6, 3600.0),
    "seed": (0, 2 ** 32 - 1),
    "modes": (1, 20),
    "workers": (1, 256),
    "prefix_chars": (1, 64),
}


def limit(name: str) -> tuple:
    """``(low, high)`` of the stated limit ``name`` (a key of :data:`LIMITS`)."""
    return LIMITS[name]


def _where(key) -> str:
    return f"{key}: " if key else ""


def number(value, *, path=None, key=None, lo=None, hi=None, lo_open=False, hi_open=False,
           row=None) -> float:
    """``value`` as a finite ``float`` in ``[lo, hi]`` (open ends where asked), or an
    :class:`InputError` naming ``path``, ``key`` and the range.

    Booleans and strings are not numbers here (JSON ``true`` is not 1). ``lo``/``hi`` may be
    ``None`` for no bound.
    """
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise InputError(path, f"{_where(key)}expected a number, got {_describe(value)}", row=row)
    v = float(value)
    if not math.isfinite(v):
        raise InputError(path, f"{_where(key)}must be finite, got {v!r}{_range_text(lo, hi, lo_open, hi_open)}",
                         row=row)
    bad_lo = lo is not None and (v <= lo if lo_open else v < lo)
    bad_hi = hi is not None and (v >= hi if hi_open else v > hi)
    if bad_lo or bad_hi:
        raise InputError(path, f"{_where(key)}{v:g} out of range{_range_text(lo, hi, lo_open, hi_open)}", row=row)
    return v


def integer(value, *, path=None, key=None, lo=None, hi=None, row=None) -> int:
    """``value`` as an ``int`` in ``[lo, hi]``; a float is accepted only when it is whole."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise InputError(path, f"{_where(key)}expected an integer, got {_describe(value)}", row=row)
    if isinstance(value, numbers.Integral):
        v = int(value)
    else:
        f = float(value)
        if not math.isfinite(f) or f != int(f):
            raise InputError(path, f"{_where(key)}expected an integer, got {f!r}", row=row)
        v = int(f)
    if (lo is not None and v < lo) or (hi is not None and v > hi):
        raise InputError(path, f"{_where(key)}{v} out of range{_range_text(lo, hi, False, False)}", row=row)
    return v


def text(value, *, path=None, key=None, max_len=256) -> str:
    """``value`` as a ``str`` of at most ``max_len`` characters."""
    if not isinstance(value, str):
        raise InputError(path, f"{_where(key)}expected a string, got {_describe(value)}")
    if len(value) > max_len:
        raise InputError(path, f"{_where(key)}longer than {max_len} characters")
    return value


def mapping(value, *, path=None, key=None) -> dict:
    """``value`` if it is a JSON object / TOML table (a ``dict``)."""
    if not isinstance(value, dict):
        raise InputError(path, f"{_where(key)}expected an object, got {_describe(value)}")
    return value


def sequence(value, *, path=None, key=None, max_len=None) -> list:
    """``value`` if it is a list (or tuple) of at most ``max_len`` items."""
    if not isinstance(value, (list, tuple)):
        raise InputError(path, f"{_where(key)}expected a list, got {_describe(value)}")
    if max_len is not None and len(value) > max_len:
        raise InputError(path, f"{_where(key)}more than {max_len} items")
    return list(value)


def one_of(value, choices, *, path=None, key=None):
    """``value`` if it is one of ``choices`` (compared as given)."""
    if isinstance(value, (list, dict)) or value not in choices:
        raise InputError(path, f"{_where(key)}{_describe(value)} is not one of {', '.join(map(str, choices))}")
    return value


def _range_text(lo, hi, lo_open, hi_open) -> str:
    if lo is None and hi is None:
        return ""
    if hi is None:
        return f" (allowed: {'>' if lo_open else '>='} {lo:g})"
    if lo is None:
        return f" (allowed: {'<' if hi_open else '<='} {hi:g})"
    return f" (allowed: {'(' if lo_open else '['}{lo:g}, {hi:g}{')' if hi_open else ']'})"


def _describe(value) -> str:
    if isinstance(value, bool):
        return f"boolean {str(value).lower()}"
    if isinstance(value, str):
        return f"string {value[:40]!r}"
    if isinstance(value, dict):
        return "an object"
    if isinstance(value, (list, tuple)):
        return "a list"
    if value is None:
        return "null"
    return repr(value)[:40]
