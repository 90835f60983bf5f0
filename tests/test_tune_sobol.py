"""The scrambled Sobol points made without scipy.stats are SciPy's, bit for bit."""
import numpy as np
import pytest

from fsmtune.tune.sobol import de_sobol_population, sobol_points


@pytest.mark.parametrize("dim", [1, 2, 5, 8, 12])
@pytest.mark.parametrize("seed", [0, 1, 17])
def test_screen_points_are_scipys(dim, seed):
    qmc = pytest.importorskip("scipy.stats").qmc
    np.testing.assert_array_equal(sobol_points(64, dim, seed),
                                  qmc.Sobol(dim, scramble=True, seed=seed).random(64))


@pytest.mark.parametrize("dim,popsize", [(3, 4), (7, 6), (10, 6)])
def test_global_stage_population_is_scipys_and_leaves_the_stream_alone(dim, popsize):
    from scipy.optimize._differentialevolution import DifferentialEvolutionSolver

    de = DifferentialEvolutionSolver(lambda x: float(np.sum(x)), [(0.0, 1.0)] * dim, popsize=popsize,
                                     init="sobol", rng=np.random.default_rng(3), polish=False)
    rng = np.random.default_rng(3)
    pts = de_sobol_population(len(de.population), dim, rng)
    np.testing.assert_array_equal(pts, de.population)
    # the solver's own stream is where SciPy's init left it
    assert rng.random() == de.random_number_generator.random()


def test_points_fill_the_cube_evenly():
    # a (0, m, d)-net property of Sobol points: each half of every axis holds half the points
    x = sobol_points(64, 6, 5)
    assert x.min() >= 0 and x.max() < 1
    np.testing.assert_array_equal((x < 0.5).sum(axis=0), 32)


def test_without_scipys_table_the_points_are_still_scipys(monkeypatch):
    # another SciPy's file layout: scipy.stats.qmc makes the same points
    from scipy.optimize._differentialevolution import DifferentialEvolutionSolver

    from fsmtune.tune import sobol

    def missing():
        raise OSError("no table")

    monkeypatch.setattr(sobol, "_table", missing)
    qmc = pytest.importorskip("scipy.stats").qmc
    np.testing.assert_array_equal(sobol_points(64, 4, 2), qmc.Sobol(4, scramble=True, seed=2).random(64))
    de = DifferentialEvolutionSolver(lambda x: float(np.sum(x)), [(0.0, 1.0)] * 4, popsize=6,
                                     init="sobol", rng=np.random.default_rng(3), polish=False)
    np.testing.assert_array_equal(de_sobol_population(len(de.population), 4, np.random.default_rng(3)),
                                  de.population)
