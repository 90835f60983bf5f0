"""The learning on a real mirror: the CubeSpec channel's modal loop (tests/data/cubespec_loop.md),
a negative-gain plant whose delivered set learns in series through the TD."""
import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from fsmtune.controllers.presets import load_params
from fsmtune.plant import load_plant
from fsmtune.sim.scenarios import Scenario, Sine, paper_table1
from fsmtune.sim.simulate import simulate
from fsmtune.tune.space import SERIAL_TD_MARGIN, ilc_spaces, serial_td_speed

DATA = Path(__file__).parent / "data"


@pytest.fixture(scope="module")
def mirror():
    return (load_plant(DATA / "cubespec_plant_loop.json"),
            load_params(DATA / "cubespec_ilc_params.json"))


def test_serial_td_speed_holds_the_periodic_signal_in_the_linear_zone():
    # linear zone of fhan: |v1 - r + h*v2| <= r*h^2, so r = margin * size / h^2
    scs = paper_table1()  # one 50 µrad beam sine each
    assert serial_td_speed(scs, 0.01, 50.0) == pytest.approx(SERIAL_TD_MARGIN * 50.0 / 1e-4)
    assert serial_td_speed(scs, 0.01, 1e9) == 1e9  # never slower than the feedback set's
    assert serial_td_speed(scs, 0.0, 50.0) == 50.0  # h = 0: the bang-bang TD, no linear zone
    tr = Scenario("t", topology="tracking", reference=(Sine(3.0, 10.0), Sine(4.0, 30.0)),
                  reference_offset=-2.0)
    assert serial_td_speed((tr,), 0.02, 1.0) == pytest.approx(SERIAL_TD_MARGIN * 9.0 / 4e-4)


def test_ilc_spaces_give_parallel_learning_the_plant_sign_and_serial_the_td_speed():
    sps = ilc_spaces("improved-adrc-ilc", {"w0": 2.0, "r": 50.0, "h": 0.01},
                     {"eso_model": "none"}, plant_sign=-1.0, serial_r=5e6)
    for s in sps:
        signs = {v.name: v.sign for v in s.variables if v.name in ("ilc_p", "ilc_gamma")}
        par = s.options["ilc_arch"] == "parallel"
        assert signs == ({"ilc_p": -1.0, "ilc_gamma": -1.0} if par else
                         {"ilc_p": 1.0, "ilc_gamma": 1.0})
        assert s.fixed["r"] == (50.0 if par else 5e6)
        p = dict(zip(s.names, s.from_unit(np.full(s.dim, 0.5))))
        assert math.copysign(1.0, p["ilc_p"]) == (-1.0 if par else 1.0)


def test_serial_learning_stalls_behind_the_papers_td_and_converges_behind_a_linear_one(mirror):
    # the linear norm is the same for both (fhan's linear zone does not depend on r), but with
    # r = 50 µrad/s² the TD cannot follow a correction of ~1 µrad at 5 Hz: nothing is learned
    plant, ps = mirror
    sc = paper_table1()[0]
    fast = simulate(plant, ps, sc, delay_frames=0).scenarios[0]
    slow_ps = dataclasses.replace(ps, gains={**ps.gains, "r": 50.0})
    slow = simulate(plant, slow_ps, sc, delay_frames=0).scenarios[0]
    assert ps.gains["r"] == pytest.approx(serial_td_speed((sc,), ps.gains["h"], 50.0))
    assert fast.ilc_convergence_norm == pytest.approx(slow.ilc_convergence_norm, rel=1e-12)
    assert fast.ilc_convergence_norm < 1
    assert fast.trial_rmse[-1] < 0.15 * fast.trial_rmse[0]
    assert slow.trial_rmse[-1] > 0.8 * slow.trial_rmse[0]
    assert fast.rmse < 0.2 < 0.8 < slow.rmse


def test_parallel_learning_on_a_negative_gain_mirror_needs_the_plants_sign(mirror):
    # parallel learning acts through the plant: with P > 0 on k < 0 every bin grows
    from fsmtune.tune.tasks import ilc_screen_task

    plant, ps = mirror
    assert plant.k < 0
    fb = {k: v for k, v in ps.gains.items() if not k.startswith("ilc_")}
    opts = {k: v for k, v in ps.options.items() if k not in ("ilc", "ilc_arch", "ilc_forget")}

    def screened(sign):
        sps = [s for s in ilc_spaces("improved-adrc-ilc", fb, opts, delay_frames=0,
                                     trial_len=200, plant_sign=sign)
               if s.options["ilc_arch"] == "parallel" and s.options["ilc_forget"] == "none"
               and s.fixed["ilc_lead"] == 1.0]
        return ilc_screen_task(plant, sps, ps.ts_s, 0, (200,), ())

    assert screened(1.0) == []
    good = screened(-1.0)
    assert good and all(n < 0.98 for n, _, _ in good)
