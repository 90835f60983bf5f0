"""params.json: presets, load_params errors, params_document round trip."""
import json
import math

import pytest

from fsmtune._io import write_json
from fsmtune.controllers.base import NUMPY, ParamSet
from fsmtune.controllers.presets import PARAMS_SCHEMA, PRESETS, load_params, params_document
from fsmtune.errors import InputError


def test_presets_load_by_name():
    for name in PRESETS:
        assert load_params(name) == PRESETS[name]
    with pytest.raises(InputError, match="paper:nope.*valid"):
        load_params("paper:nope")


@pytest.mark.parametrize("name", sorted(PRESETS))
def test_document_round_trips(tmp_path, name):
    ps = PRESETS[name]
    doc = params_document(ps, predicted={"scenarios": []}, solver={"status": "ok"})
    assert doc["schema"] == PARAMS_SCHEMA and doc["controller"] == ps.controller
    assert doc["u_max"] is None and doc["gains"]["beta01"] == 30.0 and doc["gains"]["beta03"] == 1000.0
    assert doc["solver"] == {"status": "ok"} and "baseline" not in doc
    p = write_json(tmp_path / "params.json", doc)
    back = load_params(p)
    assert back.controller == ps.controller and back.ts_s == ps.ts_s
    assert back.delay_frames == ps.delay_frames and math.isinf(back.u_max)
    assert dict(back.gains) == pytest.approx(dict(ps.gains))  # derived entries dropped
    assert back.law.derive(NUMPY, back, back.gains)["eso_l_2"] == pytest.approx(
        ps.law.derive(NUMPY, ps, ps.gains)["eso_l_2"])


def test_every_option_round_trips(tmp_path):
    ps = ParamSet("improved-adrc", delay_frames=2,
                  options={"eso_model": "none", "eso_disc": "zoh", "eso_form": "han",
                           "eso_delay_comp": True, "adaptive": "eq20"})
    back = load_params(write_json(tmp_path / "p.json", params_document(ps)))
    assert dict(back.options) == {**ps.law.default_options, **dict(ps.options)}


def test_integrator_with_ilc_round_trips(tmp_path):
    ps = ParamSet("integrator", u_max=10.0, gains={"g": 0.34, "g2": 0.05, "k": 1.59, "ilc_p": 0.3,
                                                    "ilc_gamma": 0.0, "ilc_lead": 2.0},
                  options={"ilc": True, "ilc_arch": "serial", "ilc_forget": "none"})
    back = load_params(write_json(tmp_path / "p.json", params_document(ps)))
    assert back.gains["ilc_p"] == 0.3 and back.options["ilc_arch"] == "serial" and back.u_max == 10.0


def _write(tmp_path, **over):
    doc = {"schema": PARAMS_SCHEMA, "controller": "pid", "ts_s": 1e-3, "delay_frames": 1,
           "u_max": None, "gains": {"kp": 0.1}, "options": {}}
    doc.update(over)
    p = tmp_path / "params.json"
    p.write_text(json.dumps(doc))
    return p


@pytest.mark.parametrize("over,msg", [
    ({"schema": "fsmtune.plant/1"}, "not a parameter file"),
    ({"controller": "lqr"}, "unknown controller 'lqr'; valid: adrc"),
    ({"gains": {"kp": "big"}}, r"gains.kp: expected a number, got string 'big' \(allowed: \(-inf, inf\)\)"),
    ({"gains": {"w0": 10.0}}, "unknown gain 'w0' for pid; valid: kp"),
    ({"options": {"colour": "red"}}, "unknown option 'colour'"),
    ({"controller": "improved-adrc", "gains": {}, "options": {"eso_disc": "rk4"}}, "eso_disc='rk4'.*valid"),
    ({"ts_s": -1.0}, r"ts_s: -1 out of range \(allowed: \[1e-06, 1\]\)"),
    ({"u_max": "none"}, "u_max .a number or null.: expected a number, got string 'none'"),
])
def test_bad_params_files_name_the_file(tmp_path, over, msg):
    p = _write(tmp_path, **over)
    with pytest.raises(InputError, match=msg) as exc:
        load_params(p)
    assert str(p) in str(exc.value)


def test_missing_and_broken_files(tmp_path):
    with pytest.raises(InputError, match="file not found"):
        load_params(tmp_path / "nope.json")
    bad = tmp_path / "bad.json"
    bad.write_text("{\n  \"schema\": ,\n}")
    with pytest.raises(InputError, match="row 2"):
        load_params(bad)
