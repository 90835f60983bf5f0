"""The CSV readers on the layouts a lab's tools write (tests/data/realistic, synthetic files of a
known plant and a known signal), and on hostile input: every file is read to the known numbers
with what was inferred stated, or refused with one InputError naming the file, row and column."""
import math
import os
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fsmtune.data import _csv
from fsmtune.data.frf import MIN_POINTS, load_frf_log, read_frf
from fsmtune.data.timeseries import read_columns, read_timeseries
from fsmtune.errors import InputError
from fsmtune.plant import PlantModel
from fsmtune.validate import LIMITS

DATA = Path(__file__).resolve().parent / "data" / "realistic"
TRUTH = PlantModel(-2.0, 2 * np.pi * 300, 0.3, 0.8e-3)
F_HZ = np.geomspace(10, 3000, 24)
H_TRUE = TRUTH.freqresp(2 * np.pi * F_HZ)
T = np.arange(40) * 1e-3
U = 2 * np.sin(2 * np.pi * 5 * T)
Y = 3 * U + 1

# file -> phrases its inferred note must contain
FRF_FILES = {
    "pandas_index.csv": ["index column dropped"],
    "savetxt_comment_header.csv": ["header read from comment line 1"],
    "bode_analyser.csv": ["skipped 3 preamble lines", "separator ';'"],
    "magnitude_um_per_v.csv": ["magnitude linear (um/V)", "units input=V, output=um"],
    "magnitude_linear.csv": ["magnitude linear"],
    "extra_text_columns.csv": [],
    "unit_row.csv": ["unit row (line 2) merged into the header"],
    "decimal_comma.csv": ["separator ';'", "decimal ','"],
    "percent_comments.csv": ["'%' comment lines skipped"],
    "preamble.csv": ["skipped 3 preamble lines"],
    "utf16_bom.csv": ["encoding UTF-16", "separator tab"],
    "utf8_bom.csv": ["UTF-8 BOM dropped"],
    "frequency_khz.csv": ["frequency in kHz"],
    "f_khz.csv": ["frequency in kHz"],
    "phase_radians.csv": ["phase in rad"],
    "re_im_units.csv": [],
    "r_write_csv.csv": ["index column dropped"],
    "cp1252_degree.csv": ["encoding Windows-1252", "decimal ','"],
}
TS_FILES = {
    "ts_time_seconds.csv": [],
    "ts_time_ms.csv": ["separator tab", "time in ms"],
    "ts_timestamp.csv": ["'timestamp' taken as s since the first sample"],
    "ts_iso_timestamp.csv": ["time from date-times"],
    "ts_vin_vout.csv": ["input 'Vin', output 'Vout'"],
    "ts_command_response.csv": ["decimal ','", "input 'command', output 'response'",
                                "ignored column status"],
}


def test_realistic_folder_is_synthetic_and_complete():
    readme = (DATA / "README.md").read_text()
    assert "synthetic" in readme
    assert {p.name for p in DATA.glob("*.csv")} == set(FRF_FILES) | set(TS_FILES)


@pytest.mark.parametrize("name", list(FRF_FILES))
def test_realistic_frf_reads_the_known_response(name):
    frf = read_frf(DATA / name)
    np.testing.assert_allclose(frf.f_hz, F_HZ, rtol=1e-9)
    np.testing.assert_allclose(frf.H, H_TRUE, rtol=1e-8)
    for phrase in FRF_FILES[name]:
        assert phrase in ", ".join(frf.inferred), (name, frf.inferred)
    assert frf.summary["inferred"] == list(frf.inferred)
    if not FRF_FILES[name]:
        assert frf.inferred == ()  # nothing was guessed: the note must not invent


def test_realistic_frf_details():
    assert read_frf(DATA / "extra_text_columns.csv").summary["ignored"] == ["status", "note"]
    assert read_frf(DATA / "frequency_khz.csv").summary["frequency_unit"] == "kHz"
    frf = read_frf(DATA / "re_im_units.csv")
    assert (frf.input_unit, frf.output_unit) == ("V", "um")
    um = read_frf(DATA / "magnitude_um_per_v.csv")
    assert (um.input_unit, um.output_unit) == ("V", "um")
    assert um.summary["response"]["magnitude_unit"] == "linear"
    bode = read_frf(DATA / "bode_analyser.csv")
    assert bode.summary["response"]["phase"] == "Phase [°]"
    assert any("Bode Analyzer" in c for c in _csv.read_table(DATA / "bode_analyser.csv").comments)


@pytest.mark.parametrize("name", list(TS_FILES))
def test_realistic_timeseries_reads_the_known_signal(name):
    ts = read_timeseries(DATA / name)
    np.testing.assert_allclose(ts.time_s, T, atol=1e-12)
    np.testing.assert_allclose(ts.input, U, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(ts.output, Y, rtol=1e-9, atol=1e-12)
    assert ts.dt_s == pytest.approx(1e-3, rel=1e-6)
    for phrase in TS_FILES[name]:
        assert phrase in ", ".join(ts.inferred), (name, ts.inferred)
    if not TS_FILES[name]:
        assert ts.inferred == ()


def test_realistic_timeseries_units_and_load_frf_log(tmp_path):
    ts = read_timeseries(DATA / "ts_time_seconds.csv")
    assert (ts.input_unit, ts.output_unit) == ("V", "um")
    # a multisine log in a decimal-comma layout through load_frf_log: the FRF is estimated
    # (gain 3 at every excited bin) and keeps the reader's notes
    k = np.arange(512)
    u = sum(np.sin(2 * np.pi * b * k / 64 + b) for b in range(1, 21))
    lines = ["Zeit (ms);Vin;Vout"] + [f"{a:.6f};{b:.12f};{3 * b + 1:.12f}".replace(".", ",")
                                      for a, b in zip(k * 0.5, u)]
    p = tmp_path / "multisine.csv"
    p.write_text("\n".join(lines) + "\n")
    frf = load_frf_log(p)
    assert frf.summary["method"] == "period averaging" and frf.n == 20
    np.testing.assert_allclose(frf.H, 3.0, rtol=1e-8)
    np.testing.assert_allclose(frf.f_hz, np.arange(1, 21) * 2000 / 64, rtol=1e-9)
    for phrase in ("separator ';'", "decimal ','", "time in ms", "input 'Vin', output 'Vout'"):
        assert phrase in frf.inferred


# ----------------------------------------------------------------------------- hostile input

def _frf_rows(n=12, fmt="{:.6g}"):
    f = np.geomspace(10, 1000, n)
    h = TRUTH.freqresp(2 * np.pi * f)
    return [",".join(fmt.format(v) for v in (a, 20 * np.log10(abs(b)), np.degrees(np.angle(b))))
            for a, b in zip(f, h)]


def _frf_text(rows, header="freq_hz,mag_db,phase_deg"):
    return header + "\n" + "\n".join(rows) + "\n"


def _with_row(k, row):
    rows = _frf_rows()
    rows[k] = row
    return _frf_text(rows)


HOSTILE = {
    # name: (content, message part, row, column)
    "nan_cell": (_with_row(3, "20,nan,-10"), "non-finite value 'nan'", 5, "mag_db"),
    "inf_cell": (_with_row(4, "20,1,-inf"), "non-finite value '-inf'", 6, "phase_deg"),
    "overflowing_number": (_with_row(2, "1e999,1,1"), "number too large", 4, "freq_hz"),
    "overflowing_db": (_with_row(2, "25,1e300,1"), "magnitude overflows", 4, "mag_db"),
    "frequency_beyond_limit": (_with_row(5, "1e300,1,1"), "out of range", 7, "freq_hz"),
    "non_numeric_required": (_with_row(6, "30,abc,1"), "not a number: 'abc'", 8, "mag_db"),
    "empty_required_cell": (_with_row(6, "30,,1"), "empty value", 8, "mag_db"),
    "long_row": (_with_row(1, "30,1,1,7"), "expected 3 fields, found 4", 3, None),
    "long_first_row": (_with_row(0, "30,1,1,,2"), "expected 3 fields, found 5", 2, None),
    "short_row": (_with_row(1, "30,1"), "expected 3 fields, found 2", 3, None),
    "duplicate_frequency": (_frf_text(_frf_rows() + [_frf_rows()[2]]), "duplicate frequency",
                            14, "freq_hz"),
    "too_few_rows": (_frf_text(_frf_rows()[:MIN_POINTS - 1]), f"need at least {MIN_POINTS}",
                     None, None),
    "empty_file": ("", "empty file", None, None),
    "blank_file": ("\n  \n\t\n", "empty file", None, None),
    "header_only": ("freq_hz,mag_db,phase_deg\n", "no data rows", None, None),
    "no_header": ("\n".join(_frf_rows()) + "\n", "no header row", 1, None),
    "unbalanced_quote": (_with_row(3, '20,"1,1'), "unbalanced quote", 5, None),
    "bool_cell": (_with_row(3, "20,True,1"), "not a number: 'True'", 5, "mag_db"),
    "phase_unit_unknown": (_frf_text(_frf_rows(), "freq_hz,mag_db,phase (grad)"),
                           "phase unit 'grad' not understood", None, "phase (grad)"),
    "frequency_unit_unknown": (_frf_text(_frf_rows(), "f (MHz),mag_db,phase_deg"),
                               "frequency unit 'MHz' not understood", None, "f (MHz)"),
    "magnitude_unit_unknown": (_frf_text(_frf_rows(), "freq_hz,gain (dBV),phase_deg"),
                               "magnitude unit 'dBV' not understood", None, "gain (dBV)"),
    "negative_linear_magnitude_hint": (_frf_text([f"{10 + i},{-1 - i},0" for i in range(10)],
                                                 "freq_hz,magnitude,phase_deg"),
                                       "needs dB in its header", 2, "magnitude"),
    "binary_garbage": (np.random.default_rng(7).bytes(4096), "binary data", None, None),
    "binary_without_nul": (bytes(b for b in np.random.default_rng(8).bytes(8192) if b),
                           "", None, None),
    "cp1252_in_data_rows": (b"freq_hz,mag_db,phase_deg\n" + b"\n".join(
        r.encode() + b",\xe9" for r in _frf_rows()), "not UTF-8 text", None, None),
    "huge_re_im": (_frf_text([f"{10 + i},1.7e308,1.7e308" for i in range(10)], "freq_hz,re,im"),
                   "response magnitude overflows", 2, None),
    "quoted_newline": (_frf_text([r + (',"a\nb"' if i == 5 else ",ok") for i, r in enumerate(_frf_rows())],
                                 "freq_hz,mag_db,phase_deg,note"),
                       "quoted field spans several lines", None, None),
    "mixed_line_ends_row_number": ("freq_hz,mag_db,phase_deg\r\n" + "\r".join(_frf_rows()[:4])
                                   + "\r\n20,x,1\r\n" + "\r\n".join(_frf_rows()[4:]),
                                   "not a number: 'x'", 6, "mag_db"),
    "header_one_name_short": (_frf_text([r + ",ok" for r in _frf_rows()]), "header has 3 fields "
                              "but the data rows have 4; name every column", 2, None),
    "very_long_line": ("freq_hz,mag_db,phase_deg\n" + "1" * (_csv.MAX_LINE_CHARS + 5) + "\n",
                       "line longer than", 2, None),
}


def _write(tmp_path, name, content):
    p = tmp_path / f"{name}.csv"
    (p.write_bytes if isinstance(content, bytes) else p.write_text)(content)
    return p


@pytest.mark.parametrize("case", list(HOSTILE))
def test_hostile_frf_is_one_input_error(tmp_path, case):
    content, what, row, col = HOSTILE[case]
    p = _write(tmp_path, case, content)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        with pytest.raises(InputError) as ei:
            read_frf(p)
    assert caught == []  # no numpy/pandas warning escapes the reader
    e = ei.value
    assert str(e).startswith(str(p)) and "\n" not in str(e)
    assert what in e.message
    assert e.row == row
    assert e.column == col


def test_file_over_the_size_limit_is_refused_without_reading(tmp_path, monkeypatch):
    p = tmp_path / "big.csv"
    with open(p, "wb") as fh:  # sparse: no disk used
        fh.truncate(LIMITS["file_bytes"][1] + 1)

    def no_open(*a, **k):
        raise AssertionError("the reader opened an oversized file")

    monkeypatch.setattr(_csv, "open", no_open, raising=False)
    with pytest.raises(InputError, match="larger than the limit"):
        read_frf(p)
    monkeypatch.setitem(LIMITS, "file_bytes", (0, 100))
    q = _write(tmp_path, "small", _frf_text(_frf_rows()))
    with pytest.raises(InputError, match="limit of 100 bytes"):
        read_timeseries(q)


@pytest.mark.skipif(not os.path.exists("/dev/zero"), reason="needs /dev/zero")
def test_non_regular_files_are_refused_without_reading(tmp_path, monkeypatch):
    link = tmp_path / "zero.csv"
    link.symlink_to("/dev/zero")
    fifo = tmp_path / "pipe.csv"
    os.mkfifo(fifo)  # opening it would block: the reader must not
    monkeypatch.setattr(_csv, "open", lambda *a, **k: pytest.fail("opened"), raising=False)
    for p, kind in (("/dev/zero", "character device"), (link, "character device"),
                    (fifo, "a pipe"), (tmp_path, "directory")):
        with pytest.raises(InputError, match=kind) as ei:
            read_frf(p)
        assert str(ei.value).startswith(str(p))
    with pytest.raises(InputError, match="character device"):
        read_columns(link, 0.001, 1, 2)


def test_extra_non_numeric_column_is_harmless_but_required_one_is_not(tmp_path):
    rows = [r + ",ok" for r in _frf_rows()]
    frf = read_frf(_write(tmp_path, "a", _frf_text(rows, "freq_hz,mag_db,phase_deg,status")))
    assert frf.summary["ignored"] == ["status"] and frf.n == 12
    with pytest.raises(InputError) as ei:
        read_frf(_write(tmp_path, "b", _frf_text(rows, "freq_hz,mag_db,status,phase_deg")))
    assert (ei.value.row, ei.value.column) == (2, "phase_deg")


def test_hostile_timeseries(tmp_path):
    def log(header, rows):
        return _write(tmp_path, "ts", header + "\n" + "\n".join(
            ",".join(repr(float(v)) for v in r) for r in rows) + "\n")

    rows = np.c_[T, U, Y]
    bad = rows.copy()
    bad[[0, -1], 0] = [-1e308, 1e308]
    with pytest.raises(InputError, match="span overflows"):
        read_timeseries(log("t,u,y", bad))
    with pytest.raises(InputError, match=r"time unit 'fortnights' not understood"):
        read_timeseries(log("time (fortnights),u,y", rows))
    p = log("t,u,y", rows)
    p.write_text(p.read_text().replace(repr(float(U[5])), "inf", 1))
    with pytest.raises(InputError) as ei:
        read_timeseries(p)
    assert (ei.value.row, ei.value.column) == (7, "u") and "non-finite" in ei.value.message
    iso = _write(tmp_path, "iso", "timestamp,u,y\n2025-12-15T14:03:00,1,2\nyesterday,2,3\n")
    with pytest.raises(InputError, match="not a number: '2025-12-15T14:03:00'"):
        read_timeseries(iso)


def test_cli_prints_one_line_and_no_warning(tmp_path):
    p = _write(tmp_path, "overflow", HOSTILE["overflowing_db"][0])
    r = subprocess.run([sys.executable, "-m", "fsmtune", "identify", str(p), "--out",
                        str(tmp_path / "plant.json")], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "row 4, column 'mag_db'" in lines[0], r.stderr
    assert "Warning" not in r.stderr and "Traceback" not in r.stderr


# ------------------------------------------------------------------- property: any layout

_LAYOUTS = st.fixed_dictionaries({
    "sep": st.sampled_from([",", ";", "\t", " ", "|"]),
    "comma_decimal": st.booleans(),
    "header": st.sampled_from(["plain", "comment", "preamble", "unit_row", "index"]),
    "encoding": st.sampled_from(["utf-8", "utf-8-sig", "utf-16"]),
    "newline": st.sampled_from(["\n", "\r\n"]),
})
_VALUES = st.lists(st.tuples(st.floats(-200, 200, allow_nan=False, width=64),
                             st.floats(-720, 720, allow_nan=False, width=64)),
                   min_size=MIN_POINTS, max_size=30)


@settings(max_examples=30, deadline=None)
@given(layout=_LAYOUTS, values=_VALUES, f0=st.floats(1e-3, 10.0), ratio=st.floats(1.001, 1.3))
def test_any_layout_reads_back_the_same_numbers(tmp_path_factory, layout, values, f0, ratio):
    dec = "," if layout["comma_decimal"] and layout["sep"] != "," else "."
    sep = layout["sep"]
    n = len(values)
    f = f0 * ratio ** np.arange(n)
    db = np.array([v[0] for v in values])
    deg = np.array([v[1] for v in values])

    def cell(v):
        return repr(float(v)).replace(".", dec)

    names = ["freq_hz", "mag_db", "phase_deg"]
    lines = [sep.join(cell(v) for v in row) for row in zip(f, db, deg)]
    if layout["header"] == "index":
        lines = [sep.join([str(i), ln]) for i, ln in enumerate(lines)]
        head = [sep.join(["", *names]) if sep != " " else sep.join(["index", *names])]
    elif layout["header"] == "comment":
        head = ["# " + sep.join(names)]
    elif layout["header"] == "preamble":
        head = ["Exported by the bench software", "Channel: X", sep.join(names)]
    elif layout["header"] == "unit_row":
        head = [sep.join(["frequency", "gain", "phase"]), sep.join(["Hz", "dB", "deg"])]
    else:
        head = [sep.join(names)]
    p = tmp_path_factory.mktemp("layout") / "frf.csv"
    nl = layout["newline"]
    p.write_bytes((nl.join(head + lines) + nl).encode(layout["encoding"]))
    frf = read_frf(p)
    np.testing.assert_array_equal(frf.f_hz * 2 * np.pi, f * 2 * np.pi)
    expect = 10 ** (db / 20) * np.exp(1j * np.radians(deg))
    np.testing.assert_allclose(frf.H, expect, rtol=1e-12, atol=0)
    if dec == ",":
        assert "decimal ','" in frf.inferred
    if layout["header"] == "index":
        assert "index column dropped" in frf.inferred
    assert math.isfinite(frf.n) and frf.n == n
