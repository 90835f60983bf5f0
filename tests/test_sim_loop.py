"""The sampled closed loop: exact plant, delay convention, the integrator figures of docs/model.md#reference-results,
ILC, hysteresis protocol, numpy oracle vs CasADi fast path."""
import dataclasses
import math

import numpy as np
import pytest
from scipy import signal
from scipy.integrate import solve_ivp

from fsmtune.controllers.base import ParamSet
from fsmtune.plant import PAPER_PLANT, PlantModel
from fsmtune.sim import build_closed_loop, discretise_plant, run_numpy, scenario_data
from fsmtune.sim.scenarios import Scenario, Sine, paper_table1

K = PAPER_PLANT.k


def integrator(g, g2=0.05, **kw):
    gains = {"g": g, "g2": g2, "k": K}
    opts = {}
    if "arch" in kw:
        gains.update(ilc_p=kw["p"], ilc_lead=2, ilc_gamma=0.0)
        opts = {"ilc": True, "ilc_arch": kw["arch"], "ilc_forget": "none"}
    return ParamSet("integrator", gains=gains, options=opts)


def _rmse_numpy(ps, scs, plant=PAPER_PLANT):
    out = []
    for sc in scs:
        sd = scenario_data(plant, sc, 0)
        run = run_numpy(plant, ps, sd)
        out.append(float(np.sqrt(np.mean(run.out[0][sd.mask] ** 2))))
    return np.array(out)


def test_zoh_plant_matches_continuous_step_response():
    # a slower plant than the paper's so that the step response is resolved at the samples
    plant = PlantModel(k=2.0, wn_rad_s=300.0, zeta=0.3)
    ts = 1e-3
    disc = discretise_plant(plant, ts)
    x = np.zeros(2)
    xs = []
    for _ in range(40):
        xs.append(x[0])
        x = disc.Ad @ x + disc.G0 * 1.0
    t = np.arange(40) * ts
    _, y = signal.step(([plant.b], [1, plant.a1, plant.a0]), T=t)
    assert np.max(np.abs(np.array(xs) - y)) < 1e-9 * plant.k


def test_fractional_plant_delay_is_exact():
    plant = PlantModel(k=2.0, wn_rad_s=300.0, zeta=0.3, delay_s=1.4e-3)
    ts = 1e-3
    disc = discretise_plant(plant, ts)
    assert disc.m == 1 and disc.n_vbuf == 2
    hist = [0.0, 0.0, 0.0]  # v_k, v_{k-1}, v_{k-2}
    x = np.zeros(2)
    xs = []
    for k in range(40):
        xs.append(x[0])
        hist = [1.0] + hist[:2]
        x = disc.Ad @ x + disc.G0 * hist[disc.m] + disc.G1 * hist[disc.m + 1]
    t = np.arange(40) * ts
    tf = np.arange(0, 40e-3, 1e-5)
    _, yf = signal.step(([plant.b], [1, plant.a1, plant.a0]), T=tf)
    # the continuous step response delayed by 1.4 ms, at the sample instants
    y = np.array([0.0 if tk < 1.4e-3 else yf[int(round((tk - 1.4e-3) / 1e-5))] for tk in t])
    assert np.max(np.abs(np.array(xs) - y)) < 1e-9 * plant.k


def test_substepped_disturbance_matches_ode():
    plant = PlantModel(k=2.0, wn_rad_s=300.0, zeta=0.3)
    ts, M = 1e-3, 20
    disc = discretise_plant(plant, ts, M, dx2=-25.0)
    f = 40.0
    x = np.zeros(2)
    for k in range(50):
        tm = k * ts + (np.arange(M) + 0.5) * ts / M
        x = disc.Ad @ x + disc.Phi @ (1e4 * np.sin(2 * np.pi * f * tm))
    sol = solve_ivp(lambda t, z: [z[1], -plant.a0 * z[0] - (plant.a1 + 25.0) * z[1]
                                  + 1e4 * np.sin(2 * np.pi * f * t)],
                    (0, 50 * ts), [0, 0], rtol=1e-11, atol=1e-14)
    assert x[0] == pytest.approx(sol.y[0, -1], rel=1e-4)


def test_delay_convention():
    # A beam step at sample 10 shows in e at sample 10 and reaches the controller D frames later;
    # the command it causes (integrator: u jumps at once) moves the mirror from the next sample.
    for D in (0, 1, 3):
        sc = Scenario(name="step", topology="ccd", beam=(Sine(0.0, 1.0),), duration_s=0.03,
                      delay_frames=D)
        sd = dataclasses.replace(scenario_data(PAPER_PLANT, sc), scale=1.0)
        sd.data[1, 10:] = 1.0  # w(t) steps to 1 at t_10
        run = run_numpy(PAPER_PLANT, integrator(0.5, 0.0), sd)
        e, e_seen, u = run.out[0], run.out[1], run.out[2]
        assert e[9] == 0 and e[10] == -1.0
        assert np.all(e_seen[:10 + D] == 0) and e_seen[10 + D] == -1.0
        assert np.all(u[:10 + D] == 0) and u[10 + D] < 0
        assert e[10 + D] == -1.0 and e[11 + D] > -1.0  # first effect one period after u


# docs/model.md#reference-results, item 3: the integrator baseline on paper-table1 (µrad)
@pytest.mark.parametrize("g,ref", [(0.9, [0.73, 1.93, 3.32, 4.73]), (0.34, [0.70, 2.72, 5.94, 10.15])])
def test_integrator_reproduces_control_md(g, ref):
    cl = build_closed_loop(PAPER_PLANT, integrator(g), paper_table1(), free=("g", "g2"))
    got = cl.evaluate()["rmse"]
    assert np.all(np.abs(got / np.array(ref) - 1) < 0.05), got


def test_numpy_and_casadi_agree_integrator():
    scs = paper_table1()[2:]
    ps = integrator(0.9)
    cl = build_closed_loop(PAPER_PLANT, ps, scs, free=("g",), outputs="all")
    res = cl.function(cl.p0)
    for i, sc in enumerate(scs):
        run = run_numpy(PAPER_PLANT, ps, scenario_data(PAPER_PLANT, sc))
        out_ca = np.asarray(res[2 * len(scs) + i])
        assert np.max(np.abs(out_ca - run.out)) < 1e-9


def test_a_pool_shares_data_inputs_and_steps_with_the_same_bits():
    # a cost generated as C takes the scenario data as inputs instead of a constant table: the
    # same bits, identical data under one symbol across loops (the robustness variants of a
    # cost), and loop_data gives the values in the order of the inputs without a build; a
    # variant that differs only in the plant's coefficients shares the step
    from fsmtune.sim import GraphPool, loop_data

    scs = paper_table1()[1:3]
    ps = integrator(0.9)
    ref = build_closed_loop(PAPER_PLANT, ps, scs, free=("g",)).function(np.array([0.5]))
    pool = GraphPool()
    nominal = build_closed_loop(PAPER_PLANT, ps, scs, free=("g",), pool=pool)
    variant = build_closed_loop(PAPER_PLANT.scaled(k=1.3), ps, scs, free=("g",), pool=pool)
    other = build_closed_loop(PAPER_PLANT, ps, scs, free=("g",), seed=4, pool=pool)
    assert len(pool.data) == 2 and len(nominal.data) == 1
    assert variant.data[0][0] is nominal.data[0][0] and other.data[0][0] is not nominal.data[0][0]
    assert nominal.function.n_in() == 2
    got = nominal.function(np.array([0.5]), nominal.data[0][1])
    for a, b in zip(got, ref):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    # the gain variant runs the nominal loop's step with its own coefficients; one more
    # frame of delay is another state, another step
    assert len(pool._steps) == 1
    late = tuple(dataclasses.replace(sc, delay_frames=sc.delay_frames + 1) for sc in scs)
    build_closed_loop(PAPER_PLANT, ps, late, free=("g",), pool=pool)
    assert len(pool._steps) == 2
    alone = build_closed_loop(PAPER_PLANT.scaled(k=1.3), ps, scs, free=("g",)).function(np.array([0.5]))
    shared = variant.function(np.array([0.5]), variant.data[0][1])
    for a, b in zip(shared, alone):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert not np.array_equal(np.asarray(shared[0]), np.asarray(got[0]))
    # a plant of many coefficients keeps them as constants: each loop its own step, even where
    # a freed step's id comes again
    modal = PlantModel.modal([(0.9, 3000.0, 0.6), (0.5, 9000.0, 0.05), (0.3, 14000.0, 0.03),
                              (-0.2, 20000.0, 0.02), (0.1, 26000.0, 0.02)])
    plants = (modal.scaled(k=1.3), modal.scaled(k=0.7))
    want_m = [np.asarray(build_closed_loop(pl, ps, scs, free=("g",)).function(np.array([0.5]))[0])
              for pl in plants]
    mpool = GraphPool()
    for i in range(16):
        got_m = build_closed_loop(plants[i % 2], ps, scs, free=("g",), pool=mpool)
        e = got_m.function(np.array([0.5]), got_m.data[0][1])[0]
        np.testing.assert_array_equal(np.asarray(e), want_m[i % 2])
        del got_m, e
    # and nothing rolled is kept under the id of a step the pool does not keep
    assert not mpool._steps and not mpool._rolled
    again = GraphPool()
    for pl, seed in ((PAPER_PLANT, 0), (PAPER_PLANT.scaled(k=1.3), 0), (PAPER_PLANT, 4)):
        loop_data(pl, ps, scs, seed, again)
    assert list(again.data) == list(pool.data)
    for (_, va), (_, vb) in zip(again.data.values(), pool.data.values()):
        np.testing.assert_array_equal(va, vb)


def test_compiled_learning_loop_is_the_virtual_machines_bit_for_bit(tmp_path, monkeypatch):
    # the tuner compiles a learning loop's trial function and its update (a windowed-sinc Q of
    # 27 taps here); what runs must be the arithmetic of CasADi's own evaluation, to the bit
    monkeypatch.setenv("FSMTUNE_CACHE_DIR", str(tmp_path))
    gains = {"g": 0.34, "g2": 0.05, "k": K, "ilc_p": 0.3, "ilc_lead": 2, "ilc_gamma": 1e-4,
             "ilc_q_halfwidth": 27, "ilc_q_cutoff_hz": 45.0, "ilc_trial_len": 200}
    ps = ParamSet("integrator", gains=gains,
                  options={"ilc": True, "ilc_arch": "serial", "ilc_forget": "none"})
    scs = tuple(dataclasses.replace(s, duration_s=1.0, metric_start_s=0.6) for s in paper_table1()[1:3])
    p = np.array([0.34, 0.3])
    vm = build_closed_loop(PAPER_PLANT, ps, scs, free=("g", "ilc_p"), jit=False).function(p)
    cc = build_closed_loop(PAPER_PLANT, ps, scs, free=("g", "ilc_p"), jit=True).function(p)
    assert any(f.name.startswith("fsmtune_ilc_update") for f in (tmp_path / "compiled").glob("*.so"))
    for a, b in zip(cc, vm):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


@pytest.mark.parametrize("arch,p", [("serial", 0.3), ("parallel", 0.3 / K)])
def test_ilc_on_integrator_numpy_equals_casadi(arch, p):
    ps = integrator(0.34, arch=arch, p=p)
    scs = paper_table1()
    cl = build_closed_loop(PAPER_PLANT, ps, scs)
    ev = cl.evaluate()
    e_np = [run_numpy(PAPER_PLANT, ps, scenario_data(PAPER_PLANT, sc)).out[0] for sc in scs]
    for a, b in zip(ev["e"], e_np):
        # compare while the run is still numerically meaningful: a diverging parallel loop
        # overflows to inf/nan at slightly different samples in the two paths
        ok = np.cumprod(np.isfinite(a) & np.isfinite(b) & (np.abs(b) < 1e8)).astype(bool)
        assert ok[: len(ok) // 2].all()
        assert np.max(np.abs(a[ok] - b[ok])) < 1e-9 * max(1.0, np.max(np.abs(b[ok])))
    if arch == "serial":
        # docs/model.md#reference-results, item 4: converges to the noise floor, 0.09/0.09/0.09/0.14 µrad
        assert np.all(ev["rmse"] < 0.15) and np.all(ev["rmse"] > 0.05), ev["rmse"]
    else:
        # diverges: at 20 Hz the error of the last second is above the loop without ILC (10.15)
        assert ev["rmse"][3] > 10.15, ev["rmse"]


def test_parallel_ilc_diverges_given_time():
    # the lifted iteration is unstable at 10 Hz: over 12 s the trial RMSE grows past the
    # no-ILC figure (2.72 µrad) by orders of magnitude
    sc = dataclasses.replace(paper_table1()[1], duration_s=12.0, metric_start_s=11.0)
    cl = build_closed_loop(PAPER_PLANT, integrator(0.34, arch="parallel", p=0.3 / K), [sc])
    assert cl.evaluate()["rmse"][0] > 100.0


class PlayStub:
    """Play operator of half-width ``r`` with the input ramped over ``n`` sub-steps (the
    hysteresis protocol of the loop). State ``[u_prev, v]``."""

    def __init__(self, r, n=4):
        self.r, self.n = r, n

    def init_state(self):
        return np.zeros(2)

    def step(self, ops, state, u_new):
        u_prev, v = state[0], state[1]
        for i in range(1, self.n + 1):
            u = u_prev + (u_new - u_prev) * (i / self.n)
            v = ops.fmax(u - self.r, ops.fmin(u + self.r, v))
        return [u_new, v], v


def test_hysteresis_protocol_numpy_equals_casadi():
    sc = dataclasses.replace(paper_table1()[0], duration_s=1.0, metric_start_s=0.5)
    ps = integrator(0.34)
    hy = PlayStub(2.0)
    run = run_numpy(PAPER_PLANT, ps, scenario_data(PAPER_PLANT, sc), hysteresis=hy)
    cl = build_closed_loop(PAPER_PLANT, ps, [sc], hysteresis=hy, outputs="all")
    out = np.asarray(cl.function(cl.p0)[2])
    assert np.max(np.abs(out - run.out)) < 1e-9
    # the play operator's dead band: v lags u by at most r, and is exactly u - r on a rising ramp
    u, v = run.out[2], run.out[4]
    assert np.all(np.abs(u - v) <= 2.0 + 1e-12)
    # hysteresis costs rejection against the linear loop
    rm_lin = _rmse_numpy(ps, [sc])[0]
    assert np.sqrt(np.mean(run.out[0][sc.metric_mask] ** 2)) > rm_lin
    # a zero-width play operator is the identity
    run0 = run_numpy(PAPER_PLANT, ps, scenario_data(PAPER_PLANT, sc), hysteresis=PlayStub(0.0))
    run1 = run_numpy(PAPER_PLANT, ps, scenario_data(PAPER_PLANT, sc))
    assert np.max(np.abs(run0.out - run1.out)) < 1e-12


def test_divergence_is_a_result():
    sc = dataclasses.replace(paper_table1()[0], duration_s=0.5, metric_start_s=0.25)
    ps = integrator(3.0)  # far beyond the stability limit
    run = run_numpy(PAPER_PLANT, ps, scenario_data(PAPER_PLANT, sc))
    assert run.diverged
    ev = build_closed_loop(PAPER_PLANT, ps, [sc]).evaluate()
    assert ev["diverged"][0] and math.isinf(ev["rmse"][0])


def test_free_gains_are_symbolic():
    import casadi as ca

    cl = build_closed_loop(PAPER_PLANT, integrator(0.34), paper_table1()[:2], free=("g", "g2"))
    p = ca.MX.sym("p", 2)
    cost = sum(cl.mean_squares(p))
    f = ca.Function("f", [p], [cost, ca.gradient(cost, p)])
    c0, gr = f([0.34, 0.05])
    h = 1e-6
    c1, _ = f([0.34 + h, 0.05])
    assert float(gr[0]) == pytest.approx((float(c1) - float(c0)) / h, rel=1e-3)
    ms = np.array([float(v) for v in cl.mean_squares(cl.p0)])
    assert np.allclose(np.sqrt(ms), cl.evaluate()["rmse"], rtol=1e-12)
