"""Strict numeric CSV reading shared by the FRF and time-series loaders.

Every problem becomes an :class:`~fsmtune.errors.InputError` naming the file and, where it
applies, the 1-based line number in the file and the column header — never a traceback.
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import InputError

__all__ = ["Table", "read_table", "normalize_header"]


def normalize_header(name: str) -> str:
    """Case- and space-insensitive form of the header ``name`` (docs/formats.md#csv-logs): lower
    case, surrounding quotes and all whitespace removed."""
    return re.sub(r"\s+", "", name.strip().strip('"').strip("'")).lower()


@dataclass(frozen=True)
class Table:
    """Numeric table read from a CSV file.

    ``columns`` are the header names as written; ``data`` is ``(n_rows, n_columns)`` float;
    ``lines`` holds the file line number of each data row (for error messages);
    ``comments`` the text of the ``#`` comment lines (without the ``#``), in file order.
    """

    path: Path
    columns: tuple
    data: np.ndarray
    lines: np.ndarray
    comments: tuple = ()

    def find(self, *aliases) -> int | None:
        """Index of the first column whose normalised header is one of ``aliases``."""
        norm = [normalize_header(c) for c in self.columns]
        for a in aliases:
            a = normalize_header(a)
            if a in norm:
                return norm.index(a)
        return None

    def column(self, index: int) -> np.ndarray:
        return self.data[:, index]


def _split(line: str, delim: str | None) -> list[str]:
    """The stripped fields of ``line`` split at ``delim`` (at whitespace when None)."""
    return [f.strip() for f in (line.split(delim) if delim else line.split())]


def read_table(path, min_rows: int = 1) -> Table:
    """Read a CSV with ``#`` comment lines and a required header row (docs/formats.md#csv-logs).

    Delimiter: comma, semicolon or tab, detected from the header; whitespace if none is present.

    Parameters
    ----------
    path : str or Path
        The CSV file (UTF-8, a BOM is accepted).
    min_rows : int
        Fewest data rows accepted.

    Raises
    ------
    InputError
        Missing/unreadable/binary files, empty files, a header without data, fewer than
        ``min_rows`` rows, ragged rows, non-numeric cells, NaN/inf and empty cells.
    """
    p = Path(path)
    text = _read_text(p)
    header = None
    delim = None
    rows, lines, comments = [], [], []
    for lineno, line in enumerate(text.splitlines(), start=1):
        s = line.strip()
        if s.startswith("#"):
            comments.append(s[1:].strip())
            continue
        if not s:
            continue
        if header is None:
            header, delim = _parse_header(p, s, lineno)
            continue
        rows.append(_parse_row(p, s, delim, header, lineno))
        lines.append(lineno)
    if header is None:
        raise InputError(p, "no header row, only comments")
    if not rows:
        raise InputError(p, "header but no data rows")
    if len(rows) < min_rows:
        raise InputError(p, f"only {len(rows)} data rows, need at least {min_rows}")
    return Table(p, tuple(header), np.asarray(rows, dtype=float), np.asarray(lines, dtype=int),
                 tuple(comments))


def _read_text(p: Path) -> str:
    """The text of the file ``p``: UTF-8 (a BOM is dropped), not binary, not blank."""
    try:
        raw = p.read_bytes()
    except FileNotFoundError:
        raise InputError(p, "file not found") from None
    except IsADirectoryError:
        raise InputError(p, "is a directory, expected a CSV file") from None
    except OSError as exc:
        raise InputError(p, f"cannot read ({exc.strerror or exc})") from None
    if b"\x00" in raw:
        raise InputError(p, "binary data, expected a text CSV file")
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise InputError(p, f"not UTF-8 text (byte {exc.start}), expected a text CSV file") from None
    if not text.strip():
        raise InputError(p, "empty file")
    return text


def _parse_header(p: Path, s: str, lineno: int):
    """``(column names, delimiter)`` of the header line ``s``: the first of comma, semicolon
    and tab that it contains, else whitespace (``None``)."""
    delim = None
    for d in (",", ";", "\t"):
        if d in s:
            delim = d
            break
    header = _split(s, delim)
    if any(h == "" for h in header):
        raise InputError(p, "empty column name in header", row=lineno)
    if all(_is_number(h) for h in header):
        raise InputError(p, "no header row (first line is numeric); expected column names",
                         row=lineno)
    return header, delim


def _parse_row(p: Path, s: str, delim, header, lineno: int) -> list:
    """The finite float values of the data line ``s``, one per ``header`` column."""
    fields = _split(s, delim)
    if len(fields) != len(header):
        raise InputError(p, f"expected {len(header)} fields, found {len(fields)}", row=lineno)
    vals = []
    for name, f in zip(header, fields):
        if f == "":
            raise InputError(p, "empty value", row=lineno, column=name)
        try:
            v = float(f)
        except ValueError:
            raise InputError(p, f"not a number: {f[:30]!r}", row=lineno, column=name) from None
        if not math.isfinite(v):
            raise InputError(p, f"non-finite value {f!r}", row=lineno, column=name)
        vals.append(v)
    return vals


def _is_number(s: str) -> bool:
    """Whether ``s`` parses as a float."""
    try:
        float(s)
        return True
    except ValueError:
        return False
