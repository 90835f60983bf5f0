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
