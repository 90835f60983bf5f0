"""Column matching of an FRF log (docs/formats.md#frf-csv) for
:func:`fsmtune.data.frf.frf_from_table`: which header is the frequency, which the response
pair and the coherence, and the checks of their values. Headers are matched case- and
space-insensitively against the ``*_ALIASES`` tuples; every problem is an
:class:`~fsmtune.errors.InputError` naming the file and, where it applies, the row (1-based
line in the file) and column.
"""
from __future__ import annotations

import numpy as np

from ..errors import InputError
from ._csv import Table

__all__ = ["FREQ_HZ_ALIASES", "FREQ_RAD_ALIASES", "MAG_DB_ALIASES", "MAG_LIN_ALIASES",
           "PHASE_DEG_ALIASES", "PHASE_RAD_ALIASES", "RE_ALIASES", "IM_ALIASES",
           "COHERENCE_ALIASES"]

FREQ_HZ_ALIASES = ("freq_hz", "frequency", "f", "Frequency (Hz)", "Hz", "freq", "f_hz",
                   "frequency_hz", "freq (Hz)", "frequency [Hz]", "freq [Hz]")
FREQ_RAD_ALIASES = ("omega_rad_s", "omega", "w", "Frequency (rad/s)", "rad/s", "w_rad_s",
                    "omega (rad/s)", "frequency [rad/s]", "omega [rad/s]")
MAG_DB_ALIASES = ("mag_db", "magnitude_db", "Magnitude (dB)", "gain_db", "dB", "mag (dB)",
                  "magnitude [dB]", "mag [dB]", "amplitude_db")
MAG_LIN_ALIASES = ("mag", "magnitude", "gain", "abs", "mag_lin", "amplitude")
PHASE_DEG_ALIASES = ("phase_deg", "Phase (deg)", "phase [deg]", "phase(°)", "phase_degrees",
                     "deg")
PHASE_RAD_ALIASES = ("phase_rad", "Phase (rad)", "phase [rad]", "rad")
RE_ALIASES = ("re", "real", "Re(H)", "h_re", "re_h")
IM_ALIASES = ("im", "imag", "Im(H)", "h_im", "im_h")
COHERENCE_ALIASES = ("coherence", "coh", "gamma2", "coherence2")
#: phase headers whose unit is not stated: refused rather than guessed.
_PHASE_AMBIGUOUS = ("phase", "angle", "arg")


def _col(table: Table, aliases) -> int | None:
    """Index of the column of ``table`` named by one of ``aliases`` (None when absent)."""
    return table.find(*aliases)


def _frequency_column(table: Table):
    """``(index, values as written, w in rad/s, unit)`` of the one frequency column."""
    p, cols = table.path, table.columns
    i_hz, i_rad = _col(table, FREQ_HZ_ALIASES), _col(table, FREQ_RAD_ALIASES)
    if i_hz is not None and i_rad is not None:
        raise InputError(p, f"two frequency columns ({cols[i_hz]!r} and {cols[i_rad]!r}); keep one")
    if i_hz is None and i_rad is None:
        raise InputError(p, "no frequency column: expected freq_hz (or frequency, f, "
                            "'Frequency (Hz)', Hz) or omega_rad_s; header has "
                            + ", ".join(cols))
    fcol = i_hz if i_hz is not None else i_rad
    f = table.column(fcol)
    w = f * 2.0 * np.pi if i_hz is not None else f.copy()
    freq_unit = "Hz" if i_hz is not None else "rad/s"
    return fcol, f, w, freq_unit


def _response(table: Table):
    """``(H, summary of the response columns, indices of the columns used)`` from the one
    response form of the header: magnitude + phase, or re + im."""
    p, cols = table.path, table.columns
    i_db, i_mag = _col(table, MAG_DB_ALIASES), _col(table, MAG_LIN_ALIASES)
    i_pd, i_pr = _col(table, PHASE_DEG_ALIASES), _col(table, PHASE_RAD_ALIASES)
    i_re, i_im = _col(table, RE_ALIASES), _col(table, IM_ALIASES)
    i_pa = _col(table, _PHASE_AMBIGUOUS)
    has_mag = i_db is not None or i_mag is not None
    has_reim = i_re is not None or i_im is not None
    if has_mag and has_reim:
        raise InputError(p, "both a magnitude/phase pair and re/im columns; keep one response form")
    if i_db is not None and i_mag is not None:
        raise InputError(p, f"two magnitude columns ({cols[i_db]!r} and {cols[i_mag]!r}); keep one")
    if i_pd is not None and i_pr is not None:
        raise InputError(p, f"two phase columns ({cols[i_pd]!r} and {cols[i_pr]!r}); keep one")
    if has_mag:
        return _mag_phase(table, i_db, i_mag, i_pd, i_pr, i_pa)
    if has_reim:
        return _re_im(table, i_re, i_im)
    if i_pd is not None or i_pr is not None or i_pa is not None:
        raise InputError(p, "phase column but no magnitude column (mag_db or mag)")
    raise InputError(p, "no response columns: expected mag_db + phase_deg, mag + "
                        "phase_deg/phase_rad, or re + im; header has " + ", ".join(cols))


def _mag_phase(table: Table, i_db, i_mag, i_pd, i_pr, i_pa):
    """The response of a magnitude (dB or linear) + phase (deg or rad) pair, as
    :func:`_response`."""
    p, cols = table.path, table.columns
    mcol = i_db if i_db is not None else i_mag
    if i_pd is None and i_pr is None:
        if i_pa is not None:
            raise InputError(p, "phase unit not stated: name the column phase_deg or "
                                "phase_rad", column=cols[i_pa])
        raise InputError(p, f"magnitude column {cols[mcol]!r} but no phase column "
                            "(phase_deg or phase_rad)")
    pcol = i_pd if i_pd is not None else i_pr
    m = table.column(mcol)
    if i_db is not None:
        mag = 10.0 ** (m / 20.0)
        mag_unit = "dB"
    else:
        bad = np.flatnonzero(m <= 0)
        if bad.size:
            r = int(bad[0])
            raise InputError(p, f"linear magnitude must be > 0, got {m[r]:g}",
                             row=int(table.lines[r]), column=cols[mcol])
        mag = m
        mag_unit = "linear"
    ph = table.column(pcol)
    ph_rad = np.radians(ph) if i_pd is not None else ph
    phase_unit = "deg" if i_pd is not None else "rad"
    wrapped = bool(np.all(np.abs(ph_rad) <= np.pi + 1e-9))
    H = mag * np.exp(1j * ph_rad)
    response = {"form": "magnitude/phase", "magnitude": cols[mcol], "magnitude_unit": mag_unit,
                "phase": cols[pcol], "phase_unit": phase_unit,
                "phase_wrapped": wrapped}
    if not np.all(np.isfinite(mag)):
        r = int(np.flatnonzero(~np.isfinite(mag))[0])
        raise InputError(p, "magnitude overflows", row=int(table.lines[r]), column=cols[mcol])
    return H, response, (mcol, pcol)


def _re_im(table: Table, i_re, i_im):
    """The response of a re + im pair (both needed), as :func:`_response`."""
    p, cols = table.path, table.columns
    if i_re is None or i_im is None:
        have = cols[i_re if i_re is not None else i_im]
        raise InputError(p, f"column {have!r} needs its partner ({'im' if i_im is None else 're'})")
    H = table.column(i_re) + 1j * table.column(i_im)
    response = {"form": "re/im", "re": cols[i_re], "im": cols[i_im]}
    return H, response, (i_re, i_im)


def _check_nonzero(table: Table, H) -> None:
    """Refuse a response that is exactly zero at some row (its logarithm is undefined)."""
    zero = np.flatnonzero(np.abs(H) == 0)
    if zero.size:
        r = int(zero[0])
        raise InputError(table.path, "response is exactly zero (its logarithm is undefined)",
                         row=int(table.lines[r]))


def _coherence(table: Table):
    """``(values, index)`` of the optional coherence column, each value in [0, 1];
    ``(None, None)`` without one."""
    i_coh = _col(table, COHERENCE_ALIASES)
    if i_coh is None:
        return None, None
    coh = table.column(i_coh)
    bad = np.flatnonzero((coh < 0) | (coh > 1))
    if bad.size:
        r = int(bad[0])
        raise InputError(table.path, f"coherence must be in [0, 1], got {coh[r]:g}",
                         row=int(table.lines[r]), column=table.columns[i_coh])
    return coh, i_coh


def _frequency_order(table: Table, f, w, fcol):
    """The (stable) sorting order of the frequencies ``w`` after checking that the values
    ``f`` of column ``fcol`` are positive and distinct."""
    p, cols = table.path, table.columns
    bad = np.flatnonzero(f <= 0)
    if bad.size:
        r = int(bad[0])
        raise InputError(p, f"frequency must be > 0, got {f[r]:g}", row=int(table.lines[r]),
                         column=cols[fcol])
    order = np.argsort(w, kind="stable")
    ws = w[order]
    dup = np.flatnonzero(np.diff(ws) == 0)
    if dup.size:
        a, b = order[dup[0]], order[dup[0] + 1]
        raise InputError(p, f"duplicate frequency {f[b]:g} (also on line {int(table.lines[a])})",
                         row=int(table.lines[b]), column=cols[fcol])
    return order


def _units_from_comments(comments) -> tuple[str, str]:
    """``# units: input=V, output=um`` -> ("V", "um"); ("", "") when absent."""
    units = {"input": "", "output": ""}
    for c in comments:
        key, _, rest = c.partition(":")
        if key.strip().lower() != "units":
            continue
        for part in rest.replace(";", ",").split(","):
            name, _, val = part.partition("=")
            if name.strip().lower() in units and val.strip():
                units[name.strip().lower()] = val.strip()
    return units["input"], units["output"]
