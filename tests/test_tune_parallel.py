"""The tuner's tasks on a process pool: the same result as in one process, bit for bit."""
from dataclasses import replace

import pytest

from fsmtune.plant import PAPER_PLANT
from fsmtune.sim.scenarios import paper_table1
from fsmtune.tune.tuner import tune


def _short():
    sc = paper_table1()
    return tuple(replace(s, duration_s=0.4, metric_start_s=0.2) for s in (sc[0], sc[3]))


@pytest.fixture(scope="module")
def pool():
    from fsmtune.batch import local_pool

    with local_pool(2)() as ex:
        yield ex


def test_tasks_on_a_pool_give_the_serial_result(pool):
    kw = dict(seed=3, budget="fast", on_reject="return")
    here = tune(PAPER_PLANT, "improved-adrc", _short(), **kw)
    there = tune(PAPER_PLANT, "improved-adrc", _short(), executor=pool, **kw)
    assert dict(there.params.gains) == dict(here.params.gains)
    assert dict(there.params.options) == dict(here.params.options)
    assert [s.rmse for s in there.predicted.scenarios] == [s.rmse for s in here.predicted.scenarios]
    assert there.accepted == here.accepted and there.reasons == here.reasons
    # the solver's records say the same about every space and start, apart from wall times
    def strip(recs):
        return [{k: v for k, v in r.items() if k != "wall_s"} for r in recs]

    assert strip(there.solver["starts"]) == strip(here.solver["starts"])
    assert strip(there.solver["global"]) == strip(here.solver["global"])


def test_lanes_run_the_first_lane_first_and_keep_it_a_slot():
    import threading
    import time
    from concurrent.futures import ThreadPoolExecutor

    from fsmtune.tune.tasks import Lanes

    lock = threading.Lock()
    state = {"low": 0, "max_low": 0, "order": []}

    def job(name, low, dt):
        with lock:
            state["order"].append(name)
            state["low"] += low
            state["max_low"] = max(state["max_low"], state["low"])
        time.sleep(dt)
        with lock:
            state["low"] -= low
        return name

    with ThreadPoolExecutor(max_workers=2) as inner:
        lanes = Lanes(inner, 2)
        hi, lo = lanes.lane(0), lanes.lane(1)
        low = [lo.submit(job, f"b{i}", 1, 0.05) for i in range(4)]
        high = [hi.submit(job, f"a{i}", 0, 0.05) for i in range(3)]
        assert [f.result() for f in high] == ["a0", "a1", "a2"]
        # while the first lane is open, the baselines never held both slots
        assert state["max_low"] == 1
        # ... and a queued first-lane task went ahead of every queued baseline task
        assert "b3" not in state["order"][:state["order"].index("a2")]
        lanes.release()
        more = [lo.submit(job, f"c{i}", 1, 0.1) for i in range(4)]
        assert [f.result() for f in low + more] == ["b0", "b1", "b2", "b3", "c0", "c1", "c2", "c3"]
    assert state["max_low"] == 2  # released: both slots for the baselines


def test_lanes_pass_a_task_error_to_its_future():
    from concurrent.futures import ThreadPoolExecutor

    from fsmtune.tune.tasks import Lanes

    with ThreadPoolExecutor(max_workers=1) as inner:
        fut = Lanes(inner, 1).lane(0).submit(int, "not a number")
        with pytest.raises(ValueError):
            fut.result()


def test_linear_kind_with_hysteresis_searches_on_the_analytic_cost():
    # the PID with hysteresis: the whole search on the loop without it (analytic), then only
    # the polish of its candidates on the simulated cost, the hysteresis in
    from fsmtune.identify.hysteresis_models import BoucWen

    hyst = BoucWen(d_p=2.0, alpha=0.4, beta=0.03, gamma=0.015, n=1.0).normalized(1.45)
    res = tune(PAPER_PLANT, "pid", _short(), hyst, seed=1, on_reject="return",
               budget={"maxiter_polish": (10,), "analytic_maxiter": 8})
    spaces = {r["space"] for r in res.solver["global"]}
    assert spaces == {"pid (analytic)"}  # no DE on the simulated cost
    starts = res.solver["starts"]
    sim_starts = [r for r in starts if r["space"] == "pid"]
    assert sim_starts and all(r["name"].startswith("analytic ") for r in sim_starts)
    # only the best analytic end goes on to the simulated cost
    assert len(sim_starts) == 1
    # the simulated polish starts where the analytic one ended and can only improve on it there
    assert all(r["objective_after"] <= r["objective_before"] for r in sim_starts)
    # the set delivered is a simulated polish's end, not an analytic one
    assert res.solver["space"] == "pid" and res.solver["start"].startswith("analytic ")


def test_lanes_run_a_lanes_lower_rank_first_whenever_it_was_submitted():
    import threading
    from concurrent.futures import ThreadPoolExecutor

    from fsmtune.tune.tasks import Lanes

    gate = threading.Event()
    order = []

    def job(name):
        if name == "block":
            gate.wait(5)
        order.append(name)
        return name

    with ThreadPoolExecutor(max_workers=1) as inner:
        lanes = Lanes(inner, 1)
        first = lanes.lane(1, 0)
        later = lanes.lane(1, 1)
        block = first.submit(job, "block")  # holds the one slot
        futs = [later.submit(job, "pid"), later.submit(job, "integrator"),
                first.submit(job, "adrc acceptance")]  # submitted last, rank 0
        gate.set()
        assert block.result() == "block" and [f.result() for f in futs]
    assert order == ["block", "adrc acceptance", "pid", "integrator"]
