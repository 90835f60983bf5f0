"""``fsm_gains.h``, the TOML copy and ``fsmtune export`` (docs/formats.md#firmware-c,
docs/cli.md#export)."""
from __future__ import annotations

import json
import math
import re
import subprocess
import tomllib

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fsmtune import __version__
from fsmtune._io import sha256_file, write_json
from fsmtune.cli import main
from fsmtune.controllers.base import ParamSet
from fsmtune.controllers.presets import PRESETS, params_document
from fsmtune.export import c_float, export_c, export_failures, gains_layout, params_to_toml, shipped_source
from fsmtune.export.cbuild import WARN_FLAGS, find_compiler

INF = math.inf
LIN = dict(eso_model="none", eso_disc="zoh", adaptive="bounded")
HAND = dict(w0=20.0, b0=100.0, c=2.0, lambda1=7.0, mu1=0.5, gamma1=0.01, d_max=1.0)


def _fields(text):
    """``{field: [float, ...]}`` parsed from the FSM_GAINS initializer."""
    body = text[text.index("FSM_GAINS = {"):text.index("};")]
    out = {}
    for name, val in re.findall(r"^\s+\.(\w+) = (.*?),?$", body, flags=re.M):
        lits = re.findall(r"[-+0-9.e]+f", val)
        out[name] = [float(x[:-1]) for x in lits]
    return out


# ---- float literals ------------------------------------------------------------------------

@settings(max_examples=300, deadline=None)
@given(st.floats(allow_nan=False, allow_infinity=False, width=32))
def test_float_literal_round_trips_float32(x):
    s = c_float(x)
    assert s.endswith("f") and re.fullmatch(r"-?[0-9]+\.[0-9]*(e[-+][0-9]+)?f", s), s
    assert np.float32(s[:-1]) == np.float32(x)


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf, 1e39])
def test_float_literal_refuses_non_finite(bad):
    with pytest.raises(ValueError):
        c_float(bad)


# ---- header content ------------------------------------------------------------------------

def test_header_structure_for_the_paper_ilc_set(tmp_path):
    paths = export_c("paper:improved-adrc-ilc", tmp_path, ilc_trial_len=200)
    assert [p.name for p in paths] == ["fsm_gains.h", "fsm_ctrl.h", "fsm_ctrl.c"]
    h = paths[0].read_text()
    assert "#ifndef FSM_GAINS_H" in h and "#define FSM_GAINS_H" in h and h.rstrip().endswith("#endif /* FSM_GAINS_H */")
    assert "#include <stdint.h>" in h
    assert f"fsmtune {__version__}" in h and "Sample time: 0.001 s" in h and "Units:" in h
    assert "#define FSM_TS_S 0.001f" in h
    assert re.search(r"#define FSM_ILC_TRIAL_LEN 200\b", h)
    assert "#define FSM_KIND FSM_KIND_IMPROVED_ADRC_ILC" in h
    assert "typedef struct {" in h and "} fsm_gains_t;" in h
    assert "static const fsm_gains_t FSM_GAINS = {" in h
    assert not re.search(r"\b(nan|inf|NAN|INFINITY)\b", h.split("*/", 1)[1])
    # every number of the initializer is a float literal with the f suffix
    body = h[h.index("FSM_GAINS = {"):h.index("};")]
    for tok in re.findall(r"(?<![\w.])[-+]?[0-9][0-9.e+-]*\w*", body):
        assert tok.endswith("f"), tok
    # the shipped files are copied byte for byte with the default prefix
    assert paths[1].read_text() == shipped_source("fsm_ctrl.h")
    assert paths[2].read_text() == shipped_source("fsm_ctrl.c")
    f = _fields(h)
    # paper's Euler ESO: Ad = I + Ts·A with a0, a1; L = Ts·[3w0, 3w0², w0³]; 1/b0; q1/p1 = 5/7
    assert f["eso_ad"] == pytest.approx([1, 1e-3, 0, -1.42e4, 1 - 6.03, 1e-3, 0, 0, 1], rel=1e-7)
    assert f["eso_l"] == pytest.approx([0.03, 0.3, 1.0], rel=1e-7)
    assert f["eso_bd"] == pytest.approx([0.0, 2.26e4, 0.0], rel=1e-7)
    assert f["ctl_inv_b"] == pytest.approx([1 / 2.26e7], rel=1e-7)
    assert f["smc_q_over_p"] == pytest.approx([5 / 7], rel=1e-7)
    assert f["ilc_gamma_ts"] == pytest.approx([500.0], rel=1e-7)


def test_zoh_observer_matrices_are_the_exact_discretisation(tmp_path):
    """The header's zoh ESO against expm computed here, and its poles at exp(-w0·Ts)."""
    from scipy.linalg import expm

    ps = ParamSet("improved-adrc", 1e-3, 1, INF, {**HAND, "w0": 150.0, "b0": 2.26e7},
                  {"eso_model": "plant", "eso_disc": "zoh"})
    export_c(ps, tmp_path)
    f = _fields((tmp_path / "fsm_gains.h").read_text())
    a0, a1, b0, ts = 1.42e7, 6.03e3, 2.26e7, 1e-3
    M = np.zeros((4, 4))
    M[:3, :3] = [[0, 1, 0], [-a0, -a1, 1], [0, 0, 0]]
    M[1, 3] = 1.0
    E = expm(M * ts)
    Ad = np.array(f["eso_ad"]).reshape(3, 3)
    assert Ad == pytest.approx(E[:3, :3], rel=1e-6, abs=1e-9)
    assert np.array(f["eso_bd"]) == pytest.approx(E[:3, 3] * b0, rel=1e-6, abs=1e-9)
    L = np.array(f["eso_l"])[:, None]
    C = np.array([[1.0, 0.0, 0.0]])
    poles = np.linalg.eigvals(E[:3, :3] - L @ C)  # exact matrices, float32-rounded gain
    assert np.allclose(np.abs(poles), math.exp(-150.0 * ts), atol=2e-3)


@pytest.mark.parametrize("ps, trial, defines", [
    (ParamSet("pid", 1e-3, 1, 5.0, {}, {}), None, {"FSM_ILC_TRIAL_LEN": "0", "FSM_KIND": "FSM_KIND_PID"}),
    (ParamSet("integrator", 5e-4, 1, INF, {}, {}), None, {"FSM_TS_S": "0.0005f", "FSM_ILC_TRIAL_LEN": "0"}),
    (ParamSet("adrc", 1e-3, 1, INF, {}, {}), None, {"FSM_KIND": "FSM_KIND_ADRC", "FSM_ESO_NB": "1"}),
    (ParamSet("improved-adrc", 1e-3, 3, INF, HAND, {**LIN, "eso_delay_comp": True}), None,
     {"FSM_ESO_NB": "3", "FSM_ESO_FORM_CURRENT": "0", "FSM_ADAPTIVE_BOUNDED": "1"}),
    (ParamSet("improved-adrc", 1e-3, 0, INF, HAND, {**LIN, "adaptive": "eq20"}), None,
     {"FSM_ESO_FORM_CURRENT": "1", "FSM_ADAPTIVE_BOUNDED": "0"}),
    (ParamSet("integrator", 1e-3, 1, INF, {"ilc_q_halfwidth": 3},
              {"ilc": True, "ilc_arch": "serial", "ilc_forget": "const"}), 50,
     {"FSM_ILC_TRIAL_LEN": "50", "FSM_ILC_ARCH_SERIAL": "1", "FSM_ILC_Q_LEN": "4",
      "FSM_ILC_FORGET": "FSM_ILC_FORGET_CONST", "FSM_ILC_LEAD": "2"}),
])
def test_defines_follow_the_options(tmp_path, ps, trial, defines):
    export_c(ps, tmp_path, ilc_trial_len=trial)
    h = (tmp_path / "fsm_gains.h").read_text()
    for name, val in defines.items():
        assert re.search(rf"#define {name} {re.escape(val)}(\s|$)", h), (name, val)


def test_q_filter_taps_have_unit_dc_gain(tmp_path):
    ps = ParamSet("integrator", 1e-3, 1, INF, {"ilc_q_halfwidth": 3}, {"ilc": True, "ilc_arch": "serial"})
    export_c(ps, tmp_path, ilc_trial_len=50)
    q = _fields((tmp_path / "fsm_gains.h").read_text())["ilc_q"]
    assert len(q) == 4 and q[0] + 2 * sum(q[1:]) == pytest.approx(1.0, rel=1e-6)
    assert all(a > b > 0 for a, b in zip(q, q[1:]))


def test_ilc_set_without_trial_length_is_bad_input(tmp_path, capsys):
    rc = main(["export", "paper:improved-adrc-ilc", "--c-dir", str(tmp_path / "c")])
    assert rc == 2
    assert "--ilc-trial-len" in capsys.readouterr().err
    assert not (tmp_path / "c").exists() or not any((tmp_path / "c").iterdir())


# ---- refusals (exit 3, nothing written) ----------------------------------------------------

def _doc(ps, **sections):
    return params_document(ps, **sections)


@pytest.mark.parametrize("mutate, reason", [
    (lambda d: d["gains"].__setitem__("w0", math.nan), "w0"),
    (lambda d: d["gains"].__setitem__("c", math.inf), "'c'"),
    (lambda d: d.__setitem__("predicted", {"schema": "fsmtune.simulation/1",
                                           "scenarios": [{"name": "ccd-5hz", "rmse": None, "max_abs": None,
                                                          "diverged": True}]}), "diverged"),
    (lambda d: d.__setitem__("robustness", {"sensitivity_peak": 1.9, "variants": [
        {"name": "k x0.7", "rmse": {"ccd-5hz": 1.0}, "diverged": True}]}), "diverged"),
    (lambda d: d.__setitem__("solver", {"status": "Solve_Succeeded", "accepted": False}), "accepted"),
    # what `fsmtune tune` records for a rejected set
    (lambda d: d.__setitem__("solver", {"status": "ok", "acceptance": {"accepted": False,
                                                                        "reasons": ["Ms 2.4 > 2"]}}),
     "solver.acceptance.accepted"),
    (lambda d: d["gains"].__setitem__("b0", 1e-46), "ctl_inv_b"),  # 1/b0 overflows float32
])
def test_refuses_non_finite_or_failed_sets(tmp_path, capsys, mutate, reason):
    doc = _doc(PRESETS["paper:improved-adrc"])
    doc["gains"] = {k: v for k, v in doc["gains"].items() if k in ("r", "h", "w0", "b0", "a0", "a1", "c",
                                                                   "lambda1", "mu1", "q1", "p1", "gamma1", "d_max")}
    mutate(doc)
    p = tmp_path / "params.json"
    p.write_text(json.dumps(doc))  # json writes NaN/Infinity: the reader must still refuse them
    out = tmp_path / "c"
    rc = main(["export", str(p), "--c-dir", str(out), "--toml", str(tmp_path / "p.toml"), "--json"])
    cap = capsys.readouterr()
    assert rc == 3, cap.err
    assert reason in cap.err
    assert not (tmp_path / "p.toml").exists()
    assert not out.exists() or not any(out.iterdir())


def test_accepts_a_clean_tuned_looking_document():
    doc = _doc(PRESETS["paper:improved-adrc"],
               predicted={"schema": "fsmtune.simulation/1",
                          "scenarios": [{"name": "ccd-5hz", "rmse": 1.0, "max_abs": 2.0, "diverged": False}]},
               robustness={"sensitivity_peak": 1.9, "variants": [{"name": "k x0.7", "diverged": False}]},
               solver={"status": "Solve_Succeeded", "iterations": 12,
                       "acceptance": {"accepted": True, "reasons": []},
                       "candidates": [{"start": "paper", "accepted": False, "reasons": ["diverged"]}]})
    assert export_failures(doc) == []  # a rejected candidate in the history is not a verdict


# ---- CLI, TOML, prefix ---------------------------------------------------------------------

def test_cli_export_writes_files_and_json(tmp_path, capsys):
    src = tmp_path / "params.json"
    write_json(src, _doc(ParamSet("improved-adrc", 1e-3, 1, 10.0, HAND, LIN)))
    rc = main(["export", str(src), "--c-dir", str(tmp_path / "c"), "--toml", str(tmp_path / "p.toml"), "--json"])
    cap = capsys.readouterr()
    assert rc == 0, cap.err
    summary = json.loads(cap.out)
    names = [p["path"].rsplit("/", 1)[1] for p in summary["files"]]
    assert names == ["fsm_gains.h", "fsm_ctrl.h", "fsm_ctrl.c", "p.toml"]
    h = (tmp_path / "c" / "fsm_gains.h").read_text()
    assert sha256_file(src) in h
    assert "improved-adrc" in cap.err


def test_toml_copy_reads_back_to_the_same_document(tmp_path):
    doc = _doc(PRESETS["paper:improved-adrc-ilc"],
               predicted={"schema": "fsmtune.simulation/1",
                          "scenarios": [{"name": "ccd-5hz", "rmse": 0.3, "max_abs": 0.9, "diverged": False,
                                         "trial_rmse": [3.0, 1.0, 0.3]}]},
               robustness={"sensitivity_peak": 1.93, "variants": [
                   {"name": "k x0.7", "rmse": {"ccd-5hz": 0.4, "ccd-10hz": 0.7}, "diverged": False},
                   {"name": "delay +1", "rmse": {"ccd-5hz": 0.9, "ccd-10hz": 1.2}, "diverged": False}]},
               solver={"status": "ok", "note": 'quotes " and \\ backslash', "wall_s": 1.5e-3,
                       "cost": [12.5, 0.25], "iterations": 7})
    text = params_to_toml(doc, "params.json")
    back = tomllib.loads(text)
    expected = {k: v for k, v in doc.items() if v is not None}  # u_max = null has no TOML form
    assert back == expected
    assert "u_max" in text  # ... and the comment says so


def test_prefix_renames_files_and_symbols_so_two_axes_link_together(tmp_path):
    cc = find_compiler()
    if cc is None:
        pytest.skip("no C compiler ($CC, cc, gcc) to link the two axes")
    export_c(ParamSet("improved-adrc", 1e-3, 1, 10.0, HAND, LIN), tmp_path, prefix="fsm_x")
    export_c(ParamSet("pid", 1e-3, 1, 10.0, {}, {}), tmp_path, prefix="fsm_y")
    hx = (tmp_path / "fsm_x_gains.h").read_text()
    assert "FSM_X_GAINS" in hx and "fsm_x_gains_t" in hx
    assert "fsm_x_ctrl_step" in (tmp_path / "fsm_x_ctrl.h").read_text()
    (tmp_path / "main.c").write_text(
        '#include "fsm_x_ctrl.h"\n#include "fsm_y_ctrl.h"\n'
        "static fsm_x_ctrl_t ax;\nstatic fsm_y_ctrl_t ay;\n"
        "int main(void) {\n  float ux, uy;\n  fsm_x_ctrl_init(&ax, &FSM_X_GAINS);\n"
        "  fsm_y_ctrl_init(&ay, &FSM_Y_GAINS);\n  ux = fsm_x_ctrl_step(&ax, 0.0f, 1.0f);\n"
        "  uy = fsm_y_ctrl_step(&ay, 0.0f, 1.0f);\n  return (ux < 0.0f && uy < 0.0f) ? 0 : 1;\n}\n")
    res = subprocess.run([cc, *WARN_FLAGS, "-O2", "main.c", "fsm_x_ctrl.c", "fsm_y_ctrl.c", "-o", "two", "-lm"],
                         cwd=tmp_path, capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    assert subprocess.run([str(tmp_path / "two")]).returncode == 0  # both push back on y = +1


def test_bad_prefix_is_bad_usage(tmp_path, capsys):
    assert main(["export", "paper:improved-adrc", "--c-dir", str(tmp_path), "--prefix", "1bad"]) == 2
    assert "prefix" in capsys.readouterr().err


def test_gains_layout_lists_every_field_of_the_struct(tmp_path):
    lay = gains_layout(PRESETS["paper:improved-adrc"])
    export_c(PRESETS["paper:improved-adrc"], tmp_path)
    h = (tmp_path / "fsm_gains.h").read_text()
    struct = h[h.index("typedef struct {"):h.index("} fsm_gains_t;")]
    declared = re.findall(r"float (\w+)", struct)
    assert declared == [f.name for f in lay.fields] == list(_fields(h))
