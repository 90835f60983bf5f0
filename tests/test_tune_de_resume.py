"""The global stage's differential evolution stopped after a few generations and resumed from
its state (the race of the spaces, docs/tuning.md#global-stage) ends bit for bit where one
uninterrupted run ends, and that run is SciPy's ``differential_evolution`` with the same
settings."""
import pickle

import numpy as np
import pytest
from scipy.optimize import differential_evolution

from fsmtune.tune.optimize import Problem
from fsmtune.tune.space import quasi_random


class _Rastrigin:
    """A cheap multimodal stand-in for a space's problem (what ``global_search`` uses)."""

    def __init__(self, dim, quasi):
        self.space = type("S", (), {"dim": dim})()
        self.quasi = quasi

    def objective(self, x):
        y = 4.0 * (np.asarray(x) - 0.37)
        return float(np.sum(y * y - np.cos(2 * np.pi * y)))

    def global_search(self, *a, **k):
        return Problem.global_search(self, *a, **k)


@pytest.mark.parametrize("quasi", [True, False])
def test_uninterrupted_search_is_scipys_differential_evolution(quasi):
    pr = _Rastrigin(3, quasi)
    init = quasi_random(18, 3, 5) if quasi else "sobol"
    ref = differential_evolution(pr.objective, [(0.0, 1.0)] * 3, strategy="best1bin", maxiter=12,
                                 popsize=6, tol=1e-3, mutation=(0.5, 1.0), recombination=0.7,
                                 rng=np.random.default_rng(5), polish=False, init=init,
                                 updating="immediate", x0=np.full(3, 0.9))
    x, f, res = pr.global_search(5, popsize=6, maxiter=12, x0=np.full(3, 0.9))
    assert np.array_equal(x, ref.x) and f == ref.fun
    assert (res.nit, res.nfev) == (ref.nit, ref.nfev)
    assert np.array_equal(res.population, ref.population)


@pytest.mark.parametrize("quasi", [True, False])
@pytest.mark.parametrize("n_race", [1, 3, 7])
def test_a_resumed_search_ends_where_an_uninterrupted_one_ends(quasi, n_race):
    pr = _Rastrigin(4, quasi)
    x0 = np.full(4, 0.2)
    x, f, full = pr.global_search(11, popsize=5, maxiter=10, x0=x0)
    _, _, race = pr.global_search(11, popsize=5, maxiter=10, x0=x0, stop_after=n_race)
    assert race.nit == n_race
    # the state crosses a process boundary in a pool: plain picklable data
    state = pickle.loads(pickle.dumps(race.state))
    x2, f2, rest = pr.global_search(11, popsize=5, maxiter=10, x0=x0, resume=state)
    assert np.array_equal(x2, x) and f2 == f
    assert (rest.nit, rest.nfev) == (full.nit, full.nfev)
    assert np.array_equal(rest.population, full.population)
    assert np.array_equal(rest.population_energies, full.population_energies)
    # the race's evaluations are not repeated: the rest costs only its own generations
    assert rest.nfev - race.nfev == (10 - n_race) * len(full.population)
