"""Regenerate the synthetic "realistic" CSV logs of this folder (used by
tests/test_readers_realistic.py).

    /work/venv/bin/python tests/data/realistic/make_realistic.py

Every FRF file holds the response of the known plant :data:`TRUTH` at :data:`F_HZ`; every
time-series file holds ``u = 2·sin(2π·5·t)`` V and ``y = 3·u + 1`` um sampled at 1 kHz from
``t = 0``. Only the layout differs: what a lab's tools write (pandas, numpy, a Bode analyser,
spreadsheets in a decimal-comma locale, Windows line ends, UTF-16).
"""
from pathlib import Path

import numpy as np

from fsmtune.plant import PlantModel

HERE = Path(__file__).resolve().parent
TRUTH = PlantModel(-2.0, 2 * np.pi * 300, 0.3, 0.8e-3)
F_HZ = np.geomspace(10, 3000, 24)
H = TRUTH.freqresp(2 * np.pi * F_HZ)
MAG = np.abs(H)
DB = 20 * np.log10(MAG)
DEG = np.degrees(np.angle(H))
N_T = 40
T = np.arange(N_T) * 1e-3
U = 2 * np.sin(2 * np.pi * 5 * T)
Y = 3 * U + 1


def g(v):
    return f"{v:.10g}"


def rows(*cols, sep=",", dec="."):
    out = []
    for vals in zip(*cols):
        cells = [c if isinstance(c, str) else g(c) for c in vals]
        if dec != ".":
            cells = [c.replace(".", dec) for c in cells]
        out.append(sep.join(cells))
    return out


def write(name, lines, encoding="utf-8", newline="\n"):
    (HERE / name).write_bytes((newline.join(lines) + newline).encode(encoding))


def main():
    idx = [str(i) for i in range(F_HZ.size)]
    write("pandas_index.csv", [",freq_hz,mag_db,phase_deg"] + rows(idx, F_HZ, DB, DEG))
    write("savetxt_comment_header.csv", ["# freq_hz,mag_db,phase_deg"] + rows(F_HZ, DB, DEG))
    write("bode_analyser.csv",
          ["Bode Analyzer Suite export", "Measurement: Gain/Phase, Channel 1 -> Channel 2",
           "Date;15.12.2025 14:03", "", "Frequency [Hz];Gain [dB];Phase [°]"]
          + rows(F_HZ, DB, DEG, sep=";"), newline="\r\n")
    write("magnitude_um_per_v.csv", ["Frequency (Hz),Magnitude (um/V),Phase (deg)"]
          + rows(F_HZ, MAG, DEG))
    write("magnitude_linear.csv", ["freq_hz,Magnitude (linear),phase_deg"] + rows(F_HZ, MAG, DEG))
    status = ["OK" if i % 5 else "overload" for i in range(F_HZ.size)]
    note = ["" if i % 7 else "re-measured" for i in range(F_HZ.size)]
    write("extra_text_columns.csv", ["freq_hz,mag_db,phase_deg,status,note"]
          + rows(F_HZ, DB, DEG, status, note))
    write("unit_row.csv", ["Frequency,Gain,Phase", "Hz,dB,deg"] + rows(F_HZ, DB, DEG))
    write("decimal_comma.csv", ["Frequenz (Hz);Betrag (dB);Phase (°)"]
          + rows(F_HZ, DB, DEG, sep=";", dec=","), newline="\r\n")
    write("percent_comments.csv", ["% exported by the lab's MATLAB script", "% plant FSM-2",
                                   "freq_hz,mag_db,phase_deg"] + rows(F_HZ, DB, DEG))
    write("preamble.csv", ["FSM frequency response", "operator: lab bench 3",
                           "excitation 100 mV rms multisine", "freq_hz,mag_db,phase_deg"]
          + rows(F_HZ, DB, DEG))
    write("utf16_bom.csv", ["freq_hz\tmag_db\tphase_deg"] + rows(F_HZ, DB, DEG, sep="\t"),
          encoding="utf-16")
    write("utf8_bom.csv", ["freq_hz,mag_db,phase_deg"] + rows(F_HZ, DB, DEG),
          encoding="utf-8-sig")
    write("frequency_khz.csv", ["Frequency (kHz),Magnitude (dB),Phase (deg)"]
          + rows(F_HZ / 1e3, DB, DEG))
    write("f_khz.csv", ["f_khz,mag_db,phase_deg"] + rows(F_HZ / 1e3, DB, DEG))
    write("phase_radians.csv", ["Frequency (Hz),Gain (dB),Phase (rad)"]
          + rows(F_HZ, DB, np.radians(DEG)))
    write("re_im_units.csv", ["# units: input=V, output=um", "f [Hz],Re (um/V),Im (um/V)"]
          + rows(F_HZ, H.real, H.imag))
    write("r_write_csv.csv", ['"freq_hz","mag_db","phase_deg"']
          + rows([f'"{i + 1}"' for i in range(F_HZ.size)], F_HZ, DB, DEG))
    write("cp1252_degree.csv", ["Frequency (Hz);Gain (dB);Phase (°)"]
          + rows(F_HZ, DB, DEG, sep=";", dec=","), encoding="cp1252", newline="\r\n")

    write("ts_time_seconds.csv", ["time (seconds),input (V),output (um)"] + rows(T, U, Y))
    write("ts_time_ms.csv", ["time_ms\tu\ty"] + rows(T * 1e3, U, Y, sep="\t"))
    write("ts_timestamp.csv", ["timestamp,voltage,position"]
          + rows([f"{1765800000 + t:.3f}" for t in T], U, Y))
    iso = [f"2025-12-15T14:03:00.{int(round(t * 1e3)):03d}" for t in T]
    write("ts_iso_timestamp.csv", ["timestamp,input,output"] + rows(iso, U, Y))
    write("ts_vin_vout.csv", ["time,Vin,Vout"] + rows(T, U, Y))
    status = ["ok"] * N_T
    write("ts_command_response.csv", ["t;command;response;status"]
          + rows(T, U, Y, status, sep=";", dec=","))


if __name__ == "__main__":
    main()
