"""The one validation layer for documents and options (docs/limits.md).

Every value that comes from a file or the command line passes through one of these checks
before it reaches a computation, so a bad value is an :class:`~fsmtune.errors.InputError`
that names the file (or the option), the key and the allowed range, and no computation starts
on a value that would hang it or allocate without bound. The stated limits are
:data:`LIMITS`; docs/limits.md lists them for users, with the reason for each.

Besides the primitives (:func:`number`, :func:`integer`, :func:`text`, :func:`mapping`,
:func:`sequence`, :func:`one_of`) this module holds the checks that span several values or
documents: :func:`read_document` (a JSON file within :data:`LIMITS` ``file_bytes``, nesting
depth an ``InputError``), :func:`check_samples` (the simulated-sample budget),
:func:`check_sine` and :func:`check_scenario_dict` (scenario files), :func:`check_gain`
(a controller gain against its registry range).
"""
from __future__ import annotations

import math
import numbers
from contextlib import contextmanager

from .errors import InputError

__all__ = ["LIMITS", "number", "integer", "text", "mapping", "sequence", "one_of", "limit",
           "LimitError", "value_errors", "read_document", "check_samples", "check_sine",
           "check_scenario_dict", "check_gain", "SCENARIO_KEYS"]

#: Stated limits of inputs: name -> (low, high), both inclusive. Chosen so that the largest
#: admissible input still runs in minutes on one core and allocates well under 1 GB.
LIMITS = {
    "duration_s": (1e-3, 3600.0),
    "ts_s": (1e-6, 1.0),
    "delay_frames": (0, 100),
    "substeps": (1, 1000),
    "ilc_trial_len": (0, 20000),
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
    "sines": (0, 64),
    "phase_rad": (-1e6, 1e6),
    "coefficient": (-1e12, 1e12),
    "name_chars": (1, 128),
    "bouc_wen_n": (1.0, 10.0),
    "hysteresis_param": (-1e12, 1e12),
    "loops": (1, 10000),
    "scenarios": (1, 1000),
}


def limit(name: str) -> tuple:
    """``(low, high)`` of the stated limit ``name`` (a key of :data:`LIMITS`)."""
    return LIMITS[name]


class LimitError(InputError, ValueError):
    """An :class:`~fsmtune.errors.InputError` that is also a ``ValueError``: what the
    constructors of in-memory objects (scenarios, hysteresis models) raise for a value outside
    its stated limit, so a library caller may catch either (see :func:`value_errors`)."""


@contextmanager
def value_errors():
    """Context in which every :class:`~fsmtune.errors.InputError` is re-raised as a
    :class:`LimitError` (same path, message, row and column)."""
    try:
        yield
    except LimitError:
        raise
    except InputError as exc:
        raise LimitError(exc.path, exc.message, exc.row, exc.column) from None


def _where(key) -> str:
    return f"{key}: " if key else ""


def _float(value) -> float:
    try:
        return float(value)
    except OverflowError:  # an integer beyond the float range (JSON allows any digits)
        return math.inf if value > 0 else -math.inf


def number(value, *, path=None, key=None, lo=None, hi=None, lo_open=False, hi_open=False,
           row=None) -> float:
    """``value`` as a finite ``float`` in ``[lo, hi]`` (open ends where asked), or an
    :class:`InputError` naming ``path``, ``key`` and the range.

    Booleans and strings are not numbers here (JSON ``true`` is not 1).

    Parameters
    ----------
    value : object
        The value read (anything: it is checked).
    path : str or Path, optional
        The file (or ``None`` for an option) named in the error.
    key : str, optional
        The key (dotted for nested ones) named in the error.
    lo, hi : float, optional
        Bounds; ``None`` for no bound.
    lo_open, hi_open : bool
        Whether ``lo`` / ``hi`` themselves are excluded.
    row : int, optional
        Line of the file named in the error.
    """
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise InputError(path, f"{_where(key)}expected a number, got {_describe(value)}", row=row)
    v = _float(value)
    if not math.isfinite(v):
        raise InputError(path, f"{_where(key)}must be finite, got {v!r}{_range_text(lo, hi, lo_open, hi_open)}",
                         row=row)
    bad_lo = lo is not None and (v <= lo if lo_open else v < lo)
    bad_hi = hi is not None and (v >= hi if hi_open else v > hi)
    if bad_lo or bad_hi:
        raise InputError(path, f"{_where(key)}{v:g} out of range{_range_text(lo, hi, lo_open, hi_open)}", row=row)
    return v


def integer(value, *, path=None, key=None, lo=None, hi=None, row=None) -> int:
    """``value`` as an ``int`` in ``[lo, hi]``; a float is accepted only when it is whole.

    Parameters
    ----------
    value : object
        The value read.
    path : str or Path, optional
        The file named in the error.
    key : str, optional
        The key named in the error.
    lo, hi : int, optional
        Inclusive bounds; ``None`` for no bound.
    row : int, optional
        Line of the file named in the error.
    """
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise InputError(path, f"{_where(key)}expected an integer, got {_describe(value)}", row=row)
    if isinstance(value, numbers.Integral):
        v = int(value)
    else:
        f = _float(value)
        if not math.isfinite(f) or f != int(f):
            raise InputError(path, f"{_where(key)}expected an integer, got {f!r}"
                             f"{_range_text(lo, hi, False, False)}", row=row)
        v = int(f)
    if (lo is not None and v < lo) or (hi is not None and v > hi):
        shown = f"{v}" if abs(v) < 10 ** 15 else f"{_float(v):g}"
        raise InputError(path, f"{_where(key)}{shown} out of range{_range_text(lo, hi, False, False)}", row=row)
    return v


def text(value, *, path=None, key=None, max_len=256) -> str:
    """``value`` as a ``str`` of at most ``max_len`` characters.

    Parameters
    ----------
    value : object
        The value read.
    path : str or Path, optional
        The file named in the error.
    key : str, optional
        The key named in the error.
    max_len : int
        Longest admissible string.
    """
    if not isinstance(value, str):
        raise InputError(path, f"{_where(key)}expected a string, got {_describe(value)}")
    if len(value) > max_len:
        raise InputError(path, f"{_where(key)}longer than {max_len} characters")
    return value


def mapping(value, *, path=None, key=None, allowed=None) -> dict:
    """``value`` if it is a JSON object / TOML table (a ``dict``), with only ``allowed`` keys
    when given.

    Parameters
    ----------
    value : object
        The value read.
    path : str or Path, optional
        The file named in the error.
    key : str, optional
        The key named in the error.
    allowed : collection of str, optional
        The keys the object may have (another one is an error listing them).
    """
    if not isinstance(value, dict):
        raise InputError(path, f"{_where(key)}expected an object, got {_describe(value)}")
    if allowed is not None:
        extra = sorted(str(k) for k in value if k not in allowed)
        if extra:
            raise InputError(path, f"{_where(key)}unknown key(s) {extra[:5]}; valid: {', '.join(sorted(allowed))}")
    return value


def sequence(value, *, path=None, key=None, max_len=None) -> list:
    """``value`` if it is a list (or tuple) of at most ``max_len`` items.

    Parameters
    ----------
    value : object
        The value read.
    path : str or Path, optional
        The file named in the error.
    key : str, optional
        The key named in the error.
    max_len : int, optional
        Most items admitted (``None``: any number).
    """
    if not isinstance(value, (list, tuple)):
        raise InputError(path, f"{_where(key)}expected a list, got {_describe(value)}")
    if max_len is not None and len(value) > max_len:
        raise InputError(path, f"{_where(key)}more than {max_len} items (allowed: [0, {max_len}])")
    return list(value)


def one_of(value, choices, *, path=None, key=None):
    """``value`` if it is one of ``choices`` (compared as given).

    Parameters
    ----------
    value : object
        The value read.
    choices : sequence
        The admissible values.
    path : str or Path, optional
        The file named in the error.
    key : str, optional
        The key named in the error.
    """
    if isinstance(value, (list, dict)) or value not in choices:
        raise InputError(path, f"{_where(key)}{_describe(value)} is not one of {', '.join(map(str, choices))}")
    return value


# ---------------------------------------------------------------------------------------------
# documents
# ---------------------------------------------------------------------------------------------

def read_document(path) -> dict:
    """The JSON object in the file ``path`` (:func:`fsmtune._io.read_json`), refusing a file
    larger than :data:`LIMITS` ``file_bytes`` before reading it and turning what the JSON
    parser itself cannot handle — nesting deeper than the interpreter's recursion limit, an
    integer literal of thousands of digits — into an :class:`InputError` naming the file.

    Parameters
    ----------
    path : str or Path
        The file.
    """
    import os

    from ._io import read_json

    try:
        size = os.stat(path).st_size
    except OSError:
        size = 0  # read_json reports a missing or unreadable file
    if size > LIMITS["file_bytes"][1]:
        raise InputError(path, f"file of {size} bytes is larger than the limit of "
                               f"{LIMITS['file_bytes'][1]} bytes (docs/limits.md)")
    try:
        doc = read_json(path)
    except InputError:
        raise
    except RecursionError:
        raise InputError(path, "invalid JSON: nested too deeply") from None
    except ValueError as exc:  # e.g. an integer literal beyond the interpreter's digit limit
        raise InputError(path, f"invalid JSON: {exc}") from None
    for key in ("schema", "version"):  # every fsmtune document's header keys are text
        if key in doc:
            text(doc[key], path=path, key=key, max_len=64)
    return doc


def check_samples(n_samples, *, path=None, key=None, what="simulated samples") -> int:
    """``n_samples`` if it is at most :data:`LIMITS` ``samples`` (the largest number of
    simulated steps — samples times sub-steps — a run may take), else an :class:`InputError`.

    Parameters
    ----------
    n_samples : int or float
        The number of steps the input asks for (a float such as ``duration/ts`` is rounded
        up; infinity is refused).
    path : str or Path, optional
        The file named in the error.
    key : str, optional
        The key (or keys) that set the number, named in the error.
    what : str
        What is counted, for the message.
    """
    lo, hi = LIMITS["samples"]
    n = _float(n_samples)
    if not (n <= hi):
        shown = f"{n:.4g}" if math.isfinite(n) else repr(n)
        raise InputError(path, f"{_where(key)}{shown} {what} exceed the limit of {hi:g} "
                               f"(allowed: [{lo:g}, {hi:g}], docs/limits.md)")
    return int(math.ceil(n))


def check_sine(value, *, path=None, key=None) -> dict:
    """``{amplitude, freq_hz, phase_rad}`` of one sine of a scenario (a dict or an object with
    ``to_dict()``), each a finite number within :data:`LIMITS` (``amplitude``, ``freq_hz``,
    ``phase_rad``; ``phase_rad`` optional, default 0); another key is an error.

    Parameters
    ----------
    value : dict or Sine
        The sine.
    path : str or Path, optional
        The file named in the error.
    key : str, optional
        Where the sine is (e.g. ``beam[0]``), named in the error.
    """
    if hasattr(value, "to_dict") and not isinstance(value, dict):
        value = value.to_dict()
    d = mapping(value, path=path, key=key)
    pre = f"{key}." if key else ""
    extra = sorted(map(str, set(d) - {"amplitude", "freq_hz", "phase_rad"}))
    if extra:
        raise InputError(path, f"{_where(key)}unknown sine key(s) {extra}; valid: amplitude, "
                               "freq_hz, phase_rad")
    for k in ("amplitude", "freq_hz"):
        if k not in d:
            raise InputError(path, f"{pre}{k}: missing")
    return {"amplitude": number(d["amplitude"], path=path, key=f"{pre}amplitude",
                                lo=LIMITS["amplitude"][0], hi=LIMITS["amplitude"][1]),
            "freq_hz": number(d["freq_hz"], path=path, key=f"{pre}freq_hz",
                              lo=LIMITS["freq_hz"][0], hi=LIMITS["freq_hz"][1]),
            "phase_rad": number(d.get("phase_rad", 0.0), path=path, key=f"{pre}phase_rad",
                                lo=LIMITS["phase_rad"][0], hi=LIMITS["phase_rad"][1])}


#: the keys of a scenario (docs/formats.md#scenario-files) and how each is checked:
#: (kind, limit name or bounds); kinds: name, topology, sines, number, integer
SCENARIO_KEYS = {
    "name": ("name", None),
    "topology": ("topology", None),
    "reference": ("sines", None),
    "reference_offset": ("number", "amplitude"),
    "beam": ("sines", None),
    "disturbance": ("sines", None),
    "disturbance_x1": ("number", "coefficient"),
    "disturbance_x2": ("number", "coefficient"),
    "disturbance_noise": ("number", "noise_rms"),
    "disturbance_noise_hold_s": ("number", "hold_s"),
    "duration_s": ("number", "duration_s"),
    "ts_s": ("number", "ts_s"),
    "delay_frames": ("integer", "delay_frames"),
    "noise_rms": ("number", "noise_rms"),
    "metric_start_s": ("number", (0.0, LIMITS["duration_s"][1])),
    "ilc_trial_len": ("integer", "ilc_trial_len"),
    "seed": ("integer", "seed"),
    "substeps": ("integer", (0, LIMITS["substeps"][1])),
}


def check_scenario_dict(d, *, path=None, where=None) -> dict:
    """The keys of one scenario ``d`` checked and converted (floats, ints, sine dicts), or an
    :class:`InputError` naming ``path``, the scenario (``where``), the key and its range.

    Checks every key of :data:`SCENARIO_KEYS` present in ``d`` (an unknown key is an error;
    ``name`` is required) and the relations between them: ``duration_s >= ts_s``,
    ``0 <= metric_start_s < duration_s``, ``duration_s/ts_s`` samples at most :data:`LIMITS`
    ``samples``, and with disturbance noise ``duration_s/disturbance_noise_hold_s`` held values
    at most as many. Keys left out are not filled in (the caller's defaults apply) but the
    relations are checked with the defaults of :class:`fsmtune.sim.scenarios.Scenario`
    (4 s, 1 ms, 1 ms hold). The bound on samples times sub-steps, whose automatic sub-step
    count is the scenario's own rule, is checked by the scenario itself.

    Parameters
    ----------
    d : mapping
        The scenario's keys (a TOML table or JSON object).
    path : str or Path, optional
        The file named in the error.
    where : str, optional
        The scenario (e.g. ``scenario 2 ('ccd-30hz')``), put before the key in the message.
    """
    d = mapping(d, path=path, key=where)
    pre = f"{where}: " if where else ""
    extra = sorted(map(str, set(d) - set(SCENARIO_KEYS)))
    if extra:
        raise InputError(path, f"{pre}unknown scenario key(s) {extra}; valid: "
                               f"{', '.join(sorted(SCENARIO_KEYS))}")
    if "name" not in d:
        raise InputError(path, f"{pre}scenario without 'name'")
    out = {}
    for k, (kind, lim) in SCENARIO_KEYS.items():
        if k not in d:
            continue
        v, key = d[k], f"{pre}{k}"
        lo, hi = LIMITS[lim] if isinstance(lim, str) else (lim or (None, None))
        if kind == "name":
            out[k] = text(v, path=path, key=key, max_len=LIMITS["name_chars"][1])
            if not out[k].strip():
                raise InputError(path, f"{key}: must not be empty")
        elif kind == "topology":
            out[k] = one_of(v, ("tracking", "ccd"), path=path, key=key)
        elif kind == "sines":
            items = sequence(v, path=path, key=key, max_len=LIMITS["sines"][1])
            out[k] = tuple(check_sine(s, path=path, key=f"{key}[{i}]") for i, s in enumerate(items))
        elif kind == "integer":
            out[k] = integer(v, path=path, key=key, lo=lo, hi=hi)
        else:
            out[k] = number(v, path=path, key=key, lo=lo, hi=hi)
    dur, ts = out.get("duration_s", 4.0), out.get("ts_s", 1e-3)
    if dur < ts:
        raise InputError(path, f"{pre}duration_s: {dur:g} shorter than one period ts_s = {ts:g}")
    if "metric_start_s" in out:
        number(out["metric_start_s"], path=path, key=f"{pre}metric_start_s", lo=0.0, hi=dur,
               hi_open=True)
    check_samples(dur / ts, path=path, key=f"{pre}duration_s/ts_s", what="samples")
    if out.get("disturbance_noise", 0.0) > 0:
        check_samples(dur / out.get("disturbance_noise_hold_s", 1e-3), path=path,
                      key=f"{pre}duration_s/disturbance_noise_hold_s", what="held noise values")
    return out


def check_gain(spec, value, *, path=None, key=None) -> float:
    """``value`` of the controller gain declared by ``spec`` (a
    :class:`~fsmtune.controllers.registry.GainSpec`: range, open ends, integer, non-zero) as a
    ``float``, or an :class:`InputError` naming ``path``, ``key`` and the range.

    Parameters
    ----------
    spec : GainSpec
        The gain's declaration.
    value : object
        The value read.
    path : str or Path, optional
        The file named in the error.
    key : str, optional
        The key named in the error (default ``gains.<name>``).
    """
    key = key or f"gains.{spec.name}"
    lo = None if spec.lo == -math.inf else spec.lo
    hi = None if spec.hi == math.inf else spec.hi
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise InputError(path, f"{_where(key)}expected a number, got {_describe(value)} "
                               f"(allowed: {spec.describe()})")
    v = _float(value)
    ok = (math.isfinite(v) and (lo is None or (v > lo if spec.open_lo else v >= lo))
          and (hi is None or (v < hi if spec.open_hi else v <= hi))
          and not (spec.nonzero and v == 0.0) and not (spec.integer and v != int(v)))
    if not ok:
        raise InputError(path, f"{_where(key)}{v:g} out of range (allowed: {spec.describe()})")
    return v


def _bound(x) -> str:
    """A bound as written: integer limits in full (``4294967295``, not ``4.29497e+09``)."""
    if isinstance(x, numbers.Integral):
        return str(int(x))
    return f"{x:g}"


def _range_text(lo, hi, lo_open, hi_open) -> str:
    if lo is None and hi is None:
        return ""
    if hi is None:
        return f" (allowed: {'>' if lo_open else '>='} {_bound(lo)})"
    if lo is None:
        return f" (allowed: {'<' if hi_open else '<='} {_bound(hi)})"
    return f" (allowed: {'(' if lo_open else '['}{_bound(lo)}, {_bound(hi)}{')' if hi_open else ']'})"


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
