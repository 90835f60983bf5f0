"""FRF CSV loading: every accepted form gives the same response; every bad input is an InputError
naming the file (and row/column where it applies)."""
import numpy as np
import pytest

from fsmtune.data.frf import FRF, MIN_POINTS, example_frf_path, load_frf_log, read_frf
from fsmtune.errors import InputError
from fsmtune.plant import PlantModel

TRUTH = PlantModel(-2.0, 2 * np.pi * 300, 0.3, 0.8e-3)
F_HZ = np.geomspace(10, 3000, 40)
H_TRUE = TRUTH.freqresp(2 * np.pi * F_HZ)


def _write(tmp_path, name, header, rows, comments=("# a comment line",), delim=","):
    p = tmp_path / name
    lines = list(comments) + [delim.join(header)]
    lines += [delim.join(f"{v:.15g}" for v in r) for r in rows]
    p.write_text("\n".join(lines) + "\n")
    return p


def _forms():
    mag, ph = np.abs(H_TRUE), np.angle(H_TRUE)
    w = 2 * np.pi * F_HZ
    return {
        "db_deg_wrapped": (["freq_hz", "mag_db", "phase_deg"],
                           np.c_[F_HZ, 20 * np.log10(mag), np.degrees(ph)]),
        "lin_rad_unwrapped_omega": (["omega_rad_s", "mag", "phase_rad"],
                                    np.c_[w, mag, np.unwrap(ph)]),
        "verbose_headers": (["Frequency (Hz)", "Magnitude (dB)", "Phase (deg)"],
                            np.c_[F_HZ, 20 * np.log10(mag), np.degrees(np.unwrap(ph))]),
        "re_im_hz_alias": (["Hz", "re", "im"], np.c_[F_HZ, H_TRUE.real, H_TRUE.imag]),
        "case_and_space": (["  FREQ_HZ ", "Mag_dB", " PHASE_DEG"],
                           np.c_[F_HZ, 20 * np.log10(mag), np.degrees(ph)]),
        "f_lin_deg": (["f", "mag", "phase_deg"], np.c_[F_HZ, mag, np.degrees(ph)]),
    }


@pytest.mark.parametrize("form", list(_forms()))
def test_every_form_gives_the_same_response(tmp_path, form):
    header, rows = _forms()[form]
    frf = read_frf(_write(tmp_path, f"{form}.csv", header, rows))
    np.testing.assert_allclose(frf.f_hz, F_HZ, rtol=1e-12)
    np.testing.assert_allclose(frf.w_rad_s, 2 * np.pi * F_HZ, rtol=1e-12)
    np.testing.assert_allclose(frf.H, H_TRUE, rtol=1e-10)
    assert frf.n == F_HZ.size and frf.coherence is None
    assert frf.source["file"] == f"{form}.csv" and len(frf.source["sha256"]) == 64


def test_summary_says_which_columns_and_units(tmp_path):
    header, rows = _forms()["lin_rad_unwrapped_omega"]
    s = read_frf(_write(tmp_path, "a.csv", header + ["note"], np.c_[rows, np.ones(len(rows))])).summary
    assert s["frequency"] == "omega_rad_s" and s["frequency_unit"] == "rad/s"
    assert s["response"]["magnitude_unit"] == "linear" and s["response"]["phase_unit"] == "rad"
    assert s["response"]["phase_wrapped"] is False
    assert s["ignored"] == ["note"]
    header, rows = _forms()["db_deg_wrapped"]
    s = read_frf(_write(tmp_path, "b.csv", header, rows)).summary
    assert s["frequency_unit"] == "Hz" and s["response"]["magnitude_unit"] == "dB"
    assert s["response"]["phase_unit"] == "deg" and s["response"]["phase_wrapped"] is True


def test_unsorted_rows_semicolons_comments_and_coherence(tmp_path):
    header, rows = _forms()["db_deg_wrapped"]
    coh = np.linspace(0.5, 1.0, len(rows))
    rows = np.c_[rows, coh]
    perm = np.random.default_rng(3).permutation(len(rows))
    p = _write(tmp_path, "u.csv", header + ["coherence"], rows[perm],
               comments=("# first", "# units: input=V, output=um", "#"), delim=";")
    frf = read_frf(p)
    np.testing.assert_allclose(frf.H, H_TRUE, rtol=1e-10)
    np.testing.assert_allclose(frf.coherence, coh)
    assert frf.summary["sorted_in_file"] is False
    assert (frf.input_unit, frf.output_unit) == ("V", "um")


def test_write_csv_round_trip(tmp_path):
    frf = FRF(2 * np.pi * F_HZ, H_TRUE, np.full(F_HZ.size, 0.9), input_unit="V", output_unit="um")
    back = read_frf(frf.write_csv(tmp_path / "rt.csv", comment="made in a test"))
    np.testing.assert_allclose(back.H, H_TRUE, rtol=1e-7)
    assert back.output_unit == "um"
    d = FRF.from_dict(frf.to_dict())
    np.testing.assert_array_equal(d.H, frf.H)


def _good_rows(n=12):
    f = np.geomspace(10, 1000, n)
    h = TRUTH.freqresp(2 * np.pi * f)
    return [f"{a:.6g},{20 * np.log10(abs(b)):.6g},{np.degrees(np.angle(b)):.6g}" for a, b in zip(f, h)]


BAD = {
    # name: (file text or bytes, expected substring, row, column)
    "empty": ("", "empty file", None, None),
    "only_comments": ("# nothing here\n# still nothing\n", "no header", None, None),
    "header_no_data": ("# c\nfreq_hz,mag_db,phase_deg\n", "no data rows", None, None),
    "text_in_number": ("freq_hz,mag_db,phase_deg\n" + "\n".join(_good_rows()[:4] + ["20,abc,-10"] + _good_rows()[4:]),
                       "not a number", 6, "mag_db"),
    "nan": ("freq_hz,mag_db,phase_deg\n" + "\n".join(_good_rows()[:2] + ["20,1.0,nan"] + _good_rows()[2:]),
            "non-finite", 4, "phase_deg"),
    "negative_freq": ("freq_hz,mag_db,phase_deg\n" + "\n".join(_good_rows() + ["-5,1,1"]),
                      "frequency must be > 0", 14, "freq_hz"),
    "zero_freq": ("freq_hz,mag_db,phase_deg\n0,1,1\n" + "\n".join(_good_rows()),
                  "frequency must be > 0", 2, "freq_hz"),
    "duplicate_freq": ("freq_hz,mag_db,phase_deg\n" + "\n".join(_good_rows() + [_good_rows()[3]]),
                       "duplicate frequency", 14, "freq_hz"),
    "missing_phase": ("freq_hz,mag_db\n" + "\n".join(r.rsplit(",", 1)[0] for r in _good_rows()),
                      "no phase column", None, None),
    "phase_unit_unstated": ("freq_hz,mag_db,phase\n" + "\n".join(_good_rows()), "phase unit not stated",
                            None, "phase"),
    "unknown_header": ("time,volts,microns\n" + "\n".join(_good_rows()), "no frequency column", None, None),
    "binary": (b"\x89PNG\r\n\x1a\n\x00\x00\x00\rIHDR" + bytes(range(256)), "binary", None, None),
    "not_utf8": (b"freq_hz,mag_db,phase_deg\n1,2,\xff\xfe\n", "not UTF-8", None, None),
    "too_few_points": ("freq_hz,mag_db,phase_deg\n" + "\n".join(_good_rows()[:MIN_POINTS - 1]),
                       f"need at least {MIN_POINTS}", None, None),
    "ragged_row": ("freq_hz,mag_db,phase_deg\n" + "\n".join(_good_rows()[:3] + ["30,1"] + _good_rows()[3:]),
                   "expected 3 fields", 5, None),
    "re_without_im": ("freq_hz,re\n" + "\n".join(f"{i + 1},1.0" for i in range(10)), "needs its partner", None, None),
    "lin_mag_negative": ("freq_hz,mag,phase_deg\n" + "\n".join(f"{i + 1},{1 - 0.2 * i},0" for i in range(10)),
                         "linear magnitude must be > 0", 7, "mag"),
    "coherence_out_of_range": ("freq_hz,mag,phase_deg,coherence\n" + "\n".join(f"{i + 1},1,0,{0.2 * i}" for i in range(10)),
                               "coherence must be in [0, 1]", 8, "coherence"),
    "two_response_forms": ("freq_hz,mag_db,phase_deg,re,im\n" + "\n".join(f"{i + 1},1,0,1,0" for i in range(10)),
                           "keep one response form", None, None),
}


@pytest.mark.parametrize("case", list(BAD))
def test_bad_input_is_one_input_error_naming_file_row_column(tmp_path, case):
    content, what, row, col = BAD[case]
    p = tmp_path / f"{case}.csv"
    (p.write_bytes if isinstance(content, bytes) else p.write_text)(content)
    with pytest.raises(InputError) as ei:
        read_frf(p)
    e = ei.value
    msg = str(e)
    assert "\n" not in msg and msg.startswith(str(p))
    assert what in msg
    assert e.row == row
    if col is not None:
        assert e.column == col


def test_missing_file(tmp_path):
    with pytest.raises(InputError, match="file not found"):
        read_frf(tmp_path / "nope.csv")


def test_load_frf_log_names_both_forms_for_unknown_header(tmp_path):
    p = tmp_path / "x.csv"
    p.write_text("alpha,beta\n" + "\n".join(f"{i},{i}" for i in range(10)))
    with pytest.raises(InputError, match="time-series log"):
        load_frf_log(p)


def test_bundled_examples_read():
    paper = read_frf(example_frf_path("paper"))
    assert paper.n == 300 and paper.coherence is not None
    assert paper.summary["response"]["phase_wrapped"] is True
    assert paper.f_hz[0] == pytest.approx(5.0) and paper.f_hz[-1] == pytest.approx(5000.0)
    real = read_frf(example_frf_path("cubespec"))
    assert real.n == 1920 and real.summary["response"]["form"] == "re/im"
    assert (real.input_unit, real.output_unit) == ("V", "um")
    # the mirror's static gain is about -2.7 um/V (sign inversion: phase near 180 deg)
    assert np.median(real.H[:20].real) == pytest.approx(-2.75, rel=0.05)
    lic = example_frf_path("cubespec").parent / "cubespec_fsm_LICENCE.txt"
    assert "CC BY 4.0" in lic.read_text() and "Floren" in lic.read_text()


def test_inferred_notes_travel_with_the_frf(tmp_path):
    header, rows = _forms()["db_deg_wrapped"]
    p = _write(tmp_path, "semi.csv", header, rows, delim=";")
    frf = read_frf(p)
    assert frf.inferred == ("separator ';'",)
    assert frf.band(20, 200).inferred == frf.inferred
    assert FRF.from_dict(frf.to_dict()).inferred == frf.inferred
    # a canonical file: nothing inferred
    assert read_frf(_write(tmp_path, "c.csv", header, rows)).inferred == ()


def test_every_documented_alias_and_realistic_header_is_classified():
    from fsmtune.data import frf_columns as fc

    expected = {"FREQ_HZ_ALIASES": ("freq", "hz"), "FREQ_RAD_ALIASES": ("freq", "rad/s"),
                "MAG_DB_ALIASES": ("mag", "db"), "MAG_LIN_ALIASES": ("mag", ""),
                "PHASE_DEG_ALIASES": ("phase", "deg"), "PHASE_RAD_ALIASES": ("phase", "rad"),
                "RE_ALIASES": ("re", None), "IM_ALIASES": ("im", None),
                "COHERENCE_ALIASES": ("coh", None)}
    for name, (role, unit) in expected.items():
        for alias in getattr(fc, name):
            got = fc.classify(alias)
            assert got is not None and got[0] == role, (alias, got)
            if unit == "":
                assert got[1] in fc._LINEAR_UNITS, (alias, got)
            elif unit is not None:
                assert fc._PHASE_UNITS.get(got[1], got[1]) == unit, (alias, got)
    assert fc.classify("Gain [dB]")[:2] == ("mag", "db")
    assert fc.classify("f_khz")[:2] == ("freq", "khz")
    assert fc.classify("Frequency in Hz")[:2] == ("freq", "hz")
    assert fc.classify("Phase/deg")[:2] == ("phase", "deg")
    assert fc.classify("Magnitude (um/V)")[:2] == ("mag", "um/v")
    assert fc.classify("time") is None and fc.classify("status") is None
