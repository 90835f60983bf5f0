"""CSV reading shared by the FRF and time-series loaders (docs/formats.md#csv-logs).

:func:`read_table` checks the file before reading it (a regular file, at most
``validate.LIMITS["file_bytes"]``), decodes it (UTF-8, UTF-8/UTF-16/UTF-32 with a BOM, UTF-16
without one), infers its layout from the text — ``#``/``%`` comment lines, a free-text
preamble, the header row (or a header written as a comment, as ``numpy.savetxt`` does), a unit
row under the header, the separator, the decimal mark, a pandas/R index column — and has
:func:`pandas.read_csv` parse the data block. The layout is inferred here rather than by
pandas' ``sep=None`` because that sniffer looks at the first line only: it fails on a preamble
and cannot tell a decimal comma from a separator.

Numbers are checked per column, when a loader asks for one (:meth:`Table.column`): an extra
non-numeric column (a status, a note) is harmless, while a bad cell in a column that is used
is an :class:`~fsmtune.errors.InputError` naming the file, the 1-based line in the file and
the column header — never a traceback. What was inferred is in :attr:`Table.inferred`.
"""
from __future__ import annotations

import codecs
import csv
import io
import math
import os
import re
import stat
import unicodedata
import warnings
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..validate import LIMITS

__all__ = ["Table", "read_table", "normalize_header", "name_unit_candidates", "unit_key",
           "COMMENT_MARKS", "SNIFF_LINES", "MAX_LINE_CHARS"]

#: a line whose first non-blank character is one of these is a comment
COMMENT_MARKS = ("#", "%")
#: content (non-comment) lines looked at to infer the layout: the preamble, header and unit
#: row must fit in them
SNIFF_LINES = 200
#: longest line accepted in the part of the file used to infer the layout
MAX_LINE_CHARS = 100_000
#: separators tried, in order of preference for equally good fits (None: runs of whitespace)
_SEPARATORS = (",", ";", "\t", "|", None)
_SEP_NAMES = {";": "';'", "\t": "tab", "|": "'|'", None: "whitespace"}
#: unit tokens that mark a unit row under the header (compared via :func:`unit_key`)
_UNIT_TOKENS = {"hz", "khz", "mhz", "rad/s", "rad/sec", "db", "deg", "°", "degree", "degrees",
                "rad", "radian", "radians", "s", "sec", "ms", "us", "ns", "v", "mv", "uv", "a",
                "ma", "um", "nm", "mm", "m", "urad", "mrad", "nrad", "arcsec", "-", "1", "%",
                "lin", "linear", "abs", "um/v", "urad/v", "nm/v", "mrad/v", "v/v", "m/v"}


def normalize_header(name: str) -> str:
    """Case- and space-insensitive form of the header ``name`` (docs/formats.md#csv-logs): lower
    case, surrounding quotes and all whitespace removed."""
    return re.sub(r"\s+", "", name.strip().strip('"').strip("'")).lower()


def _base_key(s: str) -> str:
    """Matching key of a column's base name: lower case, µ as u, no whitespace, ``_`` or ``-``."""
    s = s.strip().strip('"').strip("'").lower().replace("µ", "u").replace("μ", "u")
    return re.sub(r"[\s_\-]+", "", s)


def unit_key(unit: str) -> str:
    """Matching key of the unit text ``unit``: lower case, µ as u, no spaces or brackets,
    ``rad_s`` as ``rad/s``."""
    u = unit.strip().strip("()[]{}").strip().lower().replace("µ", "u").replace("μ", "u")
    u = re.sub(r"\s+", "", u)
    return "rad/s" if u in ("rad_s", "rads", "rad/sec", "rad_sec", "rad.s^-1", "rad·s⁻¹") else u


_BRACKET_RE = re.compile(r"^(?P<name>.*?)\s*[\(\[\{<]\s*(?P<unit>[^\)\]\}>]*?)\s*[\)\]\}>]\s*$")
_SLASH_RE = re.compile(r"^(?P<name>[^/]+?)\s*(?:/|\bin\b)\s*(?P<unit>\S.*)$", re.IGNORECASE)


def name_unit_candidates(header: str) -> list:
    """The readings ``(base key, unit text)`` of the column header ``header``, most literal
    first: the whole header without a unit; ``name (unit)`` / ``name [unit]``; ``name/unit`` or
    ``name in unit``; ``name_unit`` / ``name unit`` (a one- or two-token unit suffix such as
    ``_hz`` or ``_rad_s``). A loader takes the first reading whose base it knows."""
    h = header.strip().strip('"').strip("'").strip()
    out = [(_base_key(h), "")]
    m = _BRACKET_RE.match(h)
    if m and m.group("name").strip():
        out.append((_base_key(m.group("name")), m.group("unit").strip()))
    m = _SLASH_RE.match(h)
    if m:
        out.append((_base_key(m.group("name")), m.group("unit").strip()))
    tokens = [t for t in re.split(r"[_\s]+", h) if t]
    for k in (1, 2):
        if len(tokens) > k:
            out.append((_base_key("".join(tokens[:-k])), "_".join(tokens[-k:])))
    return out


@dataclass(frozen=True, eq=False)
class Table:
    """The parsed data block of a CSV file, numbers checked per column on demand.

    Attributes
    ----------
    path : pathlib.Path
        The file read.
    columns : tuple
        Header names as written (a unit row merged in as ``name [unit]``); 1-based column
        numbers for a headerless table.
    frame : pandas.DataFrame
        The data rows as parsed by :func:`pandas.read_csv`, columns ``0 .. n-1`` (cells not
        checked yet: use :meth:`column`).
    comments : tuple of str
        Text of the comment and preamble lines, without the comment mark, in file order.
    inferred : tuple of str
        What was inferred about the layout (e.g. ``"separator ';'"``, ``"decimal ','"``);
        empty for a canonical comma-separated UTF-8 file.
    decimal : str
        The decimal mark of the numbers.
    sep : str or None
        The separator (None: runs of whitespace).
    first_line : int
        File line of the first data row.
    line_numbers : numpy.ndarray or None
        File line of each data row when comment or blank lines interrupt the data (None: the
        rows are the consecutive lines from ``first_line``; see :attr:`lines`).
    raw : bytes or list of str
        The data rows as written (UTF-8 bytes, or the lines), for error messages.
    field_offset : int
        Fields of the file left of column 0 (1 when an index column was dropped).
    """

    path: Path
    columns: tuple
    frame: object
    comments: tuple = ()
    inferred: tuple = ()
    decimal: str = "."
    sep: str | None = ","
    first_line: int = 1
    line_numbers: np.ndarray | None = None
    raw: object = field(default=None, repr=False)
    field_offset: int = 0
    _cache: dict = field(default_factory=dict, repr=False)

    @property
    def n_rows(self) -> int:
        """Number of data rows."""
        return int(len(self.frame))

    @property
    def lines(self) -> np.ndarray:
        """The 1-based file line of each data row (for error messages)."""
        if self.line_numbers is not None:
            return self.line_numbers
        return self.first_line + np.arange(self.n_rows)

    def line(self, r: int) -> int:
        """The file line of data row ``r`` (0-based)."""
        return int(self.line_numbers[r]) if self.line_numbers is not None else self.first_line + r

    def find(self, *aliases) -> int | None:
        """Index of the first column whose normalised header is one of ``aliases``."""
        norm = [normalize_header(c) if isinstance(c, str) else str(c) for c in self.columns]
        for a in aliases:
            a = normalize_header(a)
            if a in norm:
                return norm.index(a)
        return None

    def raw_line(self, r: int) -> str:
        """The text of data row ``r`` as written in the file (error path only: it scans)."""
        if isinstance(self.raw, list):
            return self.raw[r]
        data, pos = self.raw, 0
        for _ in range(r):
            pos = data.find(b"\n", pos) + 1
            if pos == 0:  # fewer lines than rows cannot happen after read_table's check
                return ""
        end = data.find(b"\n", pos)
        return (data[pos:] if end < 0 else data[pos:end]).decode("utf-8", "replace")

    def raw_fields(self, r: int) -> list:
        """The fields of data row ``r`` as written (stripped)."""
        return _split(self.raw_line(r).strip(), self.sep)

    def text_column(self, index: int) -> list:
        """The cells of column ``index`` as written (stripped text, ``""`` when missing), for
        a reader that needs more than a float's precision."""
        import pandas as pd

        data = ("\n".join(self.raw).encode("utf-8") if isinstance(self.raw, list)
                else self.raw)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            cells = pd.read_csv(io.BytesIO(data), sep=r"\s+" if self.sep is None else self.sep,
                                encoding="utf-8",
                                header=None, usecols=[index + self.field_offset], dtype=str,
                                keep_default_na=False, skipinitialspace=True,
                                skip_blank_lines=False, engine="c").iloc[:, 0]
        return [str(c).strip() for c in cells]

    def column(self, index: int) -> np.ndarray:
        """The values of column ``index`` as finite floats.

        Raises
        ------
        InputError
            With the row and column of the first empty, missing (short row), non-numeric,
            NaN, infinite or overflowing cell.
        """
        if index in self._cache:
            cached = self._cache[index]
            if isinstance(cached, InputError):
                raise cached
            return cached
        try:
            v = self._convert(index)
        except InputError as exc:
            self._cache[index] = exc
            raise
        v.setflags(write=False)
        self._cache[index] = v
        return v

    def _convert(self, j: int) -> np.ndarray:
        import pandas as pd

        s = self.frame[j]
        name = self.columns[j]
        off = self.field_offset
        n_fields = len(self.columns) + off
        if pd.api.types.is_numeric_dtype(s) and not pd.api.types.is_bool_dtype(s):
            v = s.to_numpy(dtype=float, na_value=np.nan)
            literal_nan = None
        else:
            cells = s.to_numpy(dtype=object, na_value=None)
            v = np.empty(len(cells))
            literal_nan = np.zeros(len(cells), dtype=bool)
            for r, c in enumerate(cells):
                if c is None or (isinstance(c, float) and math.isnan(c)):
                    v[r] = np.nan
                    continue
                x = _to_float(c, self.decimal)
                if x is None:
                    raise InputError(self.path, f"not a number: {str(c).strip()[:30]!r}",
                                     row=self.line(r), column=name)
                v[r] = x
                literal_nan[r] = math.isnan(x)
        bad = np.flatnonzero(~np.isfinite(v))
        if bad.size:
            r = int(bad[0])
            if math.isnan(v[r]) and not (literal_nan is not None and literal_nan[r]):
                found = len(self.raw_fields(r))
                if found < n_fields:
                    raise InputError(self.path, f"expected {n_fields} fields, found {found}",
                                     row=self.line(r))
                raise InputError(self.path, "empty value", row=self.line(r), column=name)
            fields = self.raw_fields(r)
            cell = fields[j + off] if j + off < len(fields) else str(v[r])
            if re.fullmatch(r"[+-]?(inf|infinity|nan)", cell.strip().lower()):
                raise InputError(self.path, f"non-finite value {cell[:30]!r}", row=self.line(r),
                                 column=name)
            raise InputError(self.path, f"number too large for a float: {cell[:30]!r}",
                             row=self.line(r), column=name)
        return v


def _to_float(c, decimal: str) -> float | None:
    """The float of the cell ``c`` (text or a number pandas kept as an object), ``None`` when
    it is not a number; overflow gives infinity."""
    if isinstance(c, (int, np.integer)) and not isinstance(c, bool):
        try:
            return float(c)
        except OverflowError:
            return math.inf
    if isinstance(c, (float, np.floating)):
        return float(c)
    t = str(c).strip()
    if decimal == ",":
        if "." in t:
            return None
        t = t.replace(",", ".")
    if "_" in t or not t:
        return None
    try:
        return float(t)
    except ValueError:
        return None


def _split(line: str, sep: str | None) -> list:
    """The stripped fields of ``line`` split at ``sep`` (quotes honoured; whitespace when None)."""
    if sep is None:
        return line.split()
    try:
        row = next(csv.reader([line], delimiter=sep, skipinitialspace=True), [])
    except csv.Error:
        row = line.split(sep)
    return [f.strip() for f in row]


def _is_number(s: str, decimal: str = ".") -> bool:
    """Whether the field ``s`` is a number written with the decimal mark ``decimal``."""
    return _to_float(s, decimal) is not None


def _comment(s: str) -> str | None:
    """The text of the stripped line ``s`` if it is a comment, else None."""
    if s.startswith(COMMENT_MARKS):
        return s.lstrip("".join(COMMENT_MARKS)).strip()
    return None


def _is_unit_row(fields) -> bool:
    """Whether ``fields`` look like a row of units (``Hz``, ``[dB]``, ``°``, empty cells): no
    number, short unit-like words, at least one known unit."""
    keys = [unit_key(f) for f in fields]
    known = [k in _UNIT_TOKENS for k in keys]
    for f, k, kn in zip(fields, keys, known):
        if not k or kn:
            continue
        if len(k) > 16 or _is_number(f) or not re.fullmatch(r"[a-z°%/\-\.\*\^·²³⁻¹]+", k):
            return False
    return any(kn and k not in ("-", "1") for k, kn in zip(keys, known))


# ----------------------------------------------------------------------------------- reading

def _check_file(p: Path) -> int:
    """Size in bytes of ``p`` after checking, without reading it, that it is a regular file
    (a symlink is followed) within the stated size limit."""
    try:
        st = os.stat(p)
    except FileNotFoundError:
        raise InputError(p, "file not found") from None
    except OSError as exc:
        raise InputError(p, f"cannot read ({exc.strerror or exc})") from None
    if stat.S_ISDIR(st.st_mode):
        raise InputError(p, "is a directory, expected a CSV file")
    if not stat.S_ISREG(st.st_mode):
        kind = ("a character device" if stat.S_ISCHR(st.st_mode) else
                "a block device" if stat.S_ISBLK(st.st_mode) else
                "a pipe" if stat.S_ISFIFO(st.st_mode) else
                "a socket" if stat.S_ISSOCK(st.st_mode) else "not a regular file")
        raise InputError(p, f"is {kind}, expected a regular CSV file")
    hi = LIMITS["file_bytes"][1]
    if st.st_size > hi:
        raise InputError(p, f"file is {st.st_size} bytes, larger than the limit of {hi} bytes "
                            f"({hi // (1024 * 1024)} MiB)")
    return int(st.st_size)


def _read_bytes(p: Path) -> bytes:
    _check_file(p)
    hi = LIMITS["file_bytes"][1]
    try:
        with open(p, "rb") as fh:
            raw = fh.read(hi + 1)
    except IsADirectoryError:
        raise InputError(p, "is a directory, expected a CSV file") from None
    except OSError as exc:
        raise InputError(p, f"cannot read ({exc.strerror or exc})") from None
    if len(raw) > hi:  # grew after the check
        raise InputError(p, f"file is larger than the limit of {hi} bytes")
    return raw


def _utf16_without_bom(raw: bytes) -> str | None:
    """``'utf-16-le'``/``'utf-16-be'`` when ``raw`` looks like BOM-less UTF-16 text (every
    other byte of its start NUL, the others not), else None."""
    head = raw[: min(len(raw), 4096) // 2 * 2]
    if len(head) < 4:
        return None
    even, odd = head[0::2], head[1::2]
    n = len(even)
    if odd.count(0) >= 0.95 * n and even.count(0) == 0:
        return "utf-16-le"
    if even.count(0) >= 0.95 * n and odd.count(0) == 0:
        return "utf-16-be"
    return None


def _decode(p: Path, raw: bytes) -> tuple[str, str | None, int | None]:
    """``(text, note, legacy)`` of the bytes ``raw``: the encoding from a BOM, BOM-less
    UTF-16, else strict UTF-8, else Windows-1252 (``legacy`` is then the byte offset of the
    first non-UTF-8 byte: such a file is accepted only if its data rows are ASCII, so the
    guess can only concern header and comment text such as ``°``); line ends made ``\\n``,
    trailing blank space dropped."""
    boms = ((codecs.BOM_UTF32_LE, "utf-32", "encoding UTF-32"),
            (codecs.BOM_UTF32_BE, "utf-32", "encoding UTF-32"),
            (codecs.BOM_UTF8, "utf-8-sig", "UTF-8 BOM dropped"),
            (codecs.BOM_UTF16_LE, "utf-16", "encoding UTF-16"),
            (codecs.BOM_UTF16_BE, "utf-16", "encoding UTF-16"))
    enc = note = None
    for bom, name, text_note in boms:
        if raw.startswith(bom):
            enc, note = name, text_note
            break
    if enc is None:
        enc = _utf16_without_bom(raw)
        if enc:
            note = "encoding UTF-16 without BOM"
    if enc is None:
        if b"\x00" in raw:
            raise InputError(p, "binary data, expected a text CSV file")
        enc = "utf-8"
    legacy = None
    try:
        text = raw.decode(enc)
    except UnicodeDecodeError as exc:
        if enc != "utf-8":
            raise InputError(p, f"not valid {enc.upper()} text (byte {exc.start}), expected a "
                                "text CSV file") from None
        try:
            text = raw.decode("cp1252")
        except UnicodeDecodeError:
            raise _not_utf8(p, exc.start) from None
        legacy, note = exc.start, "encoding Windows-1252 (not UTF-8)"
    head = text[:65536]
    controls = sum(1 for ch in head if unicodedata.category(ch) == "Cc" and ch not in "\t\n\r\f\v")
    if "\x00" in head or controls > max(4, len(head) // 100):
        raise InputError(p, "binary data, expected a text CSV file")
    if "\r" in text and text.count("\r") != text.count("\r\n"):
        # a lone CR ends a line for the parser too: make every line end \n so that line
        # numbers agree (plain CRLF is left to the parser, saving a copy)
        text = text.replace("\r\n", "\n").replace("\r", "\n")
    if not text.strip():
        raise InputError(p, "empty file")
    return text, note, legacy


def _not_utf8(p: Path, byte: int) -> InputError:
    return InputError(p, f"not UTF-8 text (byte {byte}), expected a text CSV file; save it as "
                         "UTF-8 (or UTF-16 with a BOM)")


@dataclass
class _Line:
    lineno: int
    start: int
    text: str
    comment: str | None


def _first_lines(p: Path, text: str) -> list:
    """The non-blank lines of ``text`` up to the :data:`SNIFF_LINES`-th content line."""
    out, pos, lineno, n_content = [], 0, 0, 0
    while pos < len(text) and n_content < SNIFF_LINES:
        end = text.find("\n", pos)
        end = len(text) if end < 0 else end
        lineno += 1
        if end - pos > MAX_LINE_CHARS:
            raise InputError(p, f"line longer than {MAX_LINE_CHARS} characters; expected a CSV "
                                "log", row=lineno)
        s = text[pos:end].strip()
        if s:
            c = _comment(s)
            out.append(_Line(lineno, pos, s, c))
            n_content += c is None
        pos = end + 1
    return out


@dataclass
class _Fit:
    sep: str | None
    decimal: str
    n_fields: int
    start: int  # index into the content lines of the first data row
    score: float
    rows: list


def _fit(content: list, sep, decimal) -> _Fit | None:
    """How well the content lines read as a table with ``sep`` and ``decimal``: the field
    count of the data rows, where they start, and a score (numeric minus other cells)."""
    rows = [_split(ln.text, sep) for ln in content]
    num = [sum(_is_number(f, decimal) for f in r) for r in rows]
    counts = Counter(len(r) for r, k in zip(rows, num) if k and len(r) >= 2)
    if not counts:
        return None
    n = max(counts, key=lambda c: (counts[c], c))
    start = None
    for i in range(len(rows)):
        window = range(i, min(i + 3, len(rows)))
        if all(len(rows[k]) == n and num[k] > 0 for k in window):
            start = i
            break
    if start is None:
        return None
    # data rows that do not fit (a ragged or bad first row) still are data, not header
    while start > 0 and num[start - 1] > 0 and not _is_unit_row(rows[start - 1]):
        start -= 1
    score = sum((2 * num[k] - len(rows[k])) if len(rows[k]) == n else -len(rows[k])
                for k in range(start, len(rows)))
    return _Fit(sep, decimal, n, start, score, rows)


def _layout(p: Path, lines: list) -> _Fit:
    content = [ln for ln in lines if ln.comment is None]
    if not content:
        raise InputError(p, "no header row, only comments")
    best = None
    for sep in _SEPARATORS:
        for dec in (".", ","):
            if dec == sep:
                continue
            f = _fit(content, sep, dec)
            if f is not None and (best is None or f.score > best.score):
                best = f
    if best is None:
        raise InputError(p, "header but no data rows")
    return best


def read_table(path, min_rows: int = 1, header: bool = True) -> Table:
    """Read a CSV log (docs/formats.md#csv-logs) into a :class:`Table`.

    Parameters
    ----------
    path : str or Path
        The file: UTF-8 (a BOM is accepted) or UTF-16/UTF-32 with a BOM, or UTF-16 without
        one; ``#``/``%`` comment lines anywhere; a free-text preamble, a header row (or a
        header in the last comment line before the data), an optional unit row; separator
        comma, semicolon, tab, ``|`` or whitespace and decimal point or comma, inferred.
    min_rows : int
        Fewest data rows accepted.
    header : bool
        False for a headerless numeric file: its columns are numbered from 1.

    Raises
    ------
    InputError
        A missing, non-regular, oversized, unreadable or binary file, an empty file, no
        header, a header without data, fewer than ``min_rows`` rows, rows with more fields
        than the header. Bad cells are reported by :meth:`Table.column`.
    """
    p = Path(path)
    # pandas and numpy warnings (dtype guesses, overflow) are not for the user: every problem
    # that matters becomes an InputError
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        with np.errstate(all="ignore"):
            return _read_table(p, min_rows, header)


def _read_table(p: Path, min_rows: int, want_header: bool) -> Table:
    text, enc_note, legacy = _decode(p, _read_bytes(p))
    lines = _first_lines(p, text)
    fit = _layout(p, lines)
    content = [ln for ln in lines if ln.comment is None]
    notes = [enc_note] if enc_note else []
    n = fit.n_fields
    first = content[fit.start]
    pre = content[:fit.start]
    comments = [ln.comment for ln in lines if ln.comment is not None and ln.lineno < first.lineno]
    header = units = None
    if want_header:
        if pre:
            hi = len(pre) - 1
            if (hi >= 1 and fit.rows[hi] and len(fit.rows[hi]) == n and _is_unit_row(fit.rows[hi])
                    and len(fit.rows[hi - 1]) in (n, n - 1) and not _is_unit_row(fit.rows[hi - 1])):
                units, hi = fit.rows[hi], hi - 1
                notes.append(f"unit row (line {pre[hi + 1].lineno}) merged into the header")
            header = list(fit.rows[hi])
            if hi:
                notes.append(f"skipped {hi} preamble line{'s' if hi > 1 else ''}")
                comments = [ln.text for ln in pre[:hi]] + comments
        else:
            cands = [ln for ln in lines if ln.comment is not None and ln.lineno < first.lineno]
            if cands:
                fields = _split(cands[-1].comment, fit.sep)
                if len(fields) in (n, n - 1) and not any(_is_number(f, fit.decimal) for f in fields):
                    header = fields
                    comments.remove(cands[-1].comment)
                    notes.append(f"header read from comment line {cands[-1].lineno}")
            if header is None:
                if all(_is_number(f, fit.decimal) for f in fit.rows[fit.start]):
                    raise InputError(p, "no header row (first line is numeric); expected column "
                                        "names", row=first.lineno)
                raise InputError(p, "no header row", row=first.lineno)
        if all(_is_number(h, fit.decimal) for h in header if h):
            raise InputError(p, "no header row (first line is numeric); expected column names",
                             row=first.lineno)
    elif pre:
        notes.append(f"skipped {len(pre)} non-numeric line{'s' if len(pre) > 1 else ''} "
                     f"before the data")
    if fit.sep != ",":
        notes.append(f"separator {_SEP_NAMES[fit.sep]}")
    if fit.decimal != ".":
        notes.append("decimal ','")

    if any(ln.text.startswith("%") for ln in lines if ln.comment is not None):
        notes.append("'%' comment lines skipped")
    end = len(text)
    while end and text[end - 1].isspace():
        end -= 1
    section = text[first.start:end]
    del text
    if legacy is not None and not section.isascii():
        raise _not_utf8(p, legacy)
    table_lines = raw = None
    if re.search(r"\n[ \t\r]*[#%\n]", section):
        kept, nums = [], []
        for k, ln in enumerate(section.split("\n")):
            s = ln.strip()
            if not s:
                continue
            c = _comment(s)
            if c is not None:
                comments.append(c)
                continue
            kept.append(ln)
            nums.append(first.lineno + k)
        section = "\n".join(kept)
        table_lines = np.asarray(nums, dtype=int)
        raw = kept
    data = section.encode("utf-8")
    del section
    if raw is None:
        raw = data  # the rows as written, for error messages: bytes are the compact copy
    frame = _parse(p, data, fit, table_lines, first.lineno)
    n_lines = len(raw) if isinstance(raw, list) else data.count(b"\n") + 1
    if len(frame) != n_lines:
        raise InputError(p, "a quoted field spans several lines; expected one row per line")
    if len(frame) == 0:
        raise InputError(p, "header but no data rows")

    index_dropped = row_names = False
    if want_header:
        while len(header) > n and not header[-1]:  # a trailing separator on the header
            header = header[:-1]
        short = f"header has {len(header)} fields but the data rows have {n}"
        if len(header) == n - 1:
            if all(r and not r[-1] for r in fit.rows[fit.start:fit.start + 20]):
                header = header + [""]  # trailing separators on the data rows
            else:
                header = [""] + header  # R's write.csv: no header field over the row names
                row_names = True
        elif len(header) != n:
            raise InputError(p, short, row=first.lineno)
        if units is not None:
            header = [h if not u.strip() or _BRACKET_RE.match(h) else f"{h} [{u.strip('()[]')}]"
                      for h, u in zip(header, units)]
        if _base_key(header[0]) in ("", "unnamed:0", "index") and _is_index(frame[0]):
            frame = frame.drop(columns=[0])
            frame.columns = range(frame.shape[1])
            header = header[1:]
            index_dropped = True
            notes.append("index column dropped")
        elif row_names:  # not row names after all: which column lacks a name is unknown
            raise InputError(p, short + "; name every column", row=first.lineno)
        columns = tuple(h if h else f"column {j + 1}" for j, h in enumerate(header))
    else:
        columns = tuple(range(1, n + 1))
    if len(frame) < min_rows:
        raise InputError(p, f"only {len(frame)} data rows, need at least {min_rows}")
    return Table(p, columns, frame, tuple(comments), tuple(notes), fit.decimal, fit.sep,
                 first.lineno, table_lines, raw, int(index_dropped))


def _is_index(s) -> bool:
    """Whether the column ``s`` is a row index: the integers 0, 1, ... or 1, 2, ..."""
    import pandas as pd

    if not pd.api.types.is_integer_dtype(s) or len(s) == 0:
        return False
    v = s.to_numpy()
    return int(v[0]) in (0, 1) and bool(np.all(np.diff(v) == 1))


def _parse(p: Path, data: bytes, fit: _Fit, table_lines, first_lineno: int):
    """The data block ``section`` parsed by pandas, one spare column to catch long rows."""
    import pandas as pd

    n = fit.n_fields

    def line_of(k):  # k: 0-based row of the section
        if table_lines is not None:
            return int(table_lines[min(k, len(table_lines) - 1)])
        return first_lineno + k

    # pandas truncates a first row longer than the names (with only a warning): refuse it here
    if len(fit.rows[fit.start]) > n:
        raise InputError(p, f"expected {n} fields, found {len(fit.rows[fit.start])}",
                         row=line_of(0))
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            # bytes, not a StringIO: that would hold a 4-byte-per-character copy of the file
            frame = pd.read_csv(io.BytesIO(data),
                                sep=r"\s+" if fit.sep is None else fit.sep, encoding="utf-8",
                                decimal=fit.decimal, header=None, names=list(range(n + 1)),
                                index_col=False, keep_default_na=False, na_values=[""],
                                skipinitialspace=True, skip_blank_lines=False, quotechar='"',
                                engine="c")
        if any("loss of data" in str(w.message) for w in caught):
            raise InputError(p, f"expected {n} fields, found more", row=line_of(0))
    except pd.errors.ParserError as exc:
        msg = str(exc)
        m = re.search(r"Expected (\d+) fields in line (\d+), saw (\d+)", msg)
        if m:
            raise InputError(p, f"expected {n} fields, found {m.group(3)}",
                             row=line_of(int(m.group(2)) - 1)) from None
        m = re.search(r"row (\d+)", msg)
        row = line_of(int(m.group(1))) if m else None
        what = "unbalanced quote" if "EOF inside string" in msg else msg.splitlines()[-1][:80]
        raise InputError(p, f"cannot parse the data rows ({what})", row=row) from None
    except (ValueError, MemoryError, UnicodeError) as exc:
        raise InputError(p, f"cannot parse the data rows ({type(exc).__name__}: "
                            f"{str(exc).splitlines()[0][:80] if str(exc) else ''})") from None
    extra = frame[n]
    long_rows = np.flatnonzero(extra.notna().to_numpy())
    if long_rows.size:
        r = int(long_rows[0])
        raise InputError(p, f"expected {n} fields, found {n + 1}", row=line_of(r))
    return frame.drop(columns=[n])
