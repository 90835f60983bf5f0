"""read_timeseries / read_columns: aliases, units, sampling, and the file/row/column errors."""
import numpy as np
import pytest

from fsmtune.data.timeseries import MIN_SAMPLES, TimeSeries, read_columns, read_timeseries
from fsmtune.errors import InputError


def _write(tmp_path, header, rows, name="log.csv"):
    f = tmp_path / name
    f.write_text("# a comment\n" + header + "\n" + "\n".join(",".join(f"{v!r}" for v in r) for r in rows) + "\n")
    return f


def _rows(n=40, dt=0.01, jitter=0.0, seed=0):
    rng = np.random.default_rng(seed)
    t = np.arange(n) * dt + (rng.uniform(-jitter, jitter, n) if jitter else 0)
    u = np.sin(2 * np.pi * 2 * t)
    y = 3 * u + 1
    return [(float(a), float(b), float(c)) for a, b, c in zip(t, u, y)]


def test_reads_canonical_columns_uniform(tmp_path):
    rows = _rows()
    ts = read_timeseries(_write(tmp_path, "time_s,input,output", rows))
    assert ts.n == 40
    np.testing.assert_array_equal(ts.output, [r[2] for r in rows])
    assert ts.uniform and ts.dt_s == pytest.approx(0.01)
    assert ts.source["file"] == "log.csv" and len(ts.source["sha256"]) == 64


@pytest.mark.parametrize("header", ["t,u,y", "T , Voltage , Position", "time_s;input;output",
                                    "y,extra,u,t"])
def test_aliases_and_column_order(tmp_path, header):
    rows = _rows()
    if header.startswith("y,extra"):
        rows = [(c, 7.0, b, a) for a, b, c in rows]
    if ";" in header:
        f = tmp_path / "log.csv"
        f.write_text(header + "\n" + "\n".join(";".join(map(repr, r)) for r in rows))
    else:
        f = _write(tmp_path, header, rows)
    ts = read_timeseries(f)
    assert ts.input[5] == pytest.approx(np.sin(2 * np.pi * 2 * 0.05))
    assert ts.output[5] == pytest.approx(3 * ts.input[5] + 1)


def test_units_from_brackets_and_ms_time(tmp_path):
    rows = [(1000 * a, b, c) for a, b, c in _rows()]
    ts = read_timeseries(_write(tmp_path, "time (ms),input [V],output (um)", rows))
    assert ts.input_unit == "V" and ts.output_unit == "um"
    assert ts.dt_s == pytest.approx(0.01)


def test_non_uniform_is_accepted(tmp_path):
    ts = read_timeseries(_write(tmp_path, "t,u,y", _rows(jitter=0.002)))
    assert not ts.uniform


def _msg(f):
    with pytest.raises(InputError) as ei:
        read_timeseries(f)
    return str(ei.value)


def test_errors_name_file_row_column(tmp_path):
    rows = _rows()
    rows[10] = (rows[8][0], rows[10][1], rows[10][2])  # time goes back
    m = _msg(_write(tmp_path, "t,u,y", rows))
    # line 1 comment, line 2 header, data row 10 (0-based) is line 13
    assert "log.csv" in m and "row 13" in m and "'t'" in m and "decreasing" in m
    rows = _rows()
    rows[4] = (rows[3][0], rows[4][1], rows[4][2])
    assert "repeated" in _msg(_write(tmp_path, "t,u,y", rows))
    m = _msg(_write(tmp_path, "t,u,z", _rows()))
    assert "no output column" in m
    assert f"need at least {MIN_SAMPLES}" in _msg(_write(tmp_path, "t,u,y", _rows(n=5)))
    const = [(a, 1.0, c) for a, b, c in _rows()]
    assert "input is constant" in _msg(_write(tmp_path, "t,u,y", const))
    f = tmp_path / "nan.csv"
    f.write_text("t,u,y\n" + "\n".join(",".join(map(repr, r)) for r in _rows()).replace("0.0,", "nan,", 1))
    m = _msg(f)
    assert "nan.csv, row 2" in m and "non-finite" in m
    assert "file not found" in _msg(tmp_path / "missing.csv")


def test_read_columns_headerless(tmp_path):
    f = tmp_path / "x.dat"
    rows = _rows(n=30)
    f.write_text("\n".join(f"{b:.6f}\t0.0\t{c:.6f}" for a, b, c in rows) + "\n")
    ts = read_columns(f, 0.005, 1, 3, rows=(2, 25), input_unit="V")
    assert ts.n == 23 and ts.dt_s == pytest.approx(0.005) and ts.input_unit == "V"
    assert ts.output[0] == pytest.approx(rows[2][2], abs=1e-6)
    f.write_text("1.0 2.0\n1.0 x\n")
    with pytest.raises(InputError, match=r"x.dat, row 2, column 2: not a number"):
        read_columns(f, 0.005, 1, 2)


def test_output_lag_realigns():
    t = np.arange(20) * 0.1
    u = np.sin(t)
    y = np.r_[0.0, u[:-1]]  # sensor one sample late
    ts = TimeSeries(t, u, y).with_output_lag(1)
    np.testing.assert_array_equal(ts.output, ts.input)
    assert ts.n == 19


def test_iso_date_times_with_a_time_zone(tmp_path):
    rows = _rows()
    f = tmp_path / "iso.csv"
    f.write_text("timestamp,u,y\n" + "\n".join(
        f"2025-12-15T14:03:{10 + i * 0.01:06.3f}+01:00,{b!r},{c!r}" for i, (a, b, c) in enumerate(rows)))
    ts = read_timeseries(f)
    np.testing.assert_allclose(ts.time_s, np.arange(len(rows)) * 0.01, atol=1e-9)
    assert "time from date-times" in ts.inferred[0]
    assert ts.slice(2, 10).inferred == ts.inferred
