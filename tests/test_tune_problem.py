"""The tuner's cost problem: smoothing stages sharing one graph, the compile cache, the
robustness-margin penalty."""
from dataclasses import replace

import numpy as np
import pytest

from fsmtune.plant import PAPER_PLANT
from fsmtune.sim import graph as loop
from fsmtune.tune.optimize import Problem
from fsmtune.sim.scenarios import paper_table1
from fsmtune.tune.space import feedback_spaces
from fsmtune.tune.tuner import _lin_variants

#: an improved-adrc set tuned on the paper plant (eso=plant/zoh): its linear loop with one
#: extra frame of delay has a pole at radius 0.99917 (Nyquist) — stable, with no margin
EDGE = {"w0": 1301.48135, "b0": 24196380.058, "c": 8946.42536, "lambda1": 662.4202, "mu1": 1.97136,
        "gamma1": 141.09927, "d_max": 87907.8593}


def _short():
    sc = paper_table1()
    return tuple(replace(s, duration_s=0.3, metric_start_s=0.2) for s in (sc[0], sc[3]))


def _space():
    return [s for s in feedback_spaces("improved-adrc", PAPER_PLANT, 1e-3, 1) if s.label == "eso=plant/zoh"][0]


def _problem(eps, **kw):
    return Problem(PAPER_PLANT, _space(), _short(), ts_s=1e-3, delay_frames=1, eps=eps, jit=False, **kw)


@pytest.fixture(scope="module")
def stage1():
    return _problem(1.0, variants=_lin_variants(PAPER_PLANT, 1))


def test_shared_stage_is_the_same_cost_as_a_fresh_build(stage1):
    # the width is an input of the shared graph: the second stage must equal a graph built
    # with that width as a constant, and another width must give another cost
    sp = _space()
    x = sp.to_unit(EDGE)
    P2 = _problem(0.1, shared=stage1)
    assert P2.closed_loop is stage1.closed_loop
    fresh = _problem(0.1)
    assert P2.cost(x) == pytest.approx(fresh.cost(x), rel=1e-9)
    wide = _problem(1e3, shared=stage1)  # a width that visibly changes the surrogate
    assert abs(wide.cost(x) - P2.cost(x)) > 1e-5 * P2.cost(x)  # (round-off: ~1e-15)
    # gradients of the shared graph too (exact CasADi derivative through the width input)
    f2, g2 = P2.objective_grad(x)
    ff, gf = fresh.objective_grad(x)
    assert f2 == pytest.approx(ff, rel=1e-9)
    np.testing.assert_allclose(g2, gf, rtol=1e-7, atol=1e-12)


def test_variant_margin_penalises_the_edge_of_stability(stage1):
    sp = _space()
    x = sp.to_unit(EDGE)
    radii = stage1.checks.variant_radii(sp.from_unit(x))
    assert 0.99 < max(radii) < 1.0
    tight = _problem(1.0, variants=_lin_variants(PAPER_PLANT, 1), shared=stage1, variant_radius_max=0.98)
    loose = stage1.violation(x)
    v = tight.violation(x)
    # the margin term is exactly 10·(ρ − 0.98)² per variant above the bound
    extra = sum(10.0 * max(0.0, r - 0.98) ** 2 for r in radii)
    assert extra > 0 and v == pytest.approx(loose + extra, rel=1e-9)
    # and still a usable objective (below the unsimulable value), so a polish can walk inwards
    assert tight.simulable(x)


def test_compiled_horizon_is_cached_by_structure():
    import casadi as ca

    z = ca.SX.sym("z")
    dk = ca.SX.sym("dk")
    F = ca.Function("f", [z, dk], [0.5 * z + dk, z])
    G = ca.Function("f", [z, dk], [0.5 * z + dk, z])  # built again: the same graph
    H = ca.Function("f", [z, dk], [0.25 * z + dk, z])  # another constant: another graph
    opts = loop._jit_opts()
    a = loop._mapaccum(F, "h", 5, opts)
    assert loop._mapaccum(G, "h", 5, opts) is a
    assert loop._mapaccum(H, "h", 5, opts) is not a
    assert loop._mapaccum(F, "h", 6, opts) is not a
    zs, _ = a(1.0, ca.DM.zeros(1, 5))
    np.testing.assert_allclose(np.asarray(zs).ravel(), 0.5 ** np.arange(1, 6))


def _compiled_setup(tmp_path, monkeypatch):
    """(space, unit point of EDGE) for a compiled problem in a fresh cache; skips without gcc."""
    from fsmtune.sim import compile as cc

    if cc._compiler() is None:
        pytest.skip("no C compiler")
    monkeypatch.setenv("FSMTUNE_CACHE_DIR", str(tmp_path))
    sp = _space()
    return sp, sp.to_unit(EDGE)


def test_compiled_cost_with_data_inputs_is_the_constant_graphs_to_the_bit(tmp_path, monkeypatch):
    # generated as C the cost takes the scenario data (and a variant's plant coefficients) as
    # inputs, computed apart from the graph; a data matrix out of order, or another variant's,
    # would change these numbers. The reference: the same cost in CasADi's virtual machine,
    # everything a constant. A cost loaded by recipe (no graph) too.
    from fsmtune.tune.acceptance import _COST_VARIANTS, robustness_variants

    sp, _ = _compiled_setup(tmp_path, monkeypatch)
    a, b = _short()
    scs = (a, replace(b, duration_s=0.35, metric_start_s=0.25))  # two groups: two data inputs
    cv = tuple(v for v in robustness_variants(PAPER_PLANT, scs) if v[0] in _COST_VARIANTS)
    kw = dict(ts_s=1e-3, delay_frames=1, eps=1.0, cost_variants=cv, seed=3)
    vm = Problem(PAPER_PLANT, sp, scs, jit=False, **kw)
    cc = Problem(PAPER_PLANT, sp, scs, jit=True, **kw)
    loaded = Problem(PAPER_PLANT, sp, scs, jit=True, **kw)
    assert len(cc._inputs) == 3 and vm._inputs == (1.0,) and loaded.closed_loop is None
    for x in np.random.default_rng(2).random((4, sp.dim)):
        ref = vm._cost2(x)
        assert cc._cost2(x) == ref and loaded._cost2(x) == ref
        np.testing.assert_array_equal(cc.mean_squares(x), vm.mean_squares(x))


def test_recipe_cache_loads_the_same_cost_without_building(tmp_path, monkeypatch):
    # a compiled cost is recorded under its recipe; the same recipe in a fresh problem loads
    # the library without building a graph, and another recipe (another scenario) does not
    import shutil

    sp, x = _compiled_setup(tmp_path, monkeypatch)
    first = Problem(PAPER_PLANT, sp, _short(), ts_s=1e-3, delay_frames=1, eps=1.0, jit=True)
    assert first.closed_loop is not None  # built
    again = Problem(PAPER_PLANT, sp, _short(), ts_s=1e-3, delay_frames=1, eps=1.0, jit=True)
    assert again.closed_loop is None  # loaded by recipe
    assert again.cost(x) == first.cost(x)
    np.testing.assert_array_equal(again.objective_grad(x)[1], first.objective_grad(x)[1])
    other = tuple(replace(s, duration_s=0.25) for s in _short())
    assert Problem(PAPER_PLANT, sp, other, ts_s=1e-3, delay_frames=1, eps=1.0,
                   jit=True).closed_loop is not None
    # a recipe whose library is gone is built again, not an error
    for f in (tmp_path / "compiled").glob("*.so"):
        f.unlink()
    rebuilt = Problem(PAPER_PLANT, sp, _short(), ts_s=1e-3, delay_frames=1, eps=1.0, jit=True)
    assert rebuilt.closed_loop is not None and rebuilt.cost(x) == first.cost(x)
    shutil.rmtree(tmp_path / "compiled", ignore_errors=True)


def test_gradient_is_built_on_first_use_into_a_library_of_its_own(tmp_path, monkeypatch):
    # a space the race stops never polishes: its problem must not build the gradient; the
    # first gradient is compiled under its own recipe, a fresh problem loads cost and gradient
    # without building a graph, and the gradient is the same bits as one compiled with the
    # cost in one library (as before), whether its graph was at hand or built again
    import casadi as ca

    from fsmtune.sim.compile import compiled

    sp, x = _compiled_setup(tmp_path, monkeypatch)
    libs = lambda: set((tmp_path / "compiled").glob("*.so"))  # noqa: E731
    first = Problem(PAPER_PLANT, sp, _short(), ts_s=1e-3, delay_frames=1, eps=1.0, jit=True)
    assert first._jg is None and len(libs()) == 1
    f1, g1 = first.objective_grad(x)
    assert len(libs()) == 2
    again = Problem(PAPER_PLANT, sp, _short(), ts_s=1e-3, delay_frames=1, eps=1.0, jit=True)
    f2, g2 = again.objective_grad(x)
    assert again.closed_loop is None and len(libs()) == 2
    assert f2 == f1
    np.testing.assert_array_equal(g2, g1)
    # the cost and its gradient compiled together, from a graph of their own
    p, ein, J, f, ms = first._cost_graph()
    one = compiled([ca.Function("J", [p, *ein], [J, f]),
                    ca.Function("JG", [p, *ein], [J, f, ca.gradient(f, p)]),
                    ca.Function("ms", [p, *ein], [ca.vertcat(*ms)])], "together")
    pv = sp.from_unit(x)
    inputs = again._inputs  # the width, then the scenario data
    assert inputs[0] == 1.0 and len(inputs) == len(ein) > 1
    together = [np.asarray(v, dtype=float) for v in one[1](pv, *inputs)]
    lazy = [np.asarray(v, dtype=float) for v in again._JG(pv, *inputs)]
    for a, b in zip(lazy, together):
        np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(np.asarray(one[0](pv, *inputs)[1], dtype=float),
                                  np.asarray(again._J(pv, *inputs)[1], dtype=float))
    # a gradient whose library is gone: built again from a graph built again (the cost came
    # from the cache), the same bits
    for idx in (tmp_path / "compiled").glob("recipe-*.txt"):
        if "fsmtune_grad" in idx.read_text():
            idx.unlink()
    third = Problem(PAPER_PLANT, sp, _short(), ts_s=1e-3, delay_frames=1, eps=1.0, jit=True)
    assert third.closed_loop is None
    np.testing.assert_array_equal(third.objective_grad(x)[1], g1)
    assert third.closed_loop is not None  # the graph was built for the gradient
    # a later stage's problem shares the first stage's gradient
    P2 = Problem(PAPER_PLANT, sp, _short(), ts_s=1e-3, delay_frames=1, eps=0.1, jit=True, shared=again)
    assert P2._JG is again._JG


def _hold(recipe, cache, out, t_hold):
    import os
    import time

    os.environ["FSMTUNE_CACHE_DIR"] = cache
    from fsmtune.sim.compile import building

    with building(recipe):
        t0 = time.monotonic()
        time.sleep(t_hold)
        t1 = time.monotonic()
    with open(out, "w") as fh:
        fh.write(f"{t0} {t1}")


def test_one_process_at_a_time_builds_a_recipe(tmp_path):
    import multiprocessing

    ctx = multiprocessing.get_context("spawn")
    procs = [ctx.Process(target=_hold, args=("r0", str(tmp_path), str(tmp_path / f"t{i}"), 1.5))
             for i in range(2)]
    for pr in procs:
        pr.start()
    for pr in procs:
        pr.join(60)
    (a0, a1), (b0, b1) = sorted(tuple(map(float, (tmp_path / f"t{i}").read_text().split()))
                                for i in range(2))
    assert a1 <= b0  # the second held the lock only after the first let it go


def test_recipe_key_is_exact_and_canonical():
    from fsmtune.sim.compile import recipe_key

    sc = _short()
    assert recipe_key(PAPER_PLANT, sc) == recipe_key(PAPER_PLANT, tuple(sc))
    assert recipe_key(PAPER_PLANT, sc) != recipe_key(PAPER_PLANT.scaled(k=1 + 1e-15), sc)
    assert recipe_key({"a": 1.0, "b": 2}) == recipe_key({"b": 2, "a": 1.0})
    assert recipe_key(np.zeros(3)) != recipe_key(np.zeros(4))
    with pytest.raises(TypeError):
        recipe_key(lambda t: t)


class _Stub:
    """A problem whose polish returns a worse point than its start (a NaN gradient there)."""

    eps = 1.0
    n_grad = 0

    def __init__(self, f_here):
        self.f_here = f_here

    def objective(self, x):
        return self.f_here

    def polish(self, x0, maxiter=0):
        from types import SimpleNamespace

        # two iterations that only found worse points
        return np.asarray(x0) + 0.1, 39.0, SimpleNamespace(nit=2, success=False, message="ABNORMAL")


class _NoGradient(_Stub):
    def polish(self, x0, maxiter=0):
        from types import SimpleNamespace

        return np.asarray(x0), 40.0, SimpleNamespace(nit=0, success=True, message="CONVERGED")


def test_a_start_without_a_finite_gradient_is_no_candidate():
    from fsmtune.tune.solver import _polish_run

    r = {"name": "global", "x": np.array([0.2, 0.3]), "f_start": 2.7, "f": 2.7, "iters": 0,
         "evals": 0, "status": "", "wall": 0.0}
    _polish_run(_NoGradient(2.7), r, 0, 30, 2, "s", lambda s: None)
    assert r["f"] == 40.0 and "unusable" in r["status"]


def test_polish_never_loses_its_start():
    from fsmtune.tune.solver import _polish_run

    r = {"name": "global", "x": np.array([0.2, 0.3]), "f_start": 2.7, "f": 2.7, "iters": 0,
         "evals": 0, "status": "", "wall": 0.0}
    _polish_run(_Stub(2.7), r, 0, 30, 2, "s", lambda s: None)
    np.testing.assert_array_equal(r["x"], [0.2, 0.3])
    assert r["f"] == 2.7 and "start kept" in r["status"]
    # a later stage on which the previous end is unusable keeps that end
    _polish_run(_Stub(40.0), r, 1, 30, 2, "s", lambda s: None)
    np.testing.assert_array_equal(r["x"], [0.2, 0.3])
    assert r["f"] == 2.7 and r.get("stage", 0) == 0 and "kept from stage 1" in r["status"]


class _Table:
    """A problem of one smoothing stage over a 1-D cube: the objective of each point from a
    table, a polish that moves a point to its listed end (``BAD`` where it is not usable)."""

    n_grad = 0

    def __init__(self, eps, f, ends):
        from types import SimpleNamespace

        self.eps, self.f, self.ends = eps, f, ends
        self.space = SimpleNamespace(label="s", gains=lambda x: {"g": float(x[0])})

    def objective(self, x):
        return self.f.get(round(float(x[0]), 6), 40.0)

    cost = objective

    def simulable(self, x):
        return True

    def feasible(self, x):
        return True

    def polish(self, x0, maxiter=0):
        from types import SimpleNamespace

        x = np.array([self.ends[round(float(x0[0]), 6)]])
        return x, self.objective(x), SimpleNamespace(nit=3, success=True, message="CONVERGED")


def test_a_kept_start_unusable_at_a_later_stage_hands_its_place_to_the_next(monkeypatch):
    # stage 1 ranks a first (1.0), b second (2.0); at stage 2 a's end is not usable (a variant
    # of the narrower surrogate diverges there): b is polished at stage 2 in its place
    from fsmtune.tune import tasks
    from fsmtune.tune.stages import _polish_phase
    from fsmtune.tune.tasks import Runner

    stages = [_Table(1.0, {0.1: 5.0, 0.2: 5.5, 0.3: 6.0, 0.11: 1.0, 0.21: 2.0, 0.31: 3.0},
                     {0.1: 0.11, 0.2: 0.21, 0.3: 0.31}),
              _Table(0.1, {0.21: 2.0, 0.22: 1.5}, {0.21: 0.22})]
    monkeypatch.setattr(tasks, "problem", lambda ctx, sp, k=0: stages[k])
    ctx = type("Ctx", (), {"eps_stages": (1.0, 0.1)})()
    sp = stages[0].space
    starts = [("a", np.array([0.1])), ("b", np.array([0.2])), ("c", np.array([0.3]))]
    budget = {"maxiter_polish": (30, 20), "keep": 1, "per_space": 3, "polish_gap": 10.0}
    cands, recs, _, _ = _polish_phase(ctx, [(5.0, sp, starts, {})], Runner(), budget=budget,
                                      say=lambda s: None)
    by = {r["name"]: r for r in recs}
    assert "kept from stage 1" in by["a"]["status"] and by["a"]["objective_after"] == 1.0
    assert by["b"]["objective_after"] == 1.5 and by["b"]["iterations"] == 6
    assert by["c"]["objective_after"] == 3.0 and by["c"]["iterations"] == 3


def test_only_the_best_rule_start_within_the_gap_is_polished(monkeypatch):
    # rule starts are the fallbacks for a DE point the polish cannot use: of those within
    # polish_gap only the best rule_starts by objective are polished; the DE's own points and
    # the analytic kinds' starts are not demoted
    from types import SimpleNamespace

    from fsmtune.tune import tasks
    from fsmtune.tune.stages import _polish_phase
    from fsmtune.tune.tasks import Runner, _polish_starts

    f = {0.1: 7.6, 0.2: 6.75, 0.3: 40.0, 0.4: 2.7, 0.11: 6.2, 0.21: 3.4, 0.41: 2.5}
    table = _Table(1.0, f, {0.1: 0.11, 0.2: 0.21, 0.4: 0.41})
    table.last_population = ()
    monkeypatch.setattr(tasks, "problem", lambda ctx, sp, k=0: table)
    starts = [("paper", np.array([0.1])), ("screen", np.array([0.2])), ("bandwidth", np.array([0.3]))]
    sim = SimpleNamespace(linear=False, penalised=False, eps_stages=(1.0,))
    budget = {"polish_gap": 5.0, "rule_starts": 1, "pop_starts": 0, "maxiter_polish": (30,),
              "keep": 1, "per_space": 3}
    out, demoted = _polish_starts(sim, table, starts, np.array([0.4]), 2.7, budget)
    assert [n for n, _ in out] == ["paper", "screen", "bandwidth"]
    # bandwidth is far behind (the gap decides it), paper behind screen
    assert list(demoted) == ["paper"] and "1 better rule start" in demoted["paper"]
    assert _polish_starts(sim, table, starts, np.array([0.4]), 2.7, {**budget, "rule_starts": 2})[1] == {}
    lin = SimpleNamespace(linear=True, penalised=True)
    assert _polish_starts(lin, table, starts, np.array([0.4]), 2.7, budget)[1] == {}
    cands, recs, _, _ = _polish_phase(sim, [(2.7, table.space, out + [("global", np.array([0.4]))],
                                             demoted)], Runner(), budget=budget, say=lambda s: None)
    by = {r["name"]: r for r in recs}
    assert by["paper"]["iterations"] == 0 and "better rule start" in by["paper"]["status"]
    assert by["screen"]["objective_after"] == 3.4 and by["global"]["objective_after"] == 2.5


def test_polish_stops_a_line_search_below_the_ftol_step():
    # the end sits on the kink of a linear penalty, as a tuned loop's does on its Ms bound:
    # |x − (0.3, 0.7)|² + 5·max(0, x1 + x2 − 0.8), where L-BFGS-B's line searches stall
    from scipy.optimize import minimize

    from fsmtune.tune.optimize import lbfgsb

    calls = []

    def fg(x):
        calls.append(np.array(x))
        over = x[0] + x[1] - 0.8
        f = (x[0] - 0.3) ** 2 + (x[1] - 0.7) ** 2 + 5.0 * max(over, 0.0)
        g = 2.0 * (x - np.array([0.3, 0.7])) + (5.0 if over > 0 else 0.0)
        return f, g

    x0 = np.array([0.9, 0.9])
    ref = minimize(fg, x0, jac=True, method="L-BFGS-B", bounds=[(0, 1)] * 2,
                   options={"maxiter": 60, "ftol": 1e-9, "gtol": 1e-7, "maxls": 30})
    n_ref = len(calls)
    calls.clear()
    res = lbfgsb(fg, x0, 60)
    assert res.success
    assert abs(res.x.sum() - 0.8) < 1e-6
    np.testing.assert_allclose(res.x, ref.x, atol=1e-6)
    assert res.fun <= ref.fun + 1e-8 * max(abs(ref.fun), 1.0)
    assert len(calls) == res.nfev < 0.9 * n_ref


def test_compiled_cost_is_the_same_on_one_thread_or_two(tmp_path, monkeypatch, capfd):
    # the scenarios of a group run as an OpenMP map in the compiled cost: the same bits on any
    # number of threads, and CasADi's note that its own evaluator runs the map serially is
    # not printed
    sp, x = _compiled_setup(tmp_path, monkeypatch)
    from fsmtune.sim import compile as cc

    P = Problem(PAPER_PLANT, sp, _short(), ts_s=1e-3, delay_frames=1, eps=1.0, jit=True)
    assert "WITH_OPENMP" not in capfd.readouterr().err
    omp = cc._openmp_runtime()
    if not omp:
        pytest.skip("no OpenMP runtime")
    out = {}
    before = omp.omp_get_max_threads()
    try:
        for n in (1, 2):
            omp.omp_set_num_threads(n)
            out[n] = (P.cost(x), P.objective_grad(x)[1])
    finally:
        omp.omp_set_num_threads(before)
    assert out[1][0] == out[2][0]
    np.testing.assert_array_equal(out[1][1], out[2][1])
    assert "WITH_OPENMP" not in capfd.readouterr().err
