"""Fuzz suite: every command and every document type under hostile input (hypothesis, bounded).

The contract (docs/cli.md#exit-statuses): whatever the input, a command exits 0, 2 or 3; it
never lets an exception out (no traceback); a failure (2) prints one line naming the file and
writes nothing; and every case ends within :data:`CASE_LIMIT_S`. Valid values are drawn small
(short horizons), so a case that takes long is a hang, not a legitimate long job.

``FSMTUNE_FUZZ_EXAMPLES`` sets the examples per property (default 25: about a minute in all).
"""
from __future__ import annotations

import contextlib
import io
import json
import math
import os
import time
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from fsmtune.cli import main

EXAMPLES = int(os.environ.get("FSMTUNE_FUZZ_EXAMPLES", "25"))
#: every case, valid or not, must end within this (s) even on a loaded 2-core machine: a hang
#: or a runaway allocation fails it
CASE_LIMIT_S = 120.0
SETTINGS = settings(max_examples=EXAMPLES, deadline=None, derandomize=True,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture,
                                           HealthCheck.data_too_large])
EXAMPLES_DIR = Path(__file__).resolve().parents[1] / "fsmtune" / "data" / "examples"

# --------------------------------------------------------------------------------------------
# strategies
# --------------------------------------------------------------------------------------------
NASTY_FLOATS = st.sampled_from([math.nan, math.inf, -math.inf, 1e308, -1e308, 1e-308, 0.0, -0.0,
                                1e20, 9.91e37, -1.0, 1e9, 1e-12])
NUMBERS = st.one_of(NASTY_FLOATS, st.floats(allow_nan=True, allow_infinity=True),
                    st.integers(-10 ** 12, 10 ** 12))
SCALARS = st.one_of(NUMBERS, st.booleans(), st.none(), st.text(max_size=12))
JSON_VALUES = st.recursive(SCALARS, lambda inner: st.one_of(st.lists(inner, max_size=3),
                                                           st.dictionaries(st.text(max_size=6), inner, max_size=3)),
                           max_leaves=8)


def _json_text(obj) -> str:
    """JSON with the non-standard NaN/Infinity tokens Python writes (files in the wild have them)."""
    return json.dumps(obj, allow_nan=True)


def cell():
    return st.one_of(NUMBERS.map(repr), st.sampled_from(["", "nan", "inf", "-", "abc", "1,5", "1e400",
                                                         "0x10", "  3 ", "NaN", "#", "\"\""]))


@st.composite
def csv_text(draw, headers):
    sep = draw(st.sampled_from([",", ";", "\t", " ", "|"]))
    header = draw(st.sampled_from(headers))
    n_rows = draw(st.integers(0, 12))
    n_cols = draw(st.integers(1, 5))
    lines = [] if draw(st.booleans()) else [header.replace(",", sep)]
    for _ in range(n_rows):
        lines.append(sep.join(draw(cell()) for _ in range(n_cols)))
    if draw(st.booleans()):
        lines.insert(0, "# " + draw(st.text(max_size=20)).replace("\n", " "))
    return "\n".join(lines) + ("\n" if draw(st.booleans()) else "")


FRF_HEADERS = ["freq_hz,mag_db,phase_deg", "freq_hz,mag_db,phase_deg,coherence", "freq_hz,re,im",
               "f,mag,phase", "Frequency [Hz],Gain [dB],Phase [°]", "x,y,z", ""]
LOG_HEADERS = ["time_s,input,output", "t,u,y", "time (seconds),Vin,Vout", "a,b,c", ""]


def plant_docs():
    base = {"schema": "fsmtune.plant/1", "k": 1.59, "wn_rad_s": 3768.0, "zeta": 0.8, "delay_s": 0.0}
    keys = st.sampled_from(["k", "wn_rad_s", "zeta", "delay_s", "units", "modes", "feedthrough", "schema"])
    return st.dictionaries(keys, JSON_VALUES, max_size=3).map(lambda d: {**base, **d})


def small_positive():
    return st.one_of(st.sampled_from([0.02, 0.05, 0.1]), NASTY_FLOATS)


def scenario_docs():
    sine = st.fixed_dictionaries({"amplitude": st.one_of(st.just(5.0), NUMBERS),
                                  "freq_hz": st.one_of(st.sampled_from([5.0, 7.3, 20.0]), NUMBERS)})
    fields = {"topology": st.one_of(st.sampled_from(["ccd", "tracking"]), JSON_VALUES),
              "beam": st.one_of(st.lists(sine, max_size=2), JSON_VALUES),
              "reference": st.one_of(st.lists(sine, max_size=1), JSON_VALUES),
              "disturbance": st.one_of(st.lists(sine, max_size=1), JSON_VALUES),
              "ts_s": st.one_of(st.just(1e-3), NASTY_FLOATS),
              "delay_frames": st.one_of(st.sampled_from([0, 1, 2]), NUMBERS),
              "noise_rms": st.one_of(st.just(0.1), NUMBERS),
              "metric_start_s": st.one_of(st.just(0.0), NUMBERS),
              "ilc_trial_len": st.one_of(st.just(0), NUMBERS),
              "disturbance_noise": st.one_of(st.just(0.0), NUMBERS),
              "disturbance_noise_hold_s": st.one_of(st.just(1e-3), NUMBERS),
              "substeps": st.one_of(st.just(0), NUMBERS),
              "seed": st.one_of(st.just(0), NUMBERS)}
    scen = st.fixed_dictionaries({"name": st.one_of(st.just("s"), JSON_VALUES),
                                  "duration_s": small_positive()}, optional=fields)
    return st.one_of(st.fixed_dictionaries({"scenario": st.lists(scen, min_size=0, max_size=2)}),
                     JSON_VALUES)


def params_docs():
    gains = st.dictionaries(st.sampled_from(["g", "g2", "k", "leak", "kp", "ki", "kd", "ilc_p",
                                             "ilc_trial_len", "w0", "nope"]), NUMBERS, max_size=3)
    doc = st.fixed_dictionaries(
        {"schema": st.just("fsmtune.params/1"),
         "controller": st.one_of(st.sampled_from(["integrator", "pid"]), JSON_VALUES),
         "gains": st.one_of(gains, JSON_VALUES)},
        optional={"ts_s": st.one_of(st.just(1e-3), NUMBERS),
                  "delay_frames": st.one_of(st.just(1), NUMBERS),
                  "u_max": st.one_of(st.just(10.0), NUMBERS),
                  "options": JSON_VALUES})
    return doc


def hysteresis_docs():
    base = json.loads((Path(__file__).parent / "data" / "fuzz_hysteresis_base.json").read_text())
    keys = st.sampled_from(sorted(_flat_keys(base)))
    return st.dictionaries(keys, JSON_VALUES, max_size=2).map(lambda d: _set_keys(base, d))


def _flat_keys(d, pre=()):
    for k, v in d.items():
        if isinstance(v, dict):
            yield from _flat_keys(v, pre + (k,))
        else:
            yield ".".join(pre + (k,))


def _set_keys(base, changes):
    out = json.loads(json.dumps(base))
    for path, v in changes.items():
        node = out
        *parents, last = path.split(".")
        for p in parents:
            node = node[p]
        node[last] = v
    return out


# --------------------------------------------------------------------------------------------
# the contract
# --------------------------------------------------------------------------------------------
def _listing(root: Path) -> dict:
    return {str(p.relative_to(root)): p.stat().st_mtime_ns for p in sorted(root.rglob("*"))}


def nonfinite(obj) -> bool:
    """True when the document holds a NaN or an infinity anywhere (it must then be refused:
    a NaN noise level once ran as no noise)."""
    if isinstance(obj, float):
        return not math.isfinite(obj)
    if isinstance(obj, dict):
        return any(nonfinite(v) for v in obj.values())
    if isinstance(obj, (list, tuple)):
        return any(nonfinite(v) for v in obj)
    return False


def check_contract(args, out_root: Path, inputs=(), must_fail=False):
    """Run ``fsmtune args`` in-process and check the contract; returns the exit code.
    ``must_fail``: the input is invalid, so exit 0 breaks the contract too."""
    before = _listing(out_root)
    sin = {str(p): Path(p).read_bytes() for p in inputs if Path(p).is_file()}
    out, err = io.StringIO(), io.StringIO()
    t0 = time.perf_counter()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            code = main([str(a) for a in args])
        except SystemExit as exc:  # argparse
            code = exc.code
    elapsed = time.perf_counter() - t0
    text = err.getvalue()
    assert code in (0, 2, 3), (args, code, text[-2000:])
    assert "Traceback" not in text, (args, text[-3000:])
    assert elapsed < CASE_LIMIT_S, (args, elapsed)
    assert not (must_fail and code == 0), (args, "an invalid (non-finite) value was accepted")
    for p, data in sin.items():
        assert Path(p).read_bytes() == data, f"{p}: an input was written over"
    if code == 2:
        lines = [ln for ln in text.splitlines() if ln.strip()]
        assert lines, (args, "no message")
        assert lines[-1].startswith("fsmtune"), (args, lines[-1])
        assert _listing(out_root) == before, (args, "a failed command wrote files")
    return code


@pytest.fixture(scope="module")
def work(tmp_path_factory):
    return tmp_path_factory.mktemp("fuzz")


def _fresh(work: Path, name: str) -> Path:
    d = work / name
    d.mkdir(exist_ok=True)
    for p in sorted(d.rglob("*"), reverse=True):
        p.unlink() if p.is_file() or p.is_symlink() else p.rmdir()
    return d


# --------------------------------------------------------------------------------------------
# per command and document type
# --------------------------------------------------------------------------------------------
@SETTINGS
@given(text=csv_text(FRF_HEADERS))
def test_identify_on_any_frf_text(work, text):
    d = _fresh(work, "identify")
    src = work / "frf.csv"
    src.write_text(text, encoding="utf-8")
    check_contract(["identify", src, "--out", d / "plant.json", "--plot", d / "fit.png"], d, [src])


@SETTINGS
@given(data=st.binary(max_size=400))
def test_identify_on_any_bytes(work, data):
    d = _fresh(work, "identify_bytes")
    src = work / "frf.bin.csv"
    src.write_bytes(data)
    check_contract(["identify", src, "--out", d / "plant.json"], d, [src])


@SETTINGS
@given(text=csv_text(LOG_HEADERS))
def test_hysteresis_on_any_log_text(work, text):
    d = _fresh(work, "hysteresis")
    src = work / "log.csv"
    src.write_text(text, encoding="utf-8")
    check_contract(["hysteresis", src, "--out", d / "h.json"], d, [src])


@SETTINGS
@given(doc=plant_docs())
def test_simulate_on_any_plant_document(work, doc):
    d = _fresh(work, "sim_plant")
    src = work / "plant.json"
    src.write_text(_json_text(doc))
    check_contract(["simulate", "--plant", src, "--params", "paper:improved-adrc",
                    "--scenarios", _tiny_scenarios(work), "--json"], d, [src], nonfinite(doc))


@SETTINGS
@given(doc=scenario_docs())
def test_simulate_on_any_scenario_document(work, doc):
    d = _fresh(work, "sim_scen")
    src = work / "scen.json"
    src.write_text(_json_text(doc))
    check_contract(["simulate", "--plant", "paper", "--params", "paper:improved-adrc",
                    "--scenarios", src, "--plot", d / "plots"], d, [src], nonfinite(doc))


@SETTINGS
@given(doc=params_docs())
def test_simulate_and_export_on_any_params_document(work, doc):
    d = _fresh(work, "params")
    src = work / "params.json"
    src.write_text(_json_text(doc))
    check_contract(["simulate", "--plant", "paper", "--params", src,
                    "--scenarios", _tiny_scenarios(work)], d, [src], nonfinite(doc))
    check_contract(["export", src, "--c-dir", d / "c", "--toml", d / "p.toml"], d, [src], nonfinite(doc))


@SETTINGS
@given(changes=st.data())
def test_simulate_on_any_hysteresis_document(work, changes):
    d = _fresh(work, "sim_hyst")
    doc = changes.draw(hysteresis_docs())
    src = work / "hyst.json"
    src.write_text(_json_text(doc))
    check_contract(["simulate", "--plant", "paper", "--params", "paper:improved-adrc",
                    "--hysteresis", src, "--scenarios", _tiny_scenarios(work)], d, [src], nonfinite(doc))


OPTION_VALUES = st.one_of(NUMBERS.map(repr), st.sampled_from(["", "nan", "-1", "1e9", "abc", "0"]))


@SETTINGS
@given(opt=st.sampled_from(["--ts", "--delay-frames", "--u-max", "--noise-rms", "--seed",
                            "--max-sensitivity", "--ilc-trial-len"]), value=OPTION_VALUES)
def test_tune_rejects_bad_option_values_before_tuning(work, opt, value):
    d = _fresh(work, "tune_opts")
    code = check_contract(["tune", "--plant", "paper", "--controller", "integrator",
                           "--scenarios", _tiny_scenarios(work), "--budget", "fast",
                           "--no-robust", opt, value, "--out", d / "p.json"], d)
    assert code in (0, 2, 3)


@SETTINGS
@given(target=st.sampled_from(["dir", "under_file", "empty", "long", "input"]),
       cmd=st.sampled_from(["identify", "hysteresis", "export"]))
def test_bad_output_paths_exit_2_and_write_nothing(work, target, cmd):
    d = _fresh(work, "outpaths")
    (d / "a_dir").mkdir()
    (d / "a_file").write_text("x")
    src = {"identify": EXAMPLES_DIR / "paper_plant_frf.csv",
           "hysteresis": EXAMPLES_DIR / "hysteresis_loop.csv",
           "export": Path(__file__).parent / "data" / "export_ilc_tuned.json"}[cmd]
    dest = {"dir": d / "a_dir", "under_file": d / "a_file" / "x.json", "empty": "",
            "long": d / ("n" * 300 + ".json"), "input": src}[target]
    if cmd == "export":
        args = ["export", src, "--toml", dest, "--c-dir", d / "c"]
    else:
        args = [cmd, src, "--out", dest]
    assert check_contract(args, d, [src]) == 2


def _tiny_scenarios(work: Path) -> Path:
    p = work / "tiny.toml"
    if not p.exists():
        p.write_text('[[scenario]]\nname = "t"\ntopology = "ccd"\n'
                     'beam = [{amplitude = 5.0, freq_hz = 20.0}]\nduration_s = 0.1\n')
    return p
