"""Time-series logs: ``time_s, input, output`` (docs/formats.md#time-series-csv).

:func:`read_timeseries` reads the CSV form, its layout inferred by
:func:`~fsmtune.data._csv.read_table` (comments, preamble, separator, decimal mark, encoding,
unit row, index column). Columns are a base name and an optional unit (``time (ms)``,
``time_ms``, ``output [um]``, ``Vin``): time ``time_s``/``t``/``time``/``timestamp`` in s, ms,
us or ns (a timestamp column may also hold ISO date-times); input ``input``/``u``/``voltage``/
``Vin``/``command``; output ``output``/``y``/``position``/``Vout``/``response``. Sampling may be
uniform or not. :func:`read_columns` reads headerless numeric files such as the ``.dat`` logs
of the piezo data set in ``tests/data/piezo_p885_aye2018``, where the column numbers and the
sample time are given by the caller.

Every problem is an :class:`~fsmtune.errors.InputError` naming the file and, where it applies,
the 1-based line in the file and the column — the same discipline as FRF logs.
"""
from __future__ import annotations

import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .._io import source_info
from ..errors import InputError
from ..validate import LIMITS, integer
from ._csv import Table, _base_key, name_unit_candidates, read_table, unit_key

__all__ = ["TimeSeries", "read_timeseries", "read_columns", "timeseries_from_table",
           "TIME_ALIASES", "INPUT_ALIASES", "OUTPUT_ALIASES", "MIN_SAMPLES"]

#: base names of each column, in order of preference when several match (case, spaces, ``_``
#: and ``-`` ignored; a unit may follow, see :func:`~fsmtune.data._csv.name_unit_candidates`)
TIME_ALIASES = ("time_s", "t", "time", "timestamp", "zeit")
INPUT_ALIASES = ("input", "u", "voltage", "vin", "u_in", "command", "cmd", "drive",
                 "excitation", "stimulus")
OUTPUT_ALIASES = ("output", "y", "position", "vout", "y_out", "response", "displacement",
                  "sensor", "measured", "measurement")
#: fewest samples a log may have (a loop needs a few dozen points per cycle to be measured).
MIN_SAMPLES = 16
#: relative spread of the sampling intervals below which a log counts as uniformly sampled.
UNIFORM_RTOL = 1e-6
#: time unit key -> seconds per unit
_TIME_UNITS = {"": 1.0, "s": 1.0, "sec": 1.0, "secs": 1.0, "second": 1.0, "seconds": 1.0,
               "ms": 1e-3, "msec": 1e-3, "millisecond": 1e-3, "milliseconds": 1e-3,
               "us": 1e-6, "usec": 1e-6, "microsecond": 1e-6, "microseconds": 1e-6,
               "ns": 1e-9, "nsec": 1e-9, "nanosecond": 1e-9, "nanoseconds": 1e-9}
_TIME_NAMES = {1e-3: "ms", 1e-6: "us", 1e-9: "ns"}


def _bases(aliases) -> dict:
    """``{base key: preference}`` of ``aliases`` (``time_s`` is ``time`` in seconds)."""
    out = {}
    for k, a in enumerate(aliases):
        out.setdefault("time" if a == "time_s" else _base_key(a), k)
    return out


_BASES = tuple(_bases(a) for a in (TIME_ALIASES, INPUT_ALIASES, OUTPUT_ALIASES))


@dataclass(frozen=True)
class TimeSeries:
    """A sampled input/output log.

    Attributes
    ----------
    time_s : numpy.ndarray
        Sample instants in seconds, strictly increasing.
    input : numpy.ndarray
        Actuator command (``input_unit``, e.g. V).
    output : numpy.ndarray
        Measured response (``output_unit``, e.g. µm or µrad).
    source : dict or None
        ``{"file", "sha256"}`` of the file read (None for series built in memory).
    input_unit, output_unit : str
        Units read from the header (``""`` when the header names none).
    columns : tuple of str
        The header names used for time, input and output (for the summary).
    inferred : tuple of str
        What the reader inferred about the file, one phrase each (``"separator tab"``,
        ``"time in ms"``, ``"skipped 2 preamble lines"`` ...); empty for a canonical file.
    """

    time_s: np.ndarray
    input: np.ndarray
    output: np.ndarray
    source: dict | None = None
    input_unit: str = ""
    output_unit: str = ""
    columns: tuple = field(default=("time_s", "input", "output"))
    inferred: tuple = ()

    def __post_init__(self):
        for name in ("time_s", "input", "output"):
            a = np.asarray(getattr(self, name), dtype=float)
            a.setflags(write=False)
            object.__setattr__(self, name, a)
        n = len(self.time_s)
        if len(self.input) != n or len(self.output) != n:
            raise ValueError("time_s, input and output must have the same length")
        if n >= 2 and not np.all(np.diff(self.time_s) > 0):
            raise ValueError("time_s must be strictly increasing")

    @property
    def n(self) -> int:
        """Number of samples."""
        return len(self.time_s)

    @property
    def dt_s(self) -> float:
        """Median sampling interval in seconds."""
        return float(np.median(np.diff(self.time_s)))

    @property
    def uniform(self) -> bool:
        """True when all sampling intervals equal the median to ``UNIFORM_RTOL`` (relative)."""
        d = np.diff(self.time_s)
        return bool(np.all(np.abs(d - np.median(d)) <= UNIFORM_RTOL * np.median(d) + 1e-15))

    @property
    def duration_s(self) -> float:
        return float(self.time_s[-1] - self.time_s[0])

    def slice(self, start: int = 0, stop: int | None = None) -> "TimeSeries":
        """Samples ``start:stop`` (same source and units)."""
        return TimeSeries(self.time_s[start:stop], self.input[start:stop],
                          self.output[start:stop], self.source, self.input_unit,
                          self.output_unit, self.columns, self.inferred)

    def with_output_lag(self, lag: int) -> "TimeSeries":
        """Re-align a sensor that reads ``lag`` samples late: pair ``input[k]`` with
        ``output[k + lag]`` (drops the last ``lag`` samples). ``lag = 0`` returns ``self``."""
        lag = int(lag)
        if lag < 0 or lag >= self.n:
            raise ValueError(f"lag must be in [0, {self.n}), got {lag}")
        if lag == 0:
            return self
        return TimeSeries(self.time_s[:-lag], self.input[:-lag], self.output[lag:], self.source,
                          self.input_unit, self.output_unit, self.columns, self.inferred)


def _reading(name):
    """``(role index, preference, unit text)`` of the column header ``name`` (role 0 time,
    1 input, 2 output), or None."""
    if not isinstance(name, str):
        return None
    for base, unit in name_unit_candidates(name):
        for role, bases in enumerate(_BASES):
            if base in bases:
                return role, bases[base], unit
    return None


def _roles(columns) -> list:
    """Indices of the time, input and output columns of ``columns`` (None when missing): the
    most preferred base name, then the first column."""
    best = [None, None, None]
    for j, name in enumerate(columns):
        r = _reading(name)
        if r is not None and (best[r[0]] is None or r[1] < best[r[0]][1]):
            best[r[0]] = (j, r[1], r[2])
    return [b[0] if b is not None else None for b in best]


def _unit_of(name) -> str:
    r = _reading(name)
    return r[2].strip() if r is not None else ""


def _validate(p: Path, t, u, y, lines, names) -> None:
    n = len(t)
    if n < MIN_SAMPLES:
        raise InputError(p, f"only {n} samples, need at least {MIN_SAMPLES}")
    integer(n, path=p, key="samples", lo=MIN_SAMPLES, hi=LIMITS["samples"][1])
    dt = np.diff(t)
    bad = np.flatnonzero(dt <= 0)
    if bad.size:
        i = int(bad[0]) + 1
        what = "repeated" if dt[bad[0]] == 0 else "decreasing"
        raise InputError(p, f"time not strictly increasing ({what}: {t[i]:g} after {t[i - 1]:g})",
                         row=int(lines[i]), column=names[0])
    if not np.isfinite(t[-1] - t[0]):
        raise InputError(p, "time values too large: their span overflows", column=names[0])
    if np.ptp(u) == 0:
        raise InputError(p, "input is constant: no excitation", column=names[1])
    if np.ptp(y) == 0:
        raise InputError(p, "output is constant: no response", column=names[2])


def _time_column(table: Table, j: int):
    """``(time in s, notes)`` of column ``j``: numbers in the header's unit, or ISO
    date-times as seconds since the first."""
    p, name = table.path, table.columns[j]
    r = _reading(name)
    text = r[2] if r else ""
    key = unit_key(text)
    if key not in _TIME_UNITS:
        raise InputError(p, f"time unit {text!r} not understood (use s, ms, us or ns)",
                         column=name)
    scale = _TIME_UNITS[key]
    try:
        t = table.column(j)
    except InputError as exc:
        if not exc.message.startswith("not a number") or key:
            raise
        t = _datetimes(table, j)
        if t is None:
            raise
        return t, ("time from date-times, in seconds since the first",)
    notes = []
    if t.size >= 2 and abs(t[0]) * 2.3e-16 > 1e-9 * abs(t[-1] - t[0]) / (t.size - 1):
        # a large offset (epoch seconds) would cost the steps their precision in a float:
        # subtract it exactly, from the text
        t = _exact_since_first(table, j, t)
        notes.append(f"{name!r} taken as {_TIME_NAMES.get(scale, 's')} since the first sample")
    elif r is not None and r[1] == _BASES[0]["timestamp"] and not key:
        notes.append(f"{name!r} taken as seconds")
    if scale != 1.0:
        notes.append(f"time in {_TIME_NAMES[scale]}")
        t = t * scale
    return t, tuple(notes)


def _exact_since_first(table: Table, j: int, t):
    """The values of column ``j`` minus the first, computed exactly from the text (``t`` when
    the text does not parse)."""
    from decimal import Decimal, InvalidOperation

    try:
        cells = [Decimal(c.replace(",", ".") if table.decimal == "," else c)
                 for c in table.text_column(j)]
    except (InvalidOperation, ValueError):
        return t - t[0]
    if len(cells) != t.size:
        return t - t[0]
    return np.array([float(c - cells[0]) for c in cells])


def _datetimes(table: Table, j: int):
    """Seconds since the first sample of a column of ISO date-times, or None if it is not."""
    import pandas as pd

    try:
        d = pd.to_datetime(table.frame[j], format="ISO8601", errors="coerce", utc=True)
        if d.isna().any():
            return None
        ns = d.dt.tz_localize(None).to_numpy(dtype="datetime64[ns]").astype(np.int64)
    except (ValueError, TypeError, OverflowError, AttributeError):
        return None
    return (ns - ns[0]) * 1e-9


def timeseries_from_table(table: Table) -> TimeSeries:
    """Interpret ``table``, an already-read :class:`~fsmtune.data._csv.Table`, as a
    time-series log.

    Returns
    -------
    TimeSeries
        As :func:`read_timeseries`.

    Raises
    ------
    InputError
        As :func:`read_timeseries`.
    """
    with warnings.catch_warnings(), np.errstate(all="ignore"):
        warnings.simplefilter("ignore")
        return _from_table(table)


def _from_table(table: Table) -> TimeSeries:
    p = table.path
    idx = _roles(table.columns)
    for role, aliases, i in zip(("time", "input", "output"),
                                (TIME_ALIASES, INPUT_ALIASES, OUTPUT_ALIASES), idx):
        if i is None:
            raise InputError(p, f"no {role} column: expected one of {', '.join(aliases)}; "
                                f"header has {', '.join(map(str, table.columns))}")
    names = tuple(table.columns[i] for i in idx)
    t, notes = _time_column(table, idx[0])
    u, y = table.column(idx[1]), table.column(idx[2])
    _validate(p, t, u, y, table.lines, names)
    notes = list(notes)
    renamed = [f"{role} {name!r}" for role, name, canon in
               zip(("input", "output"), names[1:], (INPUT_ALIASES[:3], OUTPUT_ALIASES[:3]))
               if _reading(name)[1] >= len(canon)]
    if renamed:
        notes.append(", ".join(renamed))
    ignored = [str(c) for j, c in enumerate(table.columns) if j not in idx]
    if ignored:
        notes.append(f"ignored column{'s' if len(ignored) > 1 else ''} {', '.join(ignored)}")
    return TimeSeries(t, u, y, source_info(p), _unit_of(names[1]), _unit_of(names[2]), names,
                      tuple(table.inferred) + tuple(notes))


def read_timeseries(path) -> TimeSeries:
    """Read a ``time_s, input, output`` CSV log (docs/formats.md#time-series-csv).

    Parameters
    ----------
    path : str or Path
        CSV file in one of the layouts of docs/formats.md#csv-logs (comments, preamble,
        separator, decimal mark, encoding inferred). Columns are matched by base name, case-
        and space-insensitively, with an optional unit: time ``time_s``/``t``/``time``/
        ``timestamp`` (s, ms, us or ns: ``time (ms)``, ``time_ms``), input ``input``/``u``/
        ``voltage``/``Vin``/``command``, output ``output``/``y``/``position``/``Vout``/
        ``response``; a unit after a name, ``input (V)``, is recorded. Extra columns, numeric
        or not, are ignored.

    Returns
    -------
    TimeSeries
        ``inferred`` says what was inferred about the file.

    Raises
    ------
    InputError
        Unreadable file, missing column, unknown time unit, non-numeric/NaN/empty cells in a
        used column (with row and column), time not strictly increasing (row), fewer than
        ``MIN_SAMPLES`` samples, constant input or output.
    """
    return timeseries_from_table(read_table(path))


def read_columns(path, ts_s: float, input_col: int, output_col: int, rows=None,
                 input_unit: str = "", output_unit: str = "") -> TimeSeries:
    """Read a headerless numeric log (e.g. the ``.dat`` files of the piezo data set in
    ``tests/data/piezo_p885_aye2018``) sampled uniformly at ``ts_s``.

    Parameters
    ----------
    path : str or Path
        Text file, one sample per line, fields separated by spaces/tabs (or another separator
        of docs/formats.md#csv-logs); ``#`` lines skipped.
    ts_s : float
        Sampling interval in seconds; sample ``k`` (0-based, after ``rows``) is at ``k·ts_s``.
    input_col : int
        1-based column number of the input.
    output_col : int
        1-based column number of the output.
    rows : tuple (start, stop) or None
        0-based data-row range to keep (Python slice semantics); None keeps all.
    input_unit : str
        Unit of the input to record (e.g. ``V``).
    output_unit : str
        Unit of the output to record (e.g. ``um``).

    Raises
    ------
    InputError
        Unreadable file, ragged or non-numeric rows (with line and column), too few samples.
    """
    table = read_table(path, header=False)
    p = table.path
    need = max(input_col, output_col)
    if len(table.columns) < need:
        raise InputError(p, f"expected at least {need} fields, found {len(table.columns)}",
                         row=table.first_line)
    with warnings.catch_warnings(), np.errstate(all="ignore"):
        warnings.simplefilter("ignore")
        u, y = table.column(input_col - 1), table.column(output_col - 1)
        lines = table.lines
        if rows is not None:
            sl = slice(*rows)
            u, y, lines = u[sl], y[sl], lines[sl]
        t = np.arange(len(u)) * float(ts_s)
        _validate(p, t, u, y, lines, ("time", input_col, output_col))
    return TimeSeries(t, u, y, source_info(p), input_unit, output_unit,
                      ("time", f"col{input_col}", f"col{output_col}"), table.inferred)
