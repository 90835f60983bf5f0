"""Time-series logs: ``time_s, input, output`` (docs/formats.md#time-series-csv).

:func:`read_timeseries` reads the CSV form (``#`` comments, a header row; aliases ``t`` for
``time_s``, ``u``/``voltage`` for ``input``, ``y``/``position`` for ``output``; a unit may be
given in brackets after the name, ``input (V)`` or ``output [um]``). Sampling may be uniform
or not. :func:`read_columns` reads headerless whitespace-separated numeric files such as the
``.dat`` logs of the piezo data set in ``tests/data/piezo_p885_aye2018``, where the column
numbers and the sample time are given by the caller.

Every problem is an :class:`~fsmtune.errors.InputError` naming the file and, where it applies,
the 1-based line in the file and the column — the same discipline as FRF logs.
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .._io import source_info
from ..errors import InputError
from ._csv import normalize_header, read_table

__all__ = ["TimeSeries", "read_timeseries", "read_columns", "TIME_ALIASES", "INPUT_ALIASES",
           "OUTPUT_ALIASES", "MIN_SAMPLES"]

TIME_ALIASES = ("time_s", "t", "time")
INPUT_ALIASES = ("input", "u", "voltage")
OUTPUT_ALIASES = ("output", "y", "position")
#: fewest samples a log may have (a loop needs a few dozen points per cycle to be measured).
MIN_SAMPLES = 16
#: relative spread of the sampling intervals below which a log counts as uniformly sampled.
UNIFORM_RTOL = 1e-6

_UNIT_RE = re.compile(r"^(?P<name>.*?)\s*[\(\[](?P<unit>[^\)\]]*)[\)\]]\s*$")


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
    """

    time_s: np.ndarray
    input: np.ndarray
    output: np.ndarray
    source: dict | None = None
    input_unit: str = ""
    output_unit: str = ""
    columns: tuple = field(default=("time_s", "input", "output"))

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
                          self.output_unit, self.columns)

    def with_output_lag(self, lag: int) -> "TimeSeries":
        """Re-align a sensor that reads ``lag`` samples late: pair ``input[k]`` with
        ``output[k + lag]`` (drops the last ``lag`` samples). ``lag = 0`` returns ``self``."""
        lag = int(lag)
        if lag < 0 or lag >= self.n:
            raise ValueError(f"lag must be in [0, {self.n}), got {lag}")
        if lag == 0:
            return self
        return TimeSeries(self.time_s[:-lag], self.input[:-lag], self.output[lag:], self.source,
                          self.input_unit, self.output_unit, self.columns)


def _split_unit(header: str) -> tuple[str, str]:
    m = _UNIT_RE.match(header.strip())
    if m:
        return m.group("name"), m.group("unit").strip()
    return header, ""


def _find(columns, aliases) -> int | None:
    norm = [normalize_header(_split_unit(c)[0]) for c in columns]
    for a in aliases:
        a = normalize_header(a)
        if a in norm:
            return norm.index(a)
    return None


def _validate(p: Path, t, u, y, lines, names) -> None:
    n = len(t)
    if n < MIN_SAMPLES:
        raise InputError(p, f"only {n} samples, need at least {MIN_SAMPLES}")
    dt = np.diff(t)
    bad = np.flatnonzero(dt <= 0)
    if bad.size:
        i = int(bad[0]) + 1
        what = "repeated" if dt[bad[0]] == 0 else "decreasing"
        raise InputError(p, f"time not strictly increasing ({what}: {t[i]:g} after {t[i - 1]:g})",
                         row=int(lines[i]), column=names[0])
    if np.ptp(u) == 0:
        raise InputError(p, "input is constant: no excitation", column=names[1])
    if np.ptp(y) == 0:
        raise InputError(p, "output is constant: no response", column=names[2])


def read_timeseries(path) -> TimeSeries:
    """Read a ``time_s, input, output`` CSV log (docs/formats.md#time-series-csv).

    Parameters
    ----------
    path : str or Path
        CSV file with ``#`` comment lines allowed and a header row. Columns are matched case-
        and space-insensitively: time ``time_s``/``t``/``time`` (seconds), input
        ``input``/``u``/``voltage``, output ``output``/``y``/``position``; a unit may follow a
        name in brackets, ``input (V)``. Extra columns are ignored.

    Returns
    -------
    TimeSeries

    Raises
    ------
    InputError
        Unreadable file, missing column, non-numeric/NaN cells (with row and column), time not
        strictly increasing (row), fewer than ``MIN_SAMPLES`` samples, constant input or output.
    """
    table = read_table(path)
    p = table.path
    idx = []
    for role, aliases in (("time", TIME_ALIASES), ("input", INPUT_ALIASES),
                          ("output", OUTPUT_ALIASES)):
        i = _find(table.columns, aliases)
        if i is None:
            raise InputError(p, f"no {role} column: expected one of {', '.join(aliases)}; "
                                f"header has {', '.join(table.columns)}")
        idx.append(i)
    names = tuple(table.columns[i] for i in idx)
    t, u, y = (table.column(i) for i in idx)
    _validate(p, t, u, y, table.lines, names)
    t_unit = _split_unit(names[0])[1].lower()
    if t_unit in ("ms",):
        t = t * 1e-3
    elif t_unit in ("us", "µs"):
        t = t * 1e-6
    elif t_unit not in ("", "s"):
        raise InputError(p, f"time unit {t_unit!r} not understood (use s, ms or us)",
                         column=names[0])
    return TimeSeries(t, u, y, source_info(p), _split_unit(names[1])[1],
                      _split_unit(names[2])[1], names)


def read_columns(path, ts_s: float, input_col: int, output_col: int, rows=None,
                 input_unit: str = "", output_unit: str = "") -> TimeSeries:
    """Read a headerless whitespace-separated numeric log (e.g. the ``.dat`` files of the
    piezo data set in ``tests/data/piezo_p885_aye2018``) sampled uniformly at ``ts_s``.

    Parameters
    ----------
    path : str or Path
        Text file, one sample per line, fields separated by spaces/tabs; ``#`` lines skipped.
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
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise InputError(p, "file not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(p, f"cannot read as text ({type(exc).__name__})") from None
    need = max(input_col, output_col)
    u, y, lines = [], [], []
    for lineno, line in enumerate(text.splitlines(), start=1):
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        f = s.split()
        if len(f) < need:
            raise InputError(p, f"expected at least {need} fields, found {len(f)}", row=lineno)
        vals = []
        for c in (input_col, output_col):
            try:
                v = float(f[c - 1])
            except ValueError:
                raise InputError(p, f"not a number: {f[c - 1][:30]!r}", row=lineno,
                                 column=c) from None
            if not math.isfinite(v):
                raise InputError(p, f"non-finite value {f[c - 1]!r}", row=lineno, column=c)
            vals.append(v)
        u.append(vals[0])
        y.append(vals[1])
        lines.append(lineno)
    u, y, lines = np.asarray(u), np.asarray(y), np.asarray(lines)
    if rows is not None:
        sl = slice(*rows)
        u, y, lines = u[sl], y[sl], lines[sl]
    t = np.arange(len(u)) * float(ts_s)
    _validate(p, t, u, y, lines, ("time", input_col, output_col))
    return TimeSeries(t, u, y, source_info(p), input_unit, output_unit,
                      ("time", f"col{input_col}", f"col{output_col}"))
