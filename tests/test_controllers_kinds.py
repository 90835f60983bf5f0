"""Every controller kind: registry, derive, numpy vs CasADi, signs, presets
(docs/controllers.md)."""
import math

import numpy as np
import pytest

from fsmtune.controllers.base import KINDS, NUMPY, ParamSet, casadi_ops, caveats, get_law
from fsmtune.controllers.presets import PRESETS

# every kind plus the option variants whose step code differs
VARIANTS = [ParamSet(k) for k in KINDS] + [
    ParamSet("improved-adrc", options={"eso_disc": "zoh"}),
    ParamSet("improved-adrc", options={"eso_model": "none", "eso_disc": "zoh"}, gains={"b0": 300.0}),
    ParamSet("improved-adrc", delay_frames=2, options={"eso_disc": "zoh", "eso_delay_comp": True}),
    ParamSet("improved-adrc", options={"adaptive": "eq20"}),
    ParamSet("adrc", options={"eso_disc": "zoh"}),
    ParamSet("pid", u_max=0.5, gains={"kd": 1e-4}),
    ParamSet("improved-adrc", u_max=2e-4),
] + list(PRESETS.values())


def _id(ps):
    return f"{ps.controller}-{dict(ps.options)}-D{ps.delay_frames}"


def test_every_spec_kind_is_registered():
    assert set(KINDS) == {"adrc", "improved-adrc", "improved-adrc-ilc", "pid", "integrator"}
    for k in KINDS:
        law = get_law(k)
        assert law.name == k
        assert set(law.gain_names) <= set(law.defaults) | {"ilc_lead"}


@pytest.mark.parametrize("ps", VARIANTS, ids=_id)
def test_derive_is_finite_with_numpy(ps):
    g = ps.law.derive(NUMPY, ps, ps.gains)
    vals = [float(v) for v in g.values()]
    assert all(math.isfinite(v) for v in vals)


@pytest.mark.parametrize("ps", VARIANTS, ids=_id)
def test_numpy_and_casadi_steps_agree_open_loop(ps):
    """One CasADi Function of ``step`` (exact ops) against the numpy step on 1000 random inputs.

    Variants whose controller is unstable on its own (zoh ESO with the plant model, see
    ``caveats``) grow exponentially open loop; they are compared while finite (>= 20 samples)."""
    import casadi as ca

    law = ps.law
    ops = casadi_ops()
    n = law.state_size(ps)
    xs = ca.SX.sym("x", n)
    r, y, uff = ca.SX.sym("r"), ca.SX.sym("y"), ca.SX.sym("uff")
    xn, u = law.step(ops, ps, law.derive(ops, ps, ps.gains), [xs[i] for i in range(n)], r, y, uff)
    f = ca.Function("f", [xs, r, y, uff], [ca.vertcat(*xn), u])
    g = law.derive(NUMPY, ps, ps.gains)
    rng = np.random.default_rng(1)
    x_np = law.init_state(ps)
    x_ca = law.init_state(ps)
    k = 0
    for k in range(1000):
        if np.max(np.abs(x_np)) > 1e200:
            break
        rr, yy, ff = rng.normal(), 0.3 * rng.normal(), 1e-3 * rng.normal()
        x_np, u_np = law.step(NUMPY, ps, g, x_np, rr, yy, ff)
        x_np = np.array([float(v) for v in x_np])
        xc, uc = f(x_ca, rr, yy, ff)
        x_ca = np.array(xc).ravel()
        scale = 1.0 + np.abs(x_np)
        assert np.all(np.abs(x_ca - x_np) <= 1e-9 * scale), k
        assert abs(float(uc) - float(u_np)) <= 1e-9 * (1.0 + abs(float(u_np)))
    assert k >= 20


@pytest.mark.parametrize("kind", sorted(KINDS))
def test_sign_of_u_follows_the_error(kind):
    """pyadrc habit: a positive reference step with the output at rest gives u > 0, and the law
    is odd — negating r and y negates u exactly (plant gain b0 > 0)."""
    ps = ParamSet(kind)
    law = ps.law
    g = law.derive(NUMPY, ps, {})
    xp, xm = law.init_state(ps), law.init_state(ps)
    for k in range(20):
        xp, up = law.step(NUMPY, ps, g, xp, 1.0, 0.0)
        xm, um = law.step(NUMPY, ps, g, xm, -1.0, 0.0)
        assert float(up) > 0, (kind, k)
        assert float(um) == pytest.approx(-float(up), rel=1e-12)


@pytest.mark.parametrize("kind", sorted(KINDS))
def test_sign_of_u_against_a_measured_offset(kind):
    """Output above a zero reference: the feedback pushes down (u < 0) — with the ESO's model part
    off, since with f0 = −a0·z1 the law also cancels the plant's spring and the sign of u then
    depends on a0 against the feedback gains."""
    ps = ParamSet(kind, options={"eso_model": "none"} if "adrc" in kind else {})
    law = ps.law
    g = law.derive(NUMPY, ps, {"b0": 300.0} if "adrc" in kind else {})
    x = law.init_state(ps)
    for k in range(20):
        x, u = law.step(NUMPY, ps, g, x, 0.0, 1.0)
        if k >= 1:
            assert float(u) < 0, (kind, k)


def test_presets_are_the_paper_gains():
    ps = PRESETS["paper:improved-adrc"]
    want = dict(r=50, h=0.01, w0=10, c=100, lambda1=200, mu1=300, p1=7, q1=5, gamma1=1,
                b0=2.26e7, a0=1.42e7, a1=6.03e3)
    assert {k: ps.gains[k] for k in want} == pytest.approx(want)
    assert (ps.ts_s, ps.delay_frames) == (1e-3, 1)
    assert ps.options["eso_model"] == "plant" and ps.options["eso_disc"] == "euler"
    pi = PRESETS["paper:improved-adrc-ilc"]
    assert (pi.gains["ilc_p"], pi.gains["ilc_gamma"], pi.gains["ilc_lead"]) == (1.0, 0.5, 2.0)
    assert pi.options["ilc"] is True


def test_the_paper_preset_reports_its_unstable_observer():
    msgs = caveats(PRESETS["paper:improved-adrc"])
    assert len(msgs) == 1 and "unstable on its own" in msgs[0]
    zoh = caveats(PRESETS["paper:improved-adrc"].with_options(eso_disc="zoh"))
    assert len(zoh) == 1 and "controller on its own" in zoh[0]  # observer fine, law+model not
    assert caveats(ParamSet("improved-adrc", gains={"b0": 300.0},
                            options={"eso_model": "none", "eso_disc": "zoh"})) == []
    assert caveats(ParamSet("integrator")) == [] and caveats(ParamSet("pid")) == []


@pytest.mark.parametrize("kind", sorted(KINDS))
def test_smooth_tuner_ops_approach_the_exact_law(kind):
    """``casadi_ops(eps)`` (the tuner's smooth surrogates, with gradients through sgn, |.| and
    sig) gives the exact law back as eps -> 0, away from the switching surfaces."""
    import casadi as ca

    ps = ParamSet(kind)
    law = ps.law
    n = law.state_size(ps)
    xs, r, y = ca.SX.sym("x", n), ca.SX.sym("r"), ca.SX.sym("y")
    fs = {}
    for eps in (None, 1e-9):
        ops = casadi_ops(eps=eps)
        xn, u = law.step(ops, ps, law.derive(ops, ps, ps.gains), [xs[i] for i in range(n)], r, y)
        fs[eps] = ca.Function("f", [xs, r, y], [ca.vertcat(*xn), u])
        # the smooth variant has a non-zero gradient w.r.t. the measurement
    grad = ca.Function("g", [xs, r, y], [ca.jacobian(fs[1e-9](xs, r, y)[1], y)])
    rng = np.random.default_rng(4)
    x = law.init_state(ps)
    for k in range(300):
        rr, yy = rng.normal(), 0.3 * rng.normal()
        xe, ue = fs[None](x, rr, yy)
        xsm, usm = fs[1e-9](x, rr, yy)
        assert float(usm) == pytest.approx(float(ue), rel=1e-6, abs=1e-12)
        x = np.array(xe).ravel()
    assert float(grad(x, 0.1, 0.2)) != 0.0


@pytest.mark.parametrize("ps", VARIANTS, ids=_id)
def test_state_names_describe_the_state(ps):
    law = ps.law
    names = law.state_names(ps)
    assert len(names) == law.state_size(ps) == law.init_state(ps).size and len(set(names)) == len(names)


@pytest.mark.parametrize("kind", ["adrc", "improved-adrc", "pid", "integrator"])
def test_ilc_can_be_added_to_any_feedback_kind(kind):
    ps = ParamSet(kind, delay_frames=2, options={"ilc": True, "ilc_arch": "serial"},
                  gains={"ilc_p": 0.2})
    g = ps.law.derive(NUMPY, ps, ps.gains)
    assert g["ilc_p"] == 0.2 and g["ilc_lead"] == 3.0 and g["ilc_q_0"] == 1.0
    assert "ilc_p" not in ParamSet(kind).law.derive(NUMPY, ParamSet(kind), {})
