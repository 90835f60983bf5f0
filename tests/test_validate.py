"""The validation layer (docs/limits.md): every hostile document found so far is an InputError
naming the file, the key and the allowed range, raised while loading (nothing is simulated: the
loaders are called directly), and hysteresis logs with glitch samples are fitted as if clean."""
import copy
import json
import math
import re
import sys
import tempfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from fsmtune import validate as v
from fsmtune.controllers.presets import PRESETS, load_params, params_document
from fsmtune.data.timeseries import TimeSeries, read_timeseries
from fsmtune.errors import AcceptanceError, InputError
from fsmtune.export.params_io import load_params_document
from fsmtune.identify import hysteresis as hmod
from fsmtune.identify.hysteresis import identify_hysteresis, load_hysteresis, read_hysteresis_fit
from fsmtune.identify.hysteresis_fit import fit_bouc_wen, fit_prandtl_ishlinskii, glitch_mask
from fsmtune.identify.hysteresis_models import BoucWen, PrandtlIshlinskii
from fsmtune.sim.scenarios import Scenario, Sine, load_scenarios
from fsmtune.tune import BUDGETS
from fsmtune.tune.space import check_budget

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "scripts"))
import make_example_hysteresis as mk  # noqa: E402

BASE = {"name": "a", "topology": "ccd", "beam": [{"amplitude": 50.0, "freq_hz": 10.0}],
        "duration_s": 1.0}


def _scenario_file(tmp_path, **over):
    p = tmp_path / "s.json"
    p.write_text(json.dumps({"scenario": [{**BASE, **over}]}))  # json writes NaN/Infinity too
    return p


def _raises(fn, path, *needles):
    with pytest.raises(InputError) as exc:
        fn()
    msg = str(exc.value)
    assert str(path) in msg, msg
    for n in needles:
        assert n in msg, (n, msg)
    return exc.value


# ---- scenario files: hangs, huge allocations, non-finite and mistyped values ---------------

@pytest.mark.parametrize("over,key,rng", [
    ({"duration_s": 1e7}, "duration_s", "[0.001, 3600]"),
    ({"duration_s": math.inf}, "duration_s", "must be finite"),
    ({"ts_s": 1e-9}, "ts_s", "[1e-06, 1]"),
    ({"delay_frames": 1e9}, "delay_frames", "[0, 100]"),
    ({"ilc_trial_len": 1e9}, "ilc_trial_len", "[0, 20000]"),
    ({"disturbance_noise_hold_s": 1e-12, "disturbance_noise": 1.0}, "disturbance_noise_hold_s",
     "[1e-06, 3600]"),
    ({"substeps": 1e7}, "substeps", "[0, 1000]"),
    ({"beam": [{"amplitude": 50.0, "freq_hz": math.nan}]}, "beam[0].freq_hz", "[0, 1e+06]"),
    ({"beam": [{"amplitude": math.inf, "freq_hz": 5.0}]}, "beam[0].amplitude", "must be finite"),
    ({"noise_rms": math.nan}, "noise_rms", "[0, 1e+12]"),
    ({"noise_rms": math.inf}, "noise_rms", "must be finite"),
    ({"duration_s": "2"}, "duration_s", "expected a number, got string '2'"),
    ({"delay_frames": True}, "delay_frames", "expected an integer, got boolean true"),
    ({"noise_rms": False}, "noise_rms", "expected a number, got boolean false"),
    ({"beam": {"amplitude": 1.0}}, "beam", "expected a list"),
    ({"name": ["a"]}, "name", "expected a string"),
    ({"seed": -1}, "seed", "[0, 4294967295]"),
    # the products: samples, samples x sub-steps, held noise values
    ({"duration_s": 3600.0, "ts_s": 1e-4}, "duration_s/ts_s", "2e+07"),
    ({"duration_s": 1000.0, "substeps": 100}, "duration_s/ts_s x substeps", "2e+07"),
    ({"duration_s": 3600.0, "ts_s": 0.5, "disturbance_noise": 1.0,
      "disturbance_noise_hold_s": 1e-5}, "duration_s/disturbance_noise_hold_s", "2e+07"),
])
def test_scenario_file_breaks_are_input_errors(tmp_path, over, key, rng):
    p = _scenario_file(tmp_path, **over)
    label = "scenario 1: " if key == "name" else "scenario 1 ('a'): "
    _raises(lambda: load_scenarios(p), p, f"{label}{key}: ", rng)


def test_scenario_toml_break_names_key_and_range(tmp_path):
    p = tmp_path / "s.toml"
    p.write_text('[[scenario]]\nname = "x"\nduration_s = 1e7\n')
    _raises(lambda: load_scenarios(p), p, "scenario 1 ('x'): duration_s: 1e+07 out of range",
            "(allowed: [0.001, 3600])")
    p.write_text('[[scenario]]\nname = "x"\nnoise_rms = nan\n')
    _raises(lambda: load_scenarios(p), p, "noise_rms: must be finite")


def test_scenario_made_in_code_is_checked_too():
    # a library caller gets a ValueError that is also an InputError, for the same limits
    for kw in ({"duration_s": 1e7}, {"ts_s": 1e-9}, {"delay_frames": 1e9}, {"substeps": 10 ** 7}):
        with pytest.raises(ValueError, match=next(iter(kw))):
            Scenario(name="a", **kw)
        with pytest.raises(InputError):
            Scenario(name="a", **kw)
    with pytest.raises(ValueError, match="freq_hz"):
        Sine(1.0, math.nan)
    # an override that makes the run too long is refused the same way
    sc = Scenario(name="a", duration_s=100.0)
    with pytest.raises(InputError, match="duration_s/ts_s"):
        sc.with_overrides(ts_s=1e-6)


@pytest.mark.parametrize("text", [
    '{"scenario": ' + "[" * 100_000 + "]" * 100_000 + "}",
    '{"scenario": [{"name": "a", "seed": ' + "9" * 5000 + "}]}",
])
def test_scenario_json_beyond_the_parser_is_invalid_json(tmp_path, text):
    p = tmp_path / "s.json"
    p.write_text(text)
    _raises(lambda: load_scenarios(p), p, "invalid JSON")


# ---- parameter files ----------------------------------------------------------------------

def _params_file(tmp_path, mutate, name="params.json"):
    doc = params_document(PRESETS["paper:improved-adrc-ilc"])
    doc = json.loads(json.dumps(doc))
    mutate(doc)
    p = tmp_path / name
    p.write_text(json.dumps(doc))
    return p


@pytest.mark.parametrize("mutate,needles", [
    (lambda d: d.__setitem__("controller", ["pid"]), ("controller: expected a string, got a list",)),
    (lambda d: d["gains"].__setitem__("p1", 0), ("gains.p1: 0 out of range", "(0, inf)")),
    (lambda d: d["gains"].__setitem__("ilc_trial_len", 1e9),
     ("gains.ilc_trial_len: 1e+09 out of range", "integer in [0, 20000]")),
    (lambda d: d["gains"].__setitem__("ilc_trial_len", 2.5), ("gains.ilc_trial_len", "integer")),
    (lambda d: d.__setitem__("ts_s", "0.001"), ("ts_s: expected a number, got string",)),
    (lambda d: d.__setitem__("delay_frames", True), ("delay_frames: expected an integer, got boolean",)),
    (lambda d: d.__setitem__("delay_frames", 1e9), ("delay_frames: 1000000000 out of range", "[0, 100]")),
    (lambda d: d["gains"].__setitem__("w0", True), ("gains.w0: expected a number, got boolean",)),
    (lambda d: d.__setitem__("options", ["ilc"]), ("options: expected an object",)),
    (lambda d: d["options"].__setitem__("ilc", 1), ("option ilc=1 is not valid",)),
])
def test_params_file_breaks_are_input_errors(tmp_path, mutate, needles):
    p = _params_file(tmp_path, mutate)
    _raises(lambda: load_params(p), p, *needles)
    _raises(lambda: load_params_document(p), p, *needles)  # what `fsmtune export` reads


def test_params_non_finite_ts_is_bad_input_to_load_and_a_failed_set_to_export(tmp_path):
    p = _params_file(tmp_path, lambda d: d.__setitem__("ts_s", math.inf))
    _raises(lambda: load_params(p), p, "ts_s: must be finite", "[1e-06, 1]")
    with pytest.raises(AcceptanceError, match="ts_s is not finite"):
        load_params_document(p)


def test_params_json_nested_too_deeply(tmp_path):
    p = tmp_path / "params.json"
    p.write_text('{"a": ' * 100_000 + "1" + "}" * 100_000)
    _raises(lambda: load_params(p), p, "nested too deeply")
    _raises(lambda: load_params_document(p), p, "nested too deeply")


def test_params_gain_ranges_come_from_the_registry_and_limits():
    from fsmtune.controllers.registry import GAINS

    assert GAINS["ilc_trial_len"].hi == v.LIMITS["ilc_trial_len"][1]
    with pytest.raises(InputError, match=r"gains.q1: 0 out of range \(allowed: \(0, inf\)\)"):
        v.check_gain(GAINS["q1"], 0.0)
    assert v.check_gain(GAINS["b0"], -3) == -3.0
    with pytest.raises(InputError, match="not 0"):
        v.check_gain(GAINS["b0"], 0.0)


# ---- hysteresis documents and models ------------------------------------------------------

TRUE = BoucWen(d_p=2.0, alpha=0.4, beta=0.03, gamma=0.015, n=1.0, substeps=1)


def _log(seed=0):
    t, u = mk.excitation((10.0, 20.0, 30.0), 10.0, 2000.0, 2)
    vv = TRUE.simulate(u)
    y = vv + 0.003 * np.ptp(vv) * np.random.default_rng(seed).standard_normal(t.size)
    return t, u, y


@pytest.fixture(scope="module")
def clean_fit():
    t, u, y = _log()
    return identify_hysteresis(TimeSeries(t, u, y, input_unit="V", output_unit="urad"))


@pytest.fixture()
def hyst_doc(clean_fit):
    return json.loads(json.dumps(clean_fit.to_dict()))


@pytest.mark.parametrize("mutate,needles", [
    (lambda d: d["bouc_wen"].__setitem__("substeps", 1e7),
     ("bouc_wen.substeps: 10000000 out of range", "[1, 1000]")),
    (lambda d: d["bouc_wen"].__setitem__("mean_slope", 0), ("bouc_wen.mean_slope: must not be 0",)),
    (lambda d: d["prandtl_ishlinskii"].__setitem__("mean_slope", 0.0),
     ("prandtl_ishlinskii.mean_slope: must not be 0",)),
    (lambda d: d["prandtl_ishlinskii"].__setitem__(
        "weights", [0.0] * len(d["prandtl_ishlinskii"]["weights"])),
     ("prandtl_ishlinskii.weights", "partial sum")),
    (lambda d: d["bouc_wen"].__setitem__("alpha", math.nan), ("bouc_wen.alpha: must be finite", "[0, 1]")),
    (lambda d: d["bouc_wen"].__setitem__("d_p", math.inf), ("bouc_wen.d_p: must be finite",)),
    (lambda d: d["bouc_wen"].__setitem__("n", 0.5), ("bouc_wen.n: 0.5 out of range", "[1, 10]")),
    (lambda d: d["bouc_wen"].__setitem__("beta", 0.0), ("bouc_wen.beta: 0 out of range", "> 0")),
    (lambda d: d["prandtl_ishlinskii"]["thresholds"].__setitem__(1, math.inf),
     ("prandtl_ishlinskii.thresholds[1]: must be finite",)),
    (lambda d: d["prandtl_ishlinskii"].__setitem__("thresholds", list(range(1001))),
     ("prandtl_ishlinskii.thresholds: more than 1000 items",)),
    (lambda d: d["bouc_wen"].__setitem__("n", "2"), ("bouc_wen.n: expected a number, got string",)),
    (lambda d: d["bouc_wen"].__setitem__("substeps", True), ("bouc_wen.substeps: expected an integer",)),
    (lambda d: d["bouc_wen"].__setitem__("fit_nrmse_pct", None), ("bouc_wen.fit_nrmse_pct: expected a number",)),
    (lambda d: d["simulator"].__setitem__("model", ["pi"]), ("simulator.model",)),
    (lambda d: d["metrics"]["loops"][0].__setitem__("width_pct", math.nan), ("metrics.loops[0].width_pct",)),
])
def test_hysteresis_file_breaks_are_input_errors(tmp_path, hyst_doc, mutate, needles):
    mutate(hyst_doc)
    p = tmp_path / "h.json"
    p.write_text(json.dumps(hyst_doc))
    _raises(lambda: load_hysteresis(p), p, "not a valid hysteresis file", *needles)


def test_hysteresis_file_round_trips_and_deep_nesting(tmp_path, clean_fit):
    p = tmp_path / "h.json"
    p.write_text(json.dumps(clean_fit.to_dict()))
    back = read_hysteresis_fit(p)
    assert back.bouc_wen == clean_fit.bouc_wen and back.pi == clean_fit.pi
    assert back.masked_rows == () and back.n_samples == clean_fit.n_samples
    p.write_text('{"schema": "fsmtune.hysteresis/1", "x": ' + "[" * 100_000 + "]" * 100_000 + "}")
    _raises(lambda: load_hysteresis(p), p, "nested too deeply")


def test_model_constructors_refuse_substeps_and_operators_beyond_the_limits():
    with pytest.raises(ValueError, match=r"substeps: 10000000 out of range \(allowed: \[1, 1000\]\)"):
        BoucWen(2.0, 0.4, 0.03, 0.015, 1.0, substeps=10 ** 7)
    with pytest.raises(InputError, match="d_p: must not be 0"):
        BoucWen(0.0, 0.4, 0.03, 0.015, 1.0)
    with pytest.raises(ValueError, match="thresholds: more than 1000"):
        PrandtlIshlinskii(tuple(range(100_000)), (1.0,) * 100_000)
    with pytest.raises(ValueError, match="weights.0.: must be finite"):
        PrandtlIshlinskii((0.0,), (math.nan,))
    u = np.sin(np.linspace(0, 20, 400))
    with pytest.raises(InputError, match=r"operators: 100000 out of range \(allowed: \[1, 1000\]\)"):
        fit_prandtl_ishlinskii(u, u, 100_000)
    t, uu, y = _log()
    with pytest.raises(InputError, match=r"operators: 100000 out of range"):
        identify_hysteresis(TimeSeries(t, uu, y), n_operators=100_000)
    # the play matrix: samples x operators within LIMITS['samples']
    big = np.sin(np.linspace(0, 200, 30_000))
    with pytest.raises(InputError, match="samples x operators"):
        fit_prandtl_ishlinskii(big, big, 1000)


# ---- glitch samples -----------------------------------------------------------------------

def _rel(a, b):
    return abs(a - b) / max(abs(b), 1e-300)


@pytest.mark.parametrize("column,value", [("input", 1e20), ("output", 1e20), ("output", 9.91e37),
                                          ("input", -9.91e37)])
def test_one_glitch_sample_is_masked_and_the_fit_unchanged(clean_fit, column, value):
    t, u, y = _log()
    k = t.size // 3
    (u if column == "input" else y)[k] = value
    fit = identify_hysteresis(TimeSeries(t, u, y))
    assert fit.masked_rows == ({"sample": k + 1, "column": column, "value": value},)
    assert fit.n_samples == t.size
    a, b = fit.bouc_wen, clean_fit.bouc_wen
    for name in ("d_p", "alpha", "beta", "gamma", "n"):
        assert _rel(getattr(a, name), getattr(b, name)) < 0.01, name
    assert np.allclose(fit.pi.weights, clean_fit.pi.weights, rtol=0.01, atol=1e-3 * max(clean_fit.pi.weights))
    assert math.isfinite(fit.bw_rmse) and _rel(fit.bw_rmse, clean_fit.bw_rmse) < 0.05
    assert _rel(fit.pi_nrmse_pct, clean_fit.pi_nrmse_pct) < 0.05
    d = json.loads(json.dumps(fit.to_dict()))
    assert d["masked_rows"] == [{"sample": k + 1, "column": column, "value": value}]


def test_clean_log_masks_nothing_and_fits_as_before(clean_fit):
    t, u, y = _log()
    assert clean_fit.masked_rows == ()
    direct = fit_bouc_wen(u, y)  # the fit on every sample, no masking involved
    assert clean_fit.bouc_wen == direct.model and clean_fit.bw_rmse == direct.rmse
    ex = read_timeseries(ROOT / "fsmtune" / "data" / "examples" / "hysteresis_loop.csv")
    for col in (ex.input, ex.output):
        assert not glitch_mask(col).any()
    # very unequal amplitude blocks are not glitches either (the largest holds 1/3 of the log)
    tt, uu = mk.excitation((0.1, 1.0, 100.0), 10.0, 2000.0, 2)
    assert not glitch_mask(uu).any() and not glitch_mask(TRUE.simulate(uu)).any()


def test_glitch_with_output_lag_drops_the_pair_that_holds_it():
    t, u, y = _log()
    clean = identify_hysteresis(TimeSeries(t, u, y.copy()), output_lag=3)
    k = 700
    y[k] = 1e20
    fit = identify_hysteresis(TimeSeries(t, u, y), output_lag=3)
    assert fit.masked_rows == ({"sample": k + 1, "column": "output", "value": 1e20},)
    for name in ("d_p", "alpha", "n"):
        assert _rel(getattr(fit.bouc_wen, name), getattr(clean.bouc_wen, name)) < 0.01, name
    assert _rel(fit.bw_rmse, clean.bw_rmse) < 0.05


def test_many_glitches_are_refused_naming_the_column():
    t, u, y = _log()
    y[100:100 + t.size // 50] = 1e20
    with pytest.raises(InputError, match=r"glitch samples .*more than 1 ?%.*sample 101 = 1e\+20") as exc:
        identify_hysteresis(TimeSeries(t, u, y))
    assert exc.value.column == "output"


def test_a_fit_with_a_non_finite_error_is_never_accepted(monkeypatch):
    real = hmod.fit_bouc_wen

    def nan_fit(u, y):
        r = real(u, y)
        return type(r)(r.model, r.offset, math.nan, math.nan, r.nfev)

    monkeypatch.setattr(hmod, "fit_bouc_wen", nan_fit)
    t, u, y = _log()
    for model in ("bouc-wen", "pi"):  # not even when the other model is the one marked
        with pytest.raises(AcceptanceError, match="not finite"):
            identify_hysteresis(TimeSeries(t, u, y), model=model)


# ---- primitives, budgets, docs ------------------------------------------------------------

def test_primitives_on_values_json_can_hold():
    with pytest.raises(InputError, match="must be finite"):
        v.number(10 ** 400, key="x")              # an integer beyond the float range
    with pytest.raises(InputError, match=r"out of range \(allowed: \[0, 100\]\)"):
        v.integer(10 ** 400, key="x", lo=0, hi=100)
    with pytest.raises(InputError, match="expected a number, got boolean true"):
        v.number(True, key="x")
    assert v.integer(3.0, key="x") == 3
    with pytest.raises(InputError, match=r"n: inf simulated samples exceed the limit of 2e\+07"):
        v.check_samples(math.inf, key="n")
    assert v.check_samples(v.LIMITS["samples"][1]) == v.LIMITS["samples"][1]


def test_budgets_are_checked():
    for b in BUDGETS.values():
        assert check_budget(b)
    for bad, needle in (({"popsize": 1e9}, r"budget.popsize: 1000000000 out of range \(allowed: \[1, 100\]\)"),
                        ({"maxiter_polish": [10 ** 6]}, r"budget.maxiter_polish\[0\]"),
                        ({"maxiter_polish": []}, "1 to 5"), ({"jit": 1}, "true or false"),
                        ({"eps": [0.0]}, r"budget.eps"), ({"popsise": 5}, "unknown key 'popsise'")):
        with pytest.raises(InputError, match=needle):
            check_budget(bad, path="--budget")


def test_docs_limits_lists_every_stated_limit():
    text = (ROOT / "docs" / "limits.md").read_text()
    rows = set(re.findall(r"^\| `([a-z_]+)` \|", text, flags=re.M))
    assert rows == set(v.LIMITS)


# ---- property: a scenario file loads to valid scenarios or is an InputError ----------------

_weird = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True), st.integers(-10 ** 30, 10 ** 30),
    st.booleans(), st.text(max_size=5), st.none(), st.just([]), st.just({}),
    st.sampled_from([0, 1, 1e-3, 0.5, 4.0, 100, 1e7, -1, 2 ** 32]),
)
_sine = st.one_of(st.fixed_dictionaries({"amplitude": _weird, "freq_hz": _weird}),
                  st.fixed_dictionaries({"amplitude": st.floats(-100, 100), "freq_hz": st.floats(0, 50),
                                         "phase_rad": _weird}),
                  _weird)
_good_sine = st.fixed_dictionaries({"amplitude": st.floats(-100, 100), "freq_hz": st.floats(0, 50)})
_good = {
    "name": st.text(min_size=1, max_size=6).filter(str.strip),
    "topology": st.sampled_from(["ccd", "tracking"]),
    "reference": st.lists(_good_sine, max_size=2), "beam": st.lists(_good_sine, max_size=2),
    "disturbance": st.lists(_good_sine, max_size=2),
    "reference_offset": st.floats(-10, 10), "disturbance_x1": st.floats(-10, 10),
    "disturbance_x2": st.floats(-10, 10), "disturbance_noise": st.floats(0, 5),
    "disturbance_noise_hold_s": st.sampled_from([1e-3, 5e-3]),
    "duration_s": st.floats(0.01, 2.0), "ts_s": st.sampled_from([1e-3, 5e-4, 2e-3]),
    "delay_frames": st.integers(0, 3), "noise_rms": st.floats(0, 1),
    "metric_start_s": st.floats(0, 0.005), "ilc_trial_len": st.integers(0, 100),
    "seed": st.integers(0, 100), "substeps": st.integers(0, 4), "bogus": st.just(1),
}
_bad = st.one_of(_weird, st.lists(_sine, max_size=3))


def _value_for(key):
    # mostly admissible values, so that the loader also succeeds and its result is checked
    return st.one_of(_good[key], _good[key], _good[key], _bad)


_scenario = st.sets(st.sampled_from(sorted(v.SCENARIO_KEYS) + ["bogus"]), max_size=8).flatmap(
    lambda ks: st.fixed_dictionaries({k: _value_for(k) for k in sorted(ks | {"name"})}))


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(_scenario, min_size=1, max_size=2))
def test_scenario_loader_returns_valid_scenarios_or_input_error(items):
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "s.json"
        p.write_text(json.dumps({"scenario": items}))
        try:
            scs = load_scenarios(p)
        except InputError as exc:
            assert str(p) in str(exc)
            return
    lo, hi = v.LIMITS["samples"]
    for sc in scs:
        assert isinstance(sc, Scenario)
        assert sc.n_samples * sc.n_substeps <= hi
        for f in ("duration_s", "ts_s", "noise_rms", "disturbance_noise", "metric_start_s"):
            assert math.isfinite(getattr(sc, f)) and not isinstance(getattr(sc, f), bool)
        assert 0 <= sc.metric_start_s < sc.duration_s
        assert all(math.isfinite(s.amplitude) and math.isfinite(s.freq_hz)
                   for s in sc.beam + sc.reference + sc.disturbance)
