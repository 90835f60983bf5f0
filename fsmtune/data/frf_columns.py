"""Column matching of an FRF log (docs/formats.md#frf-csv) for
:func:`fsmtune.data.frf.frf_from_table`: which header is the frequency, which the response
pair and the coherence, and the checks of their values.

A header is read as a base name and a unit (:func:`classify`): ``Gain [dB]``, ``f_khz``,
``Magnitude (um/V)``, ``Phase/deg`` and the ``*_ALIASES`` spellings all match, case, spaces,
``_`` and ``-`` aside. The unit decides the scale: Hz, kHz or rad/s; dB or linear; degrees, or
radians only when the header says rad. Every problem is an :class:`~fsmtune.errors.InputError`
naming the file and, where it applies, the row (1-based line in the file) and column.
"""
from __future__ import annotations

import re

import numpy as np

from ..errors import InputError
from ..validate import LIMITS, number
from ._csv import Table, _base_key, name_unit_candidates, unit_key

__all__ = ["FREQ_HZ_ALIASES", "FREQ_RAD_ALIASES", "MAG_DB_ALIASES", "MAG_LIN_ALIASES",
           "PHASE_DEG_ALIASES", "PHASE_RAD_ALIASES", "RE_ALIASES", "IM_ALIASES",
           "COHERENCE_ALIASES", "classify", "has_frequency_column"]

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

#: base names (compared via ``_csv.name_unit_candidates``: case, spaces, ``_`` and ``-``
#: ignored) of each column role; a unit may follow in brackets, after ``/`` or ``in``, or as a
#: ``_unit`` suffix (docs/formats.md#frf-csv)
FREQ_BASES = {"f": "hz", "freq": "hz", "frequency": "hz", "frequenz": "hz", "omega": "rad/s",
              "w": "rad/s", "ω": "rad/s", "angularfrequency": "rad/s"}
MAG_BASES = ("mag", "magnitude", "gain", "amplitude", "abs", "ampl", "amp", "|h|", "|g|",
             "modulus", "betrag")
PHASE_BASES = ("phase", "angle", "arg", "phi", "φ", "phase angle")
RE_BASES = ("re", "real", "realpart", "hre", "reh", "gre", "reg")
IM_BASES = ("im", "imag", "imaginary", "imagpart", "imaginarypart", "him", "imh", "gim", "img")
COHERENCE_BASES = ("coherence", "coh", "gamma2", "coherence2", "γ²", "γ2", "gamma^2", "msc")
#: headers that are a bare unit: the role follows from the unit
_BARE_UNITS = {"hz": "freq", "khz": "freq", "rad/s": "freq", "db": "mag", "deg": "phase",
               "°": "phase", "rad": "phase"}
_ROLES = {_base_key(b): role for bases, role in
          ((MAG_BASES, "mag"), (PHASE_BASES, "phase"), (RE_BASES, "re"), (IM_BASES, "im"),
           (COHERENCE_BASES, "coh"), (FREQ_BASES, "freq")) for b in bases}
_FREQ_UNITS = {"hz": ("Hz", 2.0 * np.pi), "khz": ("kHz", 2.0e3 * np.pi), "rad/s": ("rad/s", 1.0)}
_PHASE_UNITS = {"deg": "deg", "°": "deg", "degree": "deg", "degrees": "deg", "deg.": "deg",
                "rad": "rad", "radian": "rad", "radians": "rad"}
_LINEAR_UNITS = ("", "lin", "linear", "abs", "absolute", "-", "1", "ratio", "v/v")
_RATIO_RE = re.compile(r"^(?P<out>[a-z°%]{1,8})/(?P<inp>[a-z°%]{1,8})$")


def classify(header):
    """``(role, unit key, unit as written)`` of the FRF column header ``header``, or None for
    a column that is not an FRF quantity. Roles: ``freq``, ``mag``, ``phase``, ``re``, ``im``, ``coh``;
    the unit key is that of :func:`~fsmtune.data._csv.unit_key` (``""`` when none is given;
    a frequency named ``omega``/``w`` defaults to ``rad/s``, one named ``f``/``freq`` to
    ``hz``)."""
    if not isinstance(header, str):
        return None
    for base, unit in name_unit_candidates(header):
        if not unit and base in _BARE_UNITS:
            return _BARE_UNITS[base], base, header.strip()
        role = _ROLES.get(base)
        if role is None:
            continue
        key = unit_key(unit)
        if role == "freq" and not key:
            key = FREQ_BASES[base]
        return role, key, unit
    return None


def _found(table: Table) -> dict:
    """``{role: [(column index, unit key, unit text), ...]}`` of the table's FRF columns."""
    found = {r: [] for r in ("freq", "mag", "phase", "re", "im", "coh")}
    for j, name in enumerate(table.columns):
        c = classify(name)
        if c is not None:
            found[c[0]].append((j, c[1], c[2]))
    return found


def has_frequency_column(table: Table) -> bool:
    """Whether the header of ``table`` (a :class:`~fsmtune.data._csv.Table`) has a frequency column (an FRF rather than a
    time-series log)."""
    return bool(_found(table)["freq"])


def _frequency_column(table: Table):
    """``(index, values as written, w in rad/s, unit, notes)`` of the one frequency column."""
    p, cols = table.path, table.columns
    fs = _found(table)["freq"]
    if len(fs) > 1:
        raise InputError(p, f"two frequency columns ({cols[fs[0][0]]!r} and {cols[fs[1][0]]!r}); "
                            "keep one")
    if not fs:
        raise InputError(p, "no frequency column: expected freq_hz (or frequency, f, "
                            "'Frequency (Hz)', Hz, 'Frequency (kHz)') or omega_rad_s; header "
                            "has " + ", ".join(map(str, cols)))
    fcol, key, text = fs[0]
    if key not in _FREQ_UNITS:
        raise InputError(p, f"frequency unit {text!r} not understood (use Hz, kHz or rad/s)",
                         column=cols[fcol])
    unit, to_rad_s = _FREQ_UNITS[key]
    f = table.column(fcol)
    notes = ("frequency in kHz",) if unit == "kHz" else ()
    return fcol, f, f * to_rad_s, unit, notes


def _response(table: Table):
    """``(H, summary of the response columns, indices of the columns used, notes, units)``
    from the one response form of the header: magnitude + phase, or re + im; ``units`` is
    ``(input, output)`` when a column's unit is a ratio such as ``um/V``, else None."""
    p, cols = table.path, table.columns
    found = _found(table)
    mags, phases, res, ims = found["mag"], found["phase"], found["re"], found["im"]
    has_mag, has_reim = bool(mags), bool(res or ims)
    if has_mag and has_reim:
        raise InputError(p, "both a magnitude/phase pair and re/im columns; keep one response form")
    if len(mags) > 1:
        raise InputError(p, f"two magnitude columns ({cols[mags[0][0]]!r} and "
                            f"{cols[mags[1][0]]!r}); keep one")
    stated = [c for c in phases if c[1] in _PHASE_UNITS]
    if len(stated) > 1:
        raise InputError(p, f"two phase columns ({cols[stated[0][0]]!r} and "
                            f"{cols[stated[1][0]]!r}); keep one")
    if has_mag:
        return _mag_phase(table, mags[0], stated, phases)
    if has_reim:
        return _re_im(table, res, ims)
    if phases:
        raise InputError(p, "phase column but no magnitude column (mag_db or mag)")
    raise InputError(p, "no response columns: expected mag_db + phase_deg, mag + "
                        "phase_deg/phase_rad, or re + im; header has " + ", ".join(map(str, cols)))


def _ratio_units(key: str, text: str):
    """``(input, output)`` of a ratio unit such as ``um/V`` (as written), else None."""
    m = _RATIO_RE.match(key)
    if not m or key == "v/v":
        return None
    out, _, inp = text.strip().strip("()[]").partition("/")
    return inp.strip(), out.strip()


def _mag_phase(table: Table, mag, stated, phases):
    """The response of a magnitude (dB or linear) + phase (deg or rad) pair, as
    :func:`_response`."""
    p, cols = table.path, table.columns
    mcol, mkey, mtext = mag
    if not stated:
        odd = [c for c in phases if c[1]]
        if odd:
            raise InputError(p, f"phase unit {odd[0][2]!r} not understood (use deg or rad)",
                             column=cols[odd[0][0]])
        if phases:
            raise InputError(p, "phase unit not stated: name the column phase_deg or "
                                "phase_rad (or 'Phase (deg)')", column=cols[phases[0][0]])
        raise InputError(p, f"magnitude column {cols[mcol]!r} but no phase column "
                            "(phase_deg or phase_rad)")
    pcol, pkey, _ = stated[0]
    if mkey == "db":
        mag_unit = "dB"
    elif mkey in _LINEAR_UNITS or _RATIO_RE.match(mkey):
        mag_unit = "linear"
    else:
        raise InputError(p, f"magnitude unit {mtext!r} not understood (use dB, or a linear "
                            "ratio such as um/V)", column=cols[mcol])
    m = table.column(mcol)
    if mag_unit == "dB":
        mag = 10.0 ** (m / 20.0)
    else:
        bad = np.flatnonzero(m <= 0)
        if bad.size:
            r = int(bad[0])
            raise InputError(p, f"linear magnitude must be > 0, got {m[r]:g} (a magnitude in dB "
                                "needs dB in its header, e.g. mag_db)",
                             row=table.line(r), column=cols[mcol])
        mag = m
    if not np.all(np.isfinite(mag)):
        r = int(np.flatnonzero(~np.isfinite(mag))[0])
        raise InputError(p, "magnitude overflows", row=table.line(r), column=cols[mcol])
    ph = table.column(pcol)
    phase_unit = _PHASE_UNITS[pkey]
    ph_rad = np.radians(ph) if phase_unit == "deg" else ph
    wrapped = bool(np.all(np.abs(ph_rad) <= np.pi + 1e-9))
    H = mag * np.exp(1j * ph_rad)
    response = {"form": "magnitude/phase", "magnitude": cols[mcol], "magnitude_unit": mag_unit,
                "phase": cols[pcol], "phase_unit": phase_unit,
                "phase_wrapped": wrapped}
    shown = f" ({mtext})" if mkey not in _LINEAR_UNITS else ""
    notes = (f"magnitude linear{shown}" if mag_unit == "linear" else "",
             "phase in rad" if phase_unit == "rad" else "")
    return (H, response, (mcol, pcol), tuple(n for n in notes if n),
            _ratio_units(mkey, mtext))


def _re_im(table: Table, res, ims):
    """The response of a re + im pair (both needed), as :func:`_response`."""
    p, cols = table.path, table.columns
    if not res or not ims:
        have = cols[(res or ims)[0][0]]
        raise InputError(p, f"column {have!r} needs its partner ({'im' if not ims else 're'})")
    for group, what in ((res, "real"), (ims, "imaginary")):
        if len(group) > 1:
            raise InputError(p, f"two {what}-part columns ({cols[group[0][0]]!r} and "
                                f"{cols[group[1][0]]!r}); keep one")
    i_re, i_im = res[0][0], ims[0][0]
    H = table.column(i_re) + 1j * table.column(i_im)
    big = np.flatnonzero(~np.isfinite(np.abs(H)))
    if big.size:
        raise InputError(p, "response magnitude overflows", row=table.line(int(big[0])))
    response = {"form": "re/im", "re": cols[i_re], "im": cols[i_im]}
    return H, response, (i_re, i_im), (), _ratio_units(res[0][1], res[0][2])


def _check_nonzero(table: Table, H) -> None:
    """Refuse a response that is exactly zero at some row (its logarithm is undefined)."""
    zero = np.flatnonzero(np.abs(H) == 0)
    if zero.size:
        r = int(zero[0])
        raise InputError(table.path, "response is exactly zero (its logarithm is undefined)",
                         row=table.line(r))


def _coherence(table: Table):
    """``(values, index)`` of the optional coherence column, each value in [0, 1];
    ``(None, None)`` without one."""
    found = _found(table)["coh"]
    if not found:
        return None, None
    i_coh = found[0][0]
    coh = table.column(i_coh)
    bad = np.flatnonzero((coh < 0) | (coh > 1))
    if bad.size:
        r = int(bad[0])
        raise InputError(table.path, f"coherence must be in [0, 1], got {coh[r]:g}",
                         row=table.line(r), column=table.columns[i_coh])
    return coh, i_coh


def _frequency_order(table: Table, f, w, fcol):
    """The (stable) sorting order of the frequencies ``w`` after checking that the values
    ``f`` of column ``fcol`` are positive and distinct."""
    p, cols = table.path, table.columns
    bad = np.flatnonzero(f <= 0)
    if bad.size:
        r = int(bad[0])
        raise InputError(p, f"frequency must be > 0, got {f[r]:g}", row=table.line(r),
                         column=cols[fcol])
    hi = LIMITS["freq_hz"][1]
    big = np.flatnonzero(w / (2.0 * np.pi) > hi)
    if big.size:
        r = int(big[0])
        try:
            number(float(w[r] / (2.0 * np.pi)), path=p, key="frequency (Hz)", lo=0.0, hi=hi,
                   lo_open=True, row=table.line(r))
        except InputError as exc:
            raise InputError(p, exc.message, row=exc.row, column=cols[fcol]) from None
    order = np.argsort(w, kind="stable")
    ws = w[order]
    dup = np.flatnonzero(np.diff(ws) == 0)
    if dup.size:
        a, b = order[dup[0]], order[dup[0] + 1]
        raise InputError(p, f"duplicate frequency {f[b]:g} (also on line {table.line(int(a))})",
                         row=table.line(int(b)), column=cols[fcol])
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
