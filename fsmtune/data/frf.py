"""Frequency-response (FRF) logs: the CSV forms of docs/formats.md#frf-csv.

:func:`read_frf` reads a CSV log (layout inferred by :func:`~fsmtune.data._csv.read_table`:
comments, preamble, separator, decimal mark, encoding, unit row, index column) with one
frequency column and one response pair, and returns an :class:`FRF` whose frequency axis is
stored once, canonically, in rad/s (Hz is a display property only, :attr:`FRF.f_hz`, so no
computation can mix the two units). What was inferred is listed in :attr:`FRF.inferred`.

Accepted columns (a base name and a unit, see :func:`.frf_columns.classify`; every spelling of
:data:`FREQ_HZ_ALIASES` etc. matches):

- frequency: ``freq_hz`` (also ``frequency``, ``f``, ``Frequency (Hz)``, ``Hz``), in kHz
  (``f_khz``, ``Frequency (kHz)``) or ``omega_rad_s`` (also ``omega``, ``w``,
  ``Frequency (rad/s)``, ``rad/s``);
- response: ``mag_db`` + ``phase_deg``; ``mag`` (linear, also ``Magnitude (um/V)``) +
  ``phase_deg`` / ``phase_rad``; ``re`` + ``im``;
- optional ``coherence`` (0..1).

Phase may be wrapped to ±180° or unwrapped (the complex response does not care); rows need not
be sorted. An optional comment line ``# units: input=V, output=um`` records the physical units
(they travel into ``plant.json``). Every problem is an :class:`~fsmtune.errors.InputError` naming the file and, where it
applies, the row (1-based line in the file) and column.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

import warnings

from .._io import source_info
from ..errors import InputError
from ._csv import Table, read_table
from .frf_columns import (COHERENCE_ALIASES, FREQ_HZ_ALIASES, FREQ_RAD_ALIASES, IM_ALIASES,
                          MAG_DB_ALIASES, MAG_LIN_ALIASES, PHASE_DEG_ALIASES, PHASE_RAD_ALIASES,
                          RE_ALIASES, _check_nonzero, _coherence, _frequency_column,
                          _frequency_order, _response, _units_from_comments,
                          has_frequency_column)

__all__ = ["FRF", "read_frf", "load_frf_log", "frf_from_table", "example_frf_path", "synthetic_frf",
           "EXAMPLE_FRFS", "MIN_POINTS",
           "FREQ_HZ_ALIASES", "FREQ_RAD_ALIASES", "MAG_DB_ALIASES", "MAG_LIN_ALIASES",
           "PHASE_DEG_ALIASES", "PHASE_RAD_ALIASES", "RE_ALIASES", "IM_ALIASES",
           "COHERENCE_ALIASES"]

#: fewest usable frequency points (docs/formats.md#frf-csv): 4 real parameters need a margin of
#: data.
MIN_POINTS = 8

#: bundled example FRF logs (``fsmtune/data/examples/``): name -> file name.
EXAMPLE_FRFS = {
    # the paper's plant (docs/model.md#the-plant) + 1 ms delay + noise, made by
    # scripts/make_example_frf.py
    "paper": "paper_plant_frf.csv",
    # the real CubeSpec FSM, channel G11 (CC BY 4.0, see cubespec_fsm_LICENCE.txt)
    "cubespec": "cubespec_fsm_g11_frf.csv",
}


@dataclass(frozen=True, eq=False)
class FRF:
    """A measured frequency response, sorted by frequency.

    Attributes
    ----------
    w_rad_s : numpy.ndarray
        Angular frequencies in rad/s, strictly increasing, > 0 (the canonical axis).
    H : numpy.ndarray
        Complex response (output unit / input unit) at ``w_rad_s``.
    coherence : numpy.ndarray or None
        Magnitude-squared coherence in [0, 1] per point, when the log has it or it was estimated.
    source : dict or None
        ``{"file", "sha256"}`` of the file read (None for responses built in memory).
    summary : dict
        Which columns and units were used (``frequency``, ``response``, ``coherence``,
        ``ignored``, ``n_points``, and for estimated FRFs the method), for the human summary.
    input_unit, output_unit : str
        Units when known (``""`` otherwise).
    inferred : tuple of str
        What the reader inferred about the file, one phrase each (``"separator ';'"``,
        ``"decimal ','"``, ``"frequency in kHz"``, ``"magnitude linear"``, ``"skipped 3
        preamble lines"``, ``"index column dropped"`` ...); empty for a canonical file.
        Also in ``summary["inferred"]``.
    """

    w_rad_s: np.ndarray
    H: np.ndarray
    coherence: np.ndarray | None = None
    source: dict | None = None
    summary: dict = field(default_factory=dict)
    input_unit: str = ""
    output_unit: str = ""
    inferred: tuple = ()

    def __post_init__(self):
        w = np.array(self.w_rad_s, dtype=float)
        H = np.array(self.H, dtype=complex)
        if w.ndim != 1 or H.shape != w.shape:
            raise ValueError("w_rad_s and H must be 1-D arrays of the same length")
        if not (np.all(np.isfinite(w)) and np.all(np.isfinite(H))):
            raise ValueError("w_rad_s and H must be finite")
        if w.size and (w[0] <= 0 or np.any(np.diff(w) <= 0)):
            raise ValueError("w_rad_s must be positive and strictly increasing")
        w.setflags(write=False)
        H.setflags(write=False)
        object.__setattr__(self, "w_rad_s", w)
        object.__setattr__(self, "H", H)
        object.__setattr__(self, "inferred", tuple(self.inferred))
        if self.coherence is not None:
            c = np.array(self.coherence, dtype=float)
            if c.shape != w.shape:
                raise ValueError("coherence must have the same length as w_rad_s")
            c.setflags(write=False)
            object.__setattr__(self, "coherence", c)

    @property
    def f_hz(self) -> np.ndarray:
        """Frequencies in Hz (display only; computations use :attr:`w_rad_s`)."""
        return self.w_rad_s / (2.0 * np.pi)

    @property
    def n(self) -> int:
        return int(self.w_rad_s.size)

    def band(self, fmin_hz: float | None = None, fmax_hz: float | None = None) -> "FRF":
        """The points with ``fmin_hz <= f <= fmax_hz`` (either bound optional)."""
        m = np.ones(self.n, dtype=bool)
        if fmin_hz is not None:
            m &= self.f_hz >= fmin_hz
        if fmax_hz is not None:
            m &= self.f_hz <= fmax_hz
        return FRF(self.w_rad_s[m], self.H[m],
                   None if self.coherence is None else self.coherence[m], self.source,
                   dict(self.summary), self.input_unit, self.output_unit, self.inferred)

    def to_dict(self) -> dict:
        """JSON-ready form (frequencies in Hz and rad/s, ``re``/``im`` lists)."""
        return {"w_rad_s": self.w_rad_s.tolist(), "f_hz": self.f_hz.tolist(),
                "re": self.H.real.tolist(), "im": self.H.imag.tolist(),
                "coherence": None if self.coherence is None else self.coherence.tolist(),
                "source": self.source, "summary": self.summary,
                "units": {"input": self.input_unit, "output": self.output_unit}}

    @classmethod
    def from_dict(cls, d: dict) -> "FRF":
        units = d.get("units") or {}
        H = np.asarray(d["re"], dtype=float) + 1j * np.asarray(d["im"], dtype=float)
        summary = dict(d.get("summary") or {})
        return cls(np.asarray(d["w_rad_s"], dtype=float), H, d.get("coherence"),
                   d.get("source"), summary, units.get("input", ""),
                   units.get("output", ""), tuple(summary.get("inferred") or ()))

    def write_csv(self, path, comment: str = "") -> Path:
        """Write the canonical CSV form ``freq_hz,mag_db,phase_deg[,coherence]`` atomically.

        Phase is written unwrapped (continuous), which :func:`read_frf` accepts like wrapped phase.
        """
        from .._io import atomic_write_text

        lines = [f"# {c}".rstrip() for c in comment.splitlines()] if comment else []
        if self.input_unit or self.output_unit:
            lines.append(f"# units: input={self.input_unit}, output={self.output_unit}")
        cols = ["freq_hz", "mag_db", "phase_deg"] + (["coherence"] if self.coherence is not None else [])
        lines.append(",".join(cols))
        mag_db = 20.0 * np.log10(np.abs(self.H))
        ph = np.degrees(np.unwrap(np.angle(self.H)))
        for i in range(self.n):
            row = [f"{self.f_hz[i]:.9g}", f"{mag_db[i]:.9g}", f"{ph[i]:.9g}"]
            if self.coherence is not None:
                row.append(f"{self.coherence[i]:.6g}")
            lines.append(",".join(row))
        return atomic_write_text(path, "\n".join(lines) + "\n")


def example_frf_path(name: str = "paper") -> Path:
    """Path of the bundled example FRF log ``name``: ``'paper'`` or ``'cubespec'`` (see
    :data:`EXAMPLE_FRFS`); another name is a ``ValueError``."""
    if name not in EXAMPLE_FRFS:
        raise ValueError(f"unknown example {name!r}; choose one of {', '.join(EXAMPLE_FRFS)}")
    return Path(__file__).resolve().parent / "examples" / EXAMPLE_FRFS[name]


def synthetic_frf(model, f_hz, noise: float = 0.0, seed: int | None = 0) -> FRF:
    """FRF of a known model with multiplicative complex Gaussian noise (for tests and benchmarks).

    Parameters
    ----------
    model : object with ``freqresp(w_rad_s)``
        E.g. a :class:`~fsmtune.plant.PlantModel` or a ``PlantFit``.
    f_hz : array_like
        Frequencies in Hz (positive, increasing).
    noise : float
        Relative rms of the complex noise: ``H·(1 + noise·(n1 + j·n2)/√2)``, n1, n2 ~ N(0, 1);
        0.03 is "3 % complex noise".
    seed : int or None
        Seed of :func:`numpy.random.default_rng`.
    """
    w = 2 * np.pi * np.asarray(f_hz, dtype=float)
    H = np.asarray(model.freqresp(w), dtype=complex)
    if noise:
        rng = np.random.default_rng(seed)
        H = H * (1 + noise * (rng.standard_normal(w.size) + 1j * rng.standard_normal(w.size))
                 / np.sqrt(2))
    return FRF(w, H, summary={"method": "synthetic", "noise": noise, "seed": seed})


def frf_from_table(table: Table) -> FRF:
    """Interpret ``table``, an already-read :class:`~fsmtune.data._csv.Table`, as an FRF log.

    Returns
    -------
    FRF
        As :func:`read_frf`.

    Raises
    ------
    InputError
        Unknown header, missing half of a response pair, non-positive/duplicate frequencies
        (with row and column), zero magnitude, coherence outside [0, 1], too few points.
    """
    with warnings.catch_warnings(), np.errstate(all="ignore"):
        warnings.simplefilter("ignore")
        return _frf_from_table(table)


def _frf_from_table(table: Table) -> FRF:
    p = table.path
    cols = table.columns
    fcol, f, w, freq_unit, f_notes = _frequency_column(table)
    H, response, response_cols, r_notes, ratio_units = _response(table)
    _check_nonzero(table, H)
    coh, i_coh = _coherence(table)
    order = _frequency_order(table, f, w, fcol)
    ws = w[order]
    if ws.size < MIN_POINTS:
        raise InputError(p, f"only {ws.size} frequency points, need at least {MIN_POINTS}")
    sorted_in_file = bool(np.all(order == np.arange(order.size)))

    used = {fcol, *response_cols} | ({i_coh} if i_coh is not None else set())
    ignored = [c for j, c in enumerate(cols) if j not in used]
    summary = {"frequency": cols[fcol], "frequency_unit": freq_unit, "response": response,
               "coherence": cols[i_coh] if i_coh is not None else None,
               "ignored": ignored, "n_points": int(ws.size), "sorted_in_file": sorted_in_file,
               "method": "measured FRF"}
    notes = list(table.inferred) + list(f_notes) + list(r_notes)
    in_u, out_u = _units_from_comments(table.comments)
    if not (in_u or out_u) and ratio_units:
        in_u, out_u = ratio_units
        notes.append(f"units input={in_u}, output={out_u} from the header")
    if not sorted_in_file:
        notes.append("rows sorted by frequency")
    summary["inferred"] = notes
    return FRF(ws, H[order], None if coh is None else coh[order],
               source_info(p), summary, in_u, out_u, tuple(notes))


def read_frf(path) -> FRF:
    """Read an FRF log (CSV, docs/formats.md#frf-csv).

    Parameters
    ----------
    path : str or Path
        CSV file: a header row (after comment or preamble lines, or in the last comment line),
        then one row per frequency; the layout forms of docs/formats.md#csv-logs.

    Returns
    -------
    FRF
        Sorted by frequency, frequency in rad/s, ``summary`` naming the columns/units used,
        ``inferred`` what was inferred about the file.

    Raises
    ------
    InputError
        Missing, non-regular, oversized, unreadable, empty or binary file; header without
        data; non-numeric, empty, NaN, infinite or overflowing cells in a used column (row and
        column); unknown header or unit; missing phase column; non-positive, out-of-range or
        duplicate frequencies (row and column); fewer than :data:`MIN_POINTS` points.
    """
    return frf_from_table(read_table(path))


def _is_timeseries_header(table: Table) -> bool:
    from .timeseries import _roles

    return all(i is not None for i in _roles(table.columns))


def load_frf_log(path, **estimate_kw) -> FRF:
    """An FRF from either an FRF CSV or a time-domain ``time_s,input,output`` log.

    A log whose header has a frequency column is read by :func:`read_frf`; one with time, input
    and output columns (and no frequency column) is read by
    :func:`fsmtune.data.timeseries.read_timeseries` and its FRF estimated with coherence by
    :func:`fsmtune.data.frf_estimate.estimate_frf`.

    Parameters
    ----------
    path : str or Path
        The log (docs/formats.md#csv-logs).
    **estimate_kw
        Keywords ``estimate_kw`` passed to :func:`~fsmtune.data.frf_estimate.estimate_frf`
        (``method``, ``nperseg``) for a time-series log, where another name is a
        ``TypeError``; not used for an FRF log.

    Raises
    ------
    InputError
        As :func:`read_frf` / ``read_timeseries``; a header that is neither form lists both.
    """
    table = read_table(path)
    if not has_frequency_column(table) and _is_timeseries_header(table):
        from .frf_estimate import estimate_frf
        from .timeseries import timeseries_from_table

        return estimate_frf(timeseries_from_table(table), **estimate_kw)
    try:
        return frf_from_table(table)
    except InputError as exc:
        if exc.message.startswith("no frequency column"):
            raise InputError(table.path, "unrecognised header: expected an FRF log (freq_hz or "
                                         "omega_rad_s + mag_db/phase_deg, mag/phase or re/im) "
                                         "or a time-series log (time_s, input, output); header "
                                         "has " + ", ".join(map(str, table.columns))) from None
        raise
