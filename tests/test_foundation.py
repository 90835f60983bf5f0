"""The shared pieces: errors, atomic writes, the plant preset, the law protocol on both ops."""
import json
import math

import numpy as np
import pytest

from fsmtune._io import atomic_write_text, dumps_json, read_json
from fsmtune.controllers.base import NUMPY, ParamSet, casadi_ops, get_law
from fsmtune.errors import InputError
from fsmtune.plant import PAPER_PLANT, PlantModel, load_plant


def test_paper_plant_matches_the_paper():
    # docs/model.md#the-plant: a0 = 1.42e7, a1 = 6.03e3, b = 2.26e7 -> wn 3768 rad/s, zeta 0.80,
    # k 1.59
    assert PAPER_PLANT.a0 == pytest.approx(1.42e7, rel=1e-12)
    assert PAPER_PLANT.a1 == pytest.approx(6.03e3, rel=1e-12)
    assert PAPER_PLANT.b == pytest.approx(2.26e7, rel=1e-12)
    assert PAPER_PLANT.wn_rad_s == pytest.approx(3768, abs=1)
    assert PAPER_PLANT.zeta == pytest.approx(0.80, abs=0.001)
    assert PAPER_PLANT.k == pytest.approx(1.59, abs=0.005)
    assert load_plant("paper") is PAPER_PLANT


def test_plant_json_round_trip(tmp_path):
    p = PlantModel(2.0, 1000.0, 0.3, 1e-3)
    f = tmp_path / "plant.json"
    f.write_text(json.dumps({"schema": "fsmtune.plant/1", **p.to_dict()}))
    assert load_plant(f) == p


def test_frequency_response_static_gain_and_delay_phase():
    p = PlantModel(1.5, 2000.0, 0.5, 1e-3)
    h = p.freqresp([1e-3, 2000.0])
    assert abs(h[0] - 1.5) < 1e-5
    # at w = wn the rational part has phase -90 deg; the delay adds -wn*tau
    assert np.angle(h[1] * np.exp(1j * 2000.0 * 1e-3)) == pytest.approx(-math.pi / 2)
    assert abs(h[1]) == pytest.approx(1.5 / (2 * 0.5))


def test_input_error_names_file_row_column():
    e = InputError("log.csv", "not a number", row=7, column="phase_deg")
    assert str(e) == "log.csv, row 7, column 'phase_deg': not a number"
    assert e.exit_code == 2


def test_read_json_reports_line_and_column(tmp_path):
    f = tmp_path / "bad.json"
    f.write_text('{\n  "a": 1,\n  oops\n}')
    with pytest.raises(InputError) as ei:
        read_json(f)
    assert ei.value.row == 3 and "bad.json" in str(ei.value)


def test_atomic_write_leaves_no_partial_file(tmp_path):
    target = tmp_path / "out.json"

    class Boom:
        def encode(self, *_):
            raise RuntimeError("boom")

    with pytest.raises(Exception):
        atomic_write_text(target, Boom())
    assert list(tmp_path.iterdir()) == []
    atomic_write_text(target, "x")
    assert target.read_text() == "x" and len(list(tmp_path.iterdir())) == 1


def test_json_refuses_nothing_but_maps_nonfinite_to_null():
    assert json.loads(dumps_json({"a": np.float64("nan"), "b": np.arange(2)})) == {"a": None, "b": [0, 1]}


def test_param_set_round_trip_and_unknown_kind():
    ps = ParamSet("integrator", 1e-3, 1, 5.0, {"g": 0.9, "g2": 0.05}, {"ilc_arch": "serial"})
    assert ParamSet.from_dict(json.loads(dumps_json(ps))) == ps
    with pytest.raises(ValueError, match="unknown option 'x' for integrator; valid: ilc, "):
        ParamSet("integrator", options={"x": "y"})
    with pytest.raises(ValueError, match="valid:"):
        get_law("nope")


def test_integrator_law_same_on_numpy_and_casadi():
    import casadi as ca

    ps = ParamSet("integrator", u_max=2.0, gains={"g": 0.9, "g2": 0.05, "k": 1.59})
    law = ps.law
    ops = casadi_ops()
    xs, r, y = ca.SX.sym("x", 2), ca.SX.sym("r"), ca.SX.sym("y")
    xn, u = law.step(ops, ps, law.derive(ops, ps, ps.gains), xs, r, y)
    f = ca.Function("f", [xs, r, y], [ca.vertcat(*xn), u])
    g = law.derive(NUMPY, ps, ps.gains)
    x_np = law.init_state(ps)
    x_ca = law.init_state(ps)
    rng = np.random.default_rng(0)
    for _ in range(200):
        rr, yy = rng.normal(), rng.normal()
        x_np, u_np = law.step(NUMPY, ps, g, x_np, rr, yy)
        x_np = np.array(x_np, dtype=float)
        xc, uc = f(x_ca, rr, yy)
        x_ca = np.array(xc).ravel()
        assert abs(float(uc) - float(u_np)) <= 1e-12
        assert abs(float(u_np)) <= 2.0  # saturated command, and the stored one (anti-windup)


def test_atomic_write_uses_normal_file_permissions(tmp_path):
    import os

    umask = os.umask(0o022)
    try:
        f = atomic_write_text(tmp_path / "r.html", "x")
    finally:
        os.umask(umask)
    assert (f.stat().st_mode & 0o777) == 0o644  # not mkstemp's private 0600


def test_param_set_pickles_for_process_pools():
    import pickle

    from fsmtune.controllers.presets import PRESETS

    ps = PRESETS["paper:improved-adrc-ilc"]
    assert pickle.loads(pickle.dumps(ps)) == ps
