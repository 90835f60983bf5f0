"""The tuner's fast linear checks against the independent construction of tune.analysis."""
import math

import numpy as np
import pytest

from fsmtune.controllers.base import ParamSet
from fsmtune.plant import PAPER_PLANT
from fsmtune.sim.analysis import closed_loop_ss, ilc_norm, sensitivity_peak
from fsmtune.tune.constraints import LinearChecks
from fsmtune.sim.scenarios import paper_table1
from fsmtune.tune.space import Var, bandwidth_start, feedback_spaces, ilc_spaces, paper_start

K = PAPER_PLANT.k


def _integ(arch=None, p=0.3, q=0):
    gains = {"g": 0.34, "g2": 0.05, "k": K}
    opts = {}
    if arch:
        gains.update(ilc_p=p, ilc_lead=2, ilc_gamma=0.0, ilc_q_halfwidth=q)
        opts = {"ilc": True, "ilc_arch": arch, "ilc_forget": "none"}
    return ParamSet("integrator", gains=gains, options=opts)


ADRC = ParamSet("improved-adrc", gains={"w0": 2.0, "b0": 1.0, "c": 2.0, "lambda1": 12.0, "mu1": 15.0},
                options={"eso_model": "none", "eso_disc": "euler"})


@pytest.mark.parametrize("ps,free", [(_integ(), ("g", "g2")), (ADRC, ("w0", "b0", "c", "lambda1"))])
def test_ms_and_closed_loop_match_analysis(ps, free):
    lc = LinearChecks(PAPER_PLANT, ps, free)
    p = [ps.gains[f] for f in free]
    A, B, C, D = lc.closed_loop(p)
    A2, B2, C2, D2 = closed_loop_ss(PAPER_PLANT, ps)
    for m1, m2 in ((A, A2), (B, B2), (C, C2), (D, D2)):
        np.testing.assert_allclose(m1, m2, rtol=1e-12, atol=1e-9)
    v = lc(p)
    assert v.stable
    # a coarser grid refined at the peak: within 0.1 % of the report's dense grid
    assert v.ms == pytest.approx(sensitivity_peak(PAPER_PLANT, ps), rel=1e-3)


def test_integrator_ms_of_control_md():
    lc = LinearChecks(PAPER_PLANT, _integ(), ("g", "g2"))
    assert lc([0.34, 0.05]).ms == pytest.approx(1.97, abs=0.01)
    assert lc([0.9, 0.05]).ms == pytest.approx(27.7, rel=0.02)


@pytest.mark.parametrize("arch,q", [("serial", 0), ("parallel", 0), ("serial", 2)])
def test_ilc_norm_matches_lifted_matrix(arch, q):
    ps = _integ(arch, q=q)
    scs = paper_table1()
    lc = LinearChecks(PAPER_PLANT, ps, ("g", "g2"), trial_lens=[sc.trial_len for sc in scs])
    v = lc([0.34, 0.05])
    ref = [ilc_norm(PAPER_PLANT, ps, sc) for sc in scs]
    np.testing.assert_allclose(v.ilc_norms, ref, rtol=1e-9)


def test_unstable_loop_and_eso_radius():
    lc = LinearChecks(PAPER_PLANT, ADRC, ("w0", "b0", "c", "lambda1"))
    v = lc([2.0, 1e-3, 2.0, 12.0])  # tiny b0: enormous loop gain
    assert not v.stable and math.isinf(v.ms)
    # Euler ESO with f0 = 0: error poles at 1 − w0·Ts (triple), Schur-stable iff w0·Ts < 2
    assert lc.eso_radius([500.0, 1.0, 2.0, 12.0]) == pytest.approx(0.5, rel=1e-4)  # defective: eig error ~ eps^(1/3)
    assert lc.eso_radius([2500.0, 1.0, 2.0, 12.0]) == pytest.approx(1.5, rel=1e-4)


def test_variant_radii_see_the_extra_delay():
    # the integrator at g = 0.9 (Ms = 27.7) is close to instability: one more frame destabilises it
    lc = LinearChecks(PAPER_PLANT, _integ(), ("g", "g2"), variants=[(PAPER_PLANT, 1), (PAPER_PLANT, 2)])
    r1, r2 = lc.variant_radii([0.9, 0.05])
    assert r1 < 1.0 < r2
    assert r1 == pytest.approx(lc([0.9, 0.05]).rho_cl, rel=1e-12)


def test_var_log_map_and_starts_inside_bounds():
    v = Var("w0", 1.0, 1e3)
    assert v.to_unit(10.0) == pytest.approx(1 / 3)
    assert v.from_unit(v.to_unit(123.4)) == pytest.approx(123.4)
    assert v.from_unit(2.0) == 1e3 and v.to_unit(1e-9) == 0.0
    for kind in ("integrator", "pid", "adrc", "improved-adrc", "improved-adrc-ilc"):
        for sp in feedback_spaces(kind, PAPER_PLANT):
            for start in (bandwidth_start(sp, PAPER_PLANT, 1e-3, 1), paper_start(sp)):
                if start is None:
                    continue
                assert set(start) == set(sp.names)
                x = sp.to_unit(start)
                assert np.all((x >= 0) & (x <= 1))
    # the Euler ESO stability limit bounds w0
    sp = feedback_spaces("improved-adrc", PAPER_PLANT, ts_s=1e-3)[0]
    assert dict(zip(sp.names, sp.from_unit(np.ones(sp.dim))))["w0"] < 2.0 / 1e-3


def test_ilc_spaces_enumerate_architectures():
    sps = ilc_spaces("improved-adrc-ilc", {"w0": 2.0}, {"eso_model": "none"}, delay_frames=1)
    archs = {s.options["ilc_arch"] for s in sps}
    leads = {s.fixed["ilc_lead"] for s in sps}
    assert archs == {"serial", "parallel"} and leads == {1.0, 2.0, 3.0}
    assert all(s.options["ilc"] for s in sps)


def test_sinc_q_filters_follow_the_top_frequency_and_fit_the_trial():
    from fsmtune.tune.space import sinc_q_filters

    scs = paper_table1()
    assert sinc_q_filters(scs, 1e-3, 200) == ((27, 45.0), (20, 60.0))
    assert sinc_q_filters(scs, 1e-3, 0) == ()  # a 50-sample trial at 20 Hz: too short
    assert sinc_q_filters(scs[:1], 1e-3, 1000) == ((107, 11.25), (80, 15.0))  # 5 Hz alone
    assert sinc_q_filters(scs[:1], 1e-3, 0) == ()  # 215 taps on its own 200-sample trial
    sps = ilc_spaces("improved-adrc-ilc", {"w0": 2.0}, {"eso_model": "none"}, delay_frames=1,
                     trial_len=200, q_filters=sinc_q_filters(scs, 1e-3, 200))
    sinc = [s for s in sps if s.fixed["ilc_q_cutoff_hz"] > 0]
    assert len(sps) == 84 and len(sinc) == 24
    assert {(s.fixed["ilc_q_halfwidth"], s.fixed["ilc_q_cutoff_hz"]) for s in sinc} == {(27.0, 45.0), (20.0, 60.0)}
    assert all("s45" in s.label or "s60" in s.label for s in sinc)


def test_variant_ilc_norms_match_analysis_on_the_variant_plant():
    ps = _integ("serial", p=0.3, q=2)
    scs = paper_table1()
    k13 = PAPER_PLANT.scaled(k=1.3)
    lc = LinearChecks(PAPER_PLANT, ps, ("g", "g2"), trial_lens=[200, 50],
                      variants=[(PAPER_PLANT, 1), (k13, 1)])
    nom, var = lc.variant_ilc_norms([0.34, 0.05])
    assert nom == pytest.approx(max(lc([0.34, 0.05]).ilc_norms), rel=1e-12)
    ref = max(ilc_norm(k13, ps, sc) for sc in (scs[0], scs[3]))
    assert var == pytest.approx(ref, rel=1e-9)


def test_ilc_norm_keeps_each_loops_response_and_never_a_stale_one():
    # the learning stage varies gains that do not enter the loop: the response is kept per
    # loop; a changed loop (feedback gains, a variant) must still get its own
    ps = _integ("parallel", q=2)
    scs = paper_table1()
    n = scs[0].trial_len
    lc = LinearChecks(PAPER_PLANT, ps, ("g", "g2"), trial_lens=[n], variants=[(PAPER_PLANT, 2)])
    points = [([0.34, 0.05], {"ilc_p": 0.2}), ([0.34, 0.05], {"ilc_p": 0.6}),
              ([0.20, 0.03], {"ilc_p": 0.2}), ([0.34, 0.05], {"ilc_p": 0.2})]
    for pv, extra in points:
        fresh = LinearChecks(PAPER_PLANT, ps, ("g", "g2"), trial_lens=[n], variants=[(PAPER_PLANT, 2)])
        assert lc.ilc_norm(pv, n, ilc_gains=extra) == fresh.ilc_norm(pv, n, ilc_gains=extra)
        assert lc.variant_ilc_norms(pv, extra) == fresh.variant_ilc_norms(pv, extra)
    assert lc.ilc_norm([0.34, 0.05], n, ilc_gains={"ilc_p": 0.2}) != lc.ilc_norm(
        [0.34, 0.05], n, ilc_gains={"ilc_p": 0.6})
