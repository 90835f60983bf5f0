"""The optimisation problem of one tuning space: CasADi cost, constraints, objective.

:class:`Problem` is one continuous sub-problem (a :class:`~fsmtune.tune.space.Space`) on one
scenario set:

cost
    ``J(p) = mean_i [ mean_{window_i} e_i² + ρ_u · mean_{window_i} (Δu_i)² ]`` — the mean square
    of the true error over each scenario's metric window (docs/model.md#metric-error), plus a
    small control-rate penalty ``ρ_u`` (µrad²/V², default 1e-4) that discourages chattering
    without competing with the error (docs/tuning.md#cost). Built by :func:`fsmtune.sim.build_closed_loop` from the same controller
    definitions as the simulator: one SX step rolled with ``mapaccum``, ILC trials unrolled,
    smooth surrogates of ``sgn``/``|·|``/``sig`` with width ``eps`` (CasADi gives ``sign`` a
    zero derivative), JIT-compiled with gcc. The solvers see ``log J`` (the cost spans six
    decades between a diverging and a converged ILC loop).
constraints
    (:class:`~fsmtune.tune.constraints.LinearChecks`) ``Ms ≤ Ms_max`` of the linear part,
    closed-loop stability, ESO spectral radius < 1, ILC norm < 1 on every trial length, as a
    quadratic penalty ``ρ·Σ max(0, g_i)²`` on normalised violations; a linearly unstable
    candidate is not simulated at all (it gets a constant bad value).
solver (:func:`fsmtune.tune.solver.solve`, importable from here)
    a global stage (scipy differential evolution, Sobol initial population, seeded, on the
    compiled cost) and then a gradient polish of the best DE point and of each given start
    (paper gains, bandwidth rule) with L-BFGS-B on the unit cube (log10 of the gains), exact
    CasADi gradients of ``J`` and forward differences of the cheap constraint penalty. Non-finite
    costs or gradients return a constant bad value with a zero gradient, so the line search backs
    off instead of following a 1e34 gradient out of the stability region.

The reported figures never come from here: :mod:`fsmtune.tune.tuner` simulates the final gains
exactly (non-smooth) on the nominal plant and every robustness variant.
"""
from __future__ import annotations

import math
import time

import numpy as np

from ..controllers.base import ParamSet
from .constraints import LinearChecks
from .solver import StartResult, global_stage, solve  # noqa: F401 (re-exported)
from .space import Space, quasi_random

__all__ = ["Problem", "StartResult", "solve", "global_stage", "BAD", "RATE_WEIGHT", "ILC_NORM_MAX"]

#: objective value (in log J units) of a candidate that cannot be simulated or is unstable
BAD = 40.0
#: default control-rate weight ρ_u (output unit² per input unit²)
RATE_WEIGHT = 1e-4
#: ILC norm target used inside the optimiser (acceptance is < 1)
ILC_NORM_MAX = 0.98
_PENALTY = 1e3
#: relative reduction of the objective at which the polish has converged (L-BFGS-B's ``ftol``)
_FTOL = 1e-9
_ROBUST = 20.0


class _Stalled(Exception):
    """The polish's line search is down to steps that cannot pass the ``ftol`` test."""


class Problem:
    """One continuous tuning sub-problem (see the module docstring).

    Parameters
    ----------
    plant : PlantModel
    space : Space
    scenarios : tuple of Scenario
    ts_s : float
    delay_frames : int
        Delay the controller is designed for (``ParamSet.delay_frames``).
    u_max : float
    hysteresis : optional hysteresis model
    eps : float or None
        Smoothing width of the surrogates (``None``: exact CasADi math).
    max_sensitivity : float
        ``Ms`` bound; the optimiser aims 1 % inside it (its frequency grid is coarser than the
        report's).
    rate_weight : float
        ``ρ_u`` of the cost.
    seed : int
        Noise seed of the scenario data.
    jit : bool
        Compile with gcc.
    variants : sequence of (PlantModel, int)
        Robustness variants (plant, camera delay): their linear closed loops must stay stable
        (a cheap necessary condition for the exact robustness check of the tuner).
    cost_variants : sequence of (name, PlantModel, scenarios)
        Variants simulated inside the cost (same surrogate): a scenario whose mean square on a
        variant exceeds ``0.8·ratio_max²`` times its nominal one is penalised,
        ``ρ_r·Σ max(0, log(ms_v/ms_nom) − log(0.8·ratio_max²))²`` (``ρ_r = 20``: at the optimum the
        ratio then overshoots its threshold by ~2.5 %, not the 65 % of ``ρ_r = 1``) — the nonlinear terms can make a
        loop whose linear part is robust fall into a limit cycle on a variant, which only a
        simulation shows.
    ratio_max : float
        The acceptance test's RMSE ratio (3).
    shared : Problem, optional
        A problem on the same space, scenarios and variants (another smoothing stage): its
        compiled closed loops are reused (the width ``eps`` is an input of the graph), so a
        stage costs no compile.
    variant_radius_max : float
        Bound on the spectral radius of the linear closed loop on each robustness variant
        (default 0.999: just stable). A tighter bound (the ILC kind's feedback uses 0.98) keeps
        a margin: a variant loop with a pole at radius 0.999 rings for seconds (e.g. at Nyquist
        with one extra frame of delay), an aperiodic error no learning can remove.
    """

    #: the global stage's initial population and the screen: scrambled Sobol points, those of
    #: SciPy's ``init='sobol'`` (False; :mod:`fsmtune.tune.sobol`), or
    #: :func:`~fsmtune.tune.space.quasi_random` (True)
    quasi = False

    def __init__(self, plant, space: Space, scenarios, *, ts_s, delay_frames, u_max=math.inf,
                 hysteresis=None, eps=None, max_sensitivity=2.0, rate_weight=RATE_WEIGHT, seed=0,
                 jit=True, variants=(), cost_variants=(), ratio_max=3.0, variant_radius_max=0.999,
                 shared=None):
        from ..controllers.ilc import learning_arch
        from ..sim.loop import trial_length

        self.space = space
        self.eps = eps
        self.ps = ParamSet(space.kind, ts_s, delay_frames, u_max, dict(space.fixed), dict(space.options))
        self.ms_target = 0.99 * float(max_sensitivity)
        self.scenarios = tuple(scenarios)
        self.ilc = learning_arch(self.ps) is not None
        t0 = time.perf_counter()
        # smooth stages share one compiled cost with the width as an input (see ``shared``)
        eps_arg = None if eps is None else "input"
        self.cost_variants = tuple(name for name, _, _ in cost_variants)
        self.variant_radius_max = float(variant_radius_max)
        self._shared, self._jg = None, None
        if shared is not None and (shared.eps is None) == (eps is None):
            self.closed_loop, self._variant_loops = shared.closed_loop, shared._variant_loops
            self._J, self._ms, self._shared = shared._J, shared._ms, shared
            self._data_in = shared._data_in
        else:
            self._build_cost(plant, hysteresis, cost_variants, eps_arg, seed, rate_weight,
                             ratio_max, jit)
        # the inputs after the gains: the smoothing width, the scenario data
        self._inputs = (() if eps is None else (float(eps),)) + self._data_in
        # a first call (loads the compiled library)
        with np.errstate(all="ignore"):
            self._J(self._p0(), *self._inputs)
        self.build_s = time.perf_counter() - t0
        trial_lens = sorted({trial_length(self.ps, sc) for sc in self.scenarios}) if self.ilc else ()
        D = self.scenarios[0].delay_frames if self.scenarios else delay_frames
        self.checks = LinearChecks(plant, self.ps, space.names, D, ts_s, trial_lens, variants)
        self.n_eval = 0
        self.n_grad = 0

    def _build_cost(self, plant, hysteresis, cost_variants, eps_arg, seed, rate_weight, ratio_max,
                    jit):
        """The cost ``J`` with the objective ``f = log J + ρ_r·R``, and the nominal mean squares,
        as CasADi functions of the free gains (then the smoothing width, when smooth, and the
        scenario data when generated as C: :attr:`_inputs`), compiled to C once
        (:func:`fsmtune.sim.compile.compiled`, cached on disk). Their gradient
        (:attr:`_JG`) is built when first needed: a space that the race stops, or whose
        polish is skipped, does not build it (docs/tuning.md#compiled-cost-and-the-cache)."""
        from ..sim.compile import cached_or_compiled, compiled, recipe_key

        space = self.space
        self._graph, self._recipe = None, None
        self._graph_args = (plant, hysteresis, tuple(cost_variants), eps_arg, seed,
                            float(rate_weight), float(ratio_max), jit)
        # a learning loop unrolls its trials (tens of trial functions per scenario): generated as
        # one C file that is megabytes that gcc takes minutes over, so there only the trial
        # function is compiled (into the disk cache) and the unrolled graph runs in CasADi's VM
        self._whole = jit and not self.ilc  # the cost (and its gradient) generated as C
        # generated as C, the scenario data are inputs (gcc reads no table of them); their
        # values, from the scenarios alone, also serve a cost loaded from the cache
        self._data_in = self._cost_data() if self._whole else ()
        if not self._whole:
            self._J, self._ms = self._cost_functions()
            return
        try:
            self._recipe = recipe_key("tuning-cost", plant, hysteresis, self.ps, space.names,
                                      self.scenarios, tuple(cost_variants), eps_arg, seed,
                                      float(rate_weight), float(ratio_max))
        except TypeError:  # a part without a canonical form: build as usual
            self._J, self._ms = compiled(self._cost_functions(), "fsmtune_cost")
            return
        (self._J, self._ms), loaded = cached_or_compiled(self._recipe, ("J", "ms"),
                                                         self._cost_functions, "fsmtune_cost")
        if loaded:  # the graph of this very recipe was compiled before: nothing was built
            self.closed_loop, self._variant_loops = None, []

    def _loops(self):
        """``(plant, scenarios)`` of the cost's closed loops: nominal, then the variants."""
        plant, _, cost_variants = self._graph_args[:3]
        return [(plant, self.scenarios)] + [(pv, scv) for _, pv, scv in cost_variants]

    def _cost_data(self) -> tuple:
        """The values of the cost's data inputs, in the order of :meth:`_cost_graph`'s."""
        import casadi as ca

        from ..sim.graph import GraphPool, loop_data

        pool = GraphPool()
        for pl, scs in self._loops():
            loop_data(pl, self.ps, scs, self._graph_args[4], pool)
        return tuple(ca.DM(v) for _, v in pool.data.values())

    def _cost_graph(self):
        """Build the closed loops of the cost (nominal and robustness variants) and return
        ``(p, eps and data inputs, J, f, nominal mean squares)`` as CasADi expressions."""
        import casadi as ca

        from ..sim.graph import GraphPool, build_closed_loop

        plant, hysteresis, cost_variants, eps_arg, seed, rate_weight, ratio_max, jit = self._graph_args
        space = self.space
        jit_parts = jit and self.ilc
        # one pool: the nominal loop and a gain variant share their step functions, and,
        # generated as C, the data are inputs
        pool = GraphPool(data_inputs=self._whole)
        cl, *loops_v = [build_closed_loop(pl, self.ps, scs, hysteresis, free=space.names,
                                          eps=eps_arg, jit=jit_parts, seed=seed,
                                          parallel=self._whole, pool=pool)
                        for pl, scs in self._loops()]
        self.closed_loop = cl
        self._variant_loops = loops_v
        p = ca.MX.sym("p", space.dim)
        width = [] if eps_arg is None else [ca.MX.sym("eps")]
        pe = ca.vertcat(p, *width)
        ein = width + [sym for sym, _ in pool.data.values()]  # the inputs after p
        e, u = cl(pe, [sym for sym, _ in cl.data])
        terms = []
        for w, ei, ui, m in zip(cl.weights, e, u, cl.masks):
            ms = ca.dot(w, ei * ei)
            du = ui[:, 1:] - ui[:, :-1]
            m1 = m[1:].astype(float)
            wr = ca.DM(m1 / max(1.0, m1.sum())).T
            terms.append(ms + rate_weight * ca.dot(wr, du * du))
        J = sum(terms) / len(terms)
        ms_nom = [ca.dot(w, ei * ei) for w, ei in zip(cl.weights, e)]
        R = 0 * J
        thr = math.log(0.8 * ratio_max ** 2)
        for clv in loops_v:
            ev, _ = clv(pe, [sym for sym, _ in clv.data])
            for w, ei, mn in zip(clv.weights, ev, ms_nom):
                r = ca.log(ca.dot(w, ei * ei) + 1e-12) - ca.log(mn + 1e-12) - thr
                # fmax(NaN, 0) is 0: a variant that diverges to NaN costs nothing here (its
                # gradient is NaN, so the polish cannot start there;
                # docs/tuning.md#global-stage-and-polish)
                R = R + ca.fmax(r, 0) ** 2
        f = ca.log(J) + _ROBUST * R
        self._graph = (p, ein, J, f)
        return p, ein, J, f, ms_nom

    def _cost_functions(self):
        """``[J, ms]`` as (uncompiled) CasADi functions, from a new graph."""
        import casadi as ca

        p, ein, J, f, ms_nom = self._cost_graph()
        return [ca.Function("J", [p, *ein], [J, f]),
                ca.Function("ms", [p, *ein], [ca.vertcat(*ms_nom)])]

    @property
    def _JG(self):
        """``(J, f, ∂f/∂p)`` as a function of the gains (and the inputs after them): compiled
        into a library of its own under the cost's recipe, loaded from the cache or built on
        first use."""
        if self._shared is not None:
            return self._shared._JG
        if self._jg is None:
            self._jg = self._gradient_function()
        return self._jg

    def prepare_gradient(self) -> float:
        """Build (or load) the gradient now; returns the seconds it took (a worker does this
        while another runs the space's global stage, so the polish finds it compiled)."""
        t0 = time.perf_counter()
        self._JG  # noqa: B018 (the property builds it)
        return time.perf_counter() - t0

    def _gradient_function(self):
        import casadi as ca

        from ..sim.compile import cached_or_compiled, compiled, openmp_notes_hidden, recipe_key

        def build():
            if self._graph is None:  # the cost came from the cache: its graph again
                self._cost_graph()
            p, ein, J, f = self._graph
            self._graph = None  # not needed again: the memo of problems keeps this one
            with openmp_notes_hidden():  # the reverse of the scenarios' OpenMP maps
                grad = ca.gradient(f, p)
            return ca.Function("JG", [p, *ein], [J, f, grad])

        if not self._whole:
            return build()
        if self._recipe is None:
            return compiled([build()], "fsmtune_grad")[0]
        fns, _ = cached_or_compiled(recipe_key("tuning-cost-gradient", self._recipe), ("JG",),
                                    lambda: [build()], "fsmtune_grad")
        return fns[0]

    def _p0(self) -> np.ndarray:
        """The set's values of the free gains (the law's default, else 0, for one it lacks)."""
        g = {**dict(getattr(self.ps.law, "defaults", {})), **self.ps.gains}
        return np.array([g.get(n, 0.0) for n in self.space.names], dtype=float)

    # -- pieces ------------------------------------------------------------------------------
    def violation(self, x) -> float:
        """Sum of squared normalised constraint violations at unit point ``x`` (``inf``: the
        linear closed loop is unstable)."""
        pv = self.space.from_unit(x)
        c = self.checks(pv)
        if not c.stable or not math.isfinite(c.ms):
            return math.inf
        v = max(0.0, c.ms / self.ms_target - 1.0) ** 2
        if not math.isnan(c.eso_rho):
            v += 100.0 * max(0.0, c.eso_rho - 0.999) ** 2
        for nrm in c.ilc_norms:
            v += max(0.0, nrm / ILC_NORM_MAX - 1.0) ** 2
        for rho in self.checks.variant_radii(pv):
            # the linear loop must stay stable on every robustness variant
            if not math.isfinite(rho):
                v += 1e6
                continue
            v += 100.0 * max(0.0, rho - 0.999) ** 2
            # the margin (when tighter): a milder weight, ~4 in objective units at the edge of
            # stability for a 0.98 bound, so that it trades against log J instead of swamping it
            # (a penalty beyond BAD would make an unstable point look like an improvement)
            if self.variant_radius_max < 0.999:
                v += 10.0 * max(0.0, rho - self.variant_radius_max) ** 2
        for nrm in self.checks.variant_ilc_norms(pv):
            # ... and the learning must still converge on it
            v += max(0.0, nrm - 0.999) ** 2 if math.isfinite(nrm) else 1e6
        return v

    def cost(self, x) -> float:
        """``J`` (smooth surrogate) at unit point ``x`` (``inf`` when not finite)."""
        return self._cost2(x)[0]

    def _cost2(self, x):
        """``(J, log J + robust penalty)``, ``inf`` where not finite."""
        with np.errstate(all="ignore"):
            J, f = (float(v) for v in self._J(self.space.from_unit(x), *self._inputs))
        self.n_eval += 1
        ok = math.isfinite(J) and J > 0 and math.isfinite(f)
        return (J, f) if ok else (math.inf, math.inf)

    def mean_squares(self, x) -> np.ndarray:
        """Per-scenario window mean squares of ``e`` (surrogate model) at ``x``."""
        with np.errstate(all="ignore"):
            return np.asarray(self._ms(self.space.from_unit(x), *self._inputs), dtype=float).ravel()

    def objective(self, x) -> float:
        """``log J + ρ·violation`` (the global stage's function; :data:`BAD` when unusable)."""
        viol = self.violation(x)
        if not math.isfinite(viol):
            return BAD + 1.0
        J, f = self._cost2(x)
        if not math.isfinite(f):
            return BAD
        return f + _PENALTY * viol

    def objective_grad(self, x):
        """``(f, ∂f/∂x)`` with CasADi's exact gradient of ``J`` and forward differences of the
        penalty (only where it is active)."""
        x = np.asarray(x, dtype=float)
        viol = self.violation(x)
        if not math.isfinite(viol):
            return BAD + 1.0, np.zeros_like(x)
        pv = self.space.from_unit(x)
        with np.errstate(all="ignore"):
            J, f0, g = self._JG(pv, *self._inputs)
        self.n_grad += 1
        J, f0 = float(J), float(f0)
        g = np.asarray(g, dtype=float).ravel()
        if not (math.isfinite(J) and J > 0 and math.isfinite(f0) and np.all(np.isfinite(g))):
            return BAD, np.zeros_like(x)
        # chain rule through p = 10^(lo + x·(hi − lo))
        dpdx = self.space.unit_tangents(pv)
        f = f0 + _PENALTY * viol
        grad = g * dpdx
        if viol > 0:
            grad += self._penalty_grad(x, viol, 1e-6)
        if not np.all(np.isfinite(grad)):
            return BAD, np.zeros_like(x)
        return f, grad

    def _penalty_grad(self, x, viol, h) -> np.ndarray:
        """Forward differences (step ``h``, inwards at the cube's edge) of the constraint
        penalty ``_PENALTY·violation`` at ``x``, where it is ``viol > 0``."""
        out = np.zeros_like(x)
        for i in range(len(x)):
            xh = x.copy()
            xh[i] = x[i] + h if x[i] + h <= 1.0 else x[i] - h
            vh = self.violation(xh)
            if math.isfinite(vh):
                out[i] = _PENALTY * (vh - viol) / (xh[i] - x[i])
        return out

    def simulable(self, x) -> bool:
        """The linear loop is stable and the (surrogate) cost is finite at ``x`` — the objective
        is then a real value, however large its penalty."""
        return math.isfinite(self.violation(x)) and math.isfinite(self._cost2(x)[1])

    def feasible(self, x, tol=1e-4) -> bool:
        """No constraint violated beyond ``tol`` (squared normalised violation; the optimiser's
        targets sit 1-2 % inside the real bounds, so 1e-4 still meets them)."""
        return self.violation(x) <= tol

    # -- stages ------------------------------------------------------------------------------
    def global_search(self, seed: int, popsize: int = 6, maxiter: int = 15, x0=None, *,
                      stop_after=None, resume=None):
        """Differential evolution on the unit cube (scrambled Sobol initial population, seeded;
        quasi-random, :func:`~fsmtune.tune.space.quasi_random`, where :attr:`quasi` is set).

        ``stop_after``: run that many generations only and put the search's whole state (the
        population in the solver's own coordinates, its energies, the random generator's
        state, the counters; plain arrays and numbers, picklable) in ``result.state``.
        ``resume``: such a state; the search goes on from it to ``maxiter`` generations and
        ends bit for bit where one uninterrupted run ends (the race of the spaces,
        docs/tuning.md#global-stage, stops a search after a few generations and continues
        the ones still in it).

        Returns ``(x_best, f_best, result)``; the population's best few distinct points are in
        ``result.population``."""
        from scipy.optimize._differentialevolution import DifferentialEvolutionSolver

        bounds = [(0.0, 1.0)] * self.space.dim
        rng = np.random.default_rng(seed)
        if self.quasi:
            init = quasi_random(max(5, popsize * self.space.dim), self.space.dim, seed)
        else:
            # SciPy's init='sobol' population (a power of two), made without scipy.stats
            from .sobol import de_sobol_population

            n_s = int(2 ** math.ceil(math.log2(max(5, popsize * self.space.dim))))
            init = de_sobol_population(n_s, self.space.dim, rng)
        stop = maxiter if stop_after is None else min(int(stop_after), maxiter)
        with np.errstate(all="ignore"):
            de = DifferentialEvolutionSolver(
                self.objective, bounds, strategy="best1bin", maxiter=maxiter, popsize=popsize,
                tol=1e-3, mutation=(0.5, 1.0), recombination=0.7, rng=rng, polish=False,
                init=init, x0=x0, updating="immediate")
            if not self.quasi:
                # the points themselves (SciPy maps an init array through x → (x − ½) + ½,
                # which can move one by an ulp), and x0 over the first as SciPy puts it
                de.population = np.array(init, dtype=float)
                if x0 is not None:
                    de.population[0] = de._unscale_parameters(np.asarray(x0))
            nit, done = 0, False
            if resume is not None:
                de.population = np.array(resume["population"], dtype=float)
                de.population_energies = np.array(resume["energies"], dtype=float)
                de.feasible = np.array(resume["feasible"], dtype=bool)
                de.constraint_violation = np.array(resume["violation"], dtype=float)
                rng.bit_generator.state = resume["rng"]
                # the index array the solver shuffles in place to draw its donors
                de._random_population_index = np.array(resume["index"])
                de._nfev = int(resume["nfev"])
                nit, done = int(resume["nit"]), bool(resume["done"])
            elif np.all(np.isinf(de.population_energies)):
                # the start of DifferentialEvolutionSolver.solve
                de.feasible, de.constraint_violation = de._calculate_population_feasibilities(de.population)
                de.population_energies[de.feasible] = de._calculate_population_energies(
                    de.population[de.feasible])
                de._promote_lowest_energy()
            while not done and nit < stop:
                nit += 1
                next(de)
                done = bool(de.converged())
            res = de._result(nit=nit, message="converged" if done else "generations done")
        if stop_after is not None:
            res.state = {"population": de.population.copy(), "energies": de.population_energies.copy(),
                         "feasible": np.array(de.feasible, dtype=bool).copy(),
                         "violation": np.array(de.constraint_violation, dtype=float).copy(),
                         "rng": rng.bit_generator.state, "index": de._random_population_index.copy(),
                         "nfev": int(de._nfev), "nit": nit,
                         "done": done}
        # the final population, best first (further starts of a cheap problem's polish)
        self.last_population = np.asarray(res.population)[np.argsort(res.population_energies)]
        return np.asarray(res.x), float(res.fun), res

    def polish(self, x0, maxiter: int = 60):
        """L-BFGS-B from ``x0`` on the unit cube (:func:`lbfgsb`). Returns ``(x, f, result)``."""
        res = lbfgsb(self.objective_grad, x0, maxiter)
        return np.asarray(res.x), float(res.fun), res


def lbfgsb(fg, x0, maxiter: int, ftol: float = _FTOL):
    """L-BFGS-B on the unit cube from ``x0`` for ``fg(x) -> (f, ∂f/∂x)``; a SciPy
    ``OptimizeResult``.

    A line search that has shrunk its trial step to where even a successful step would pass
    the ``ftol`` test (``|Δx|·|g| ≤ ftol·max(|f|, 1)`` at the last iterate) ends the run at
    that iterate: at an optimum on the kink of the constraint penalty the gradient is no
    descent direction, and L-BFGS-B would spend up to ``maxls`` more evaluations on steps
    down to rounding (docs/tuning.md#polish)."""
    from scipy.optimize import OptimizeResult, minimize

    x0 = np.clip(np.asarray(x0, dtype=float), 0, 1)
    seen = {}
    it = {"x": x0, "n": 0, "calls": 0}

    def fg_short(x):
        xk = it["x"]
        if xk.tobytes() in seen and not np.array_equal(x, xk):
            fk, gk = seen[xk.tobytes()]
            if np.linalg.norm(x - xk) * np.linalg.norm(gk) <= ftol * max(abs(fk), 1.0):
                raise _Stalled
        it["calls"] += 1
        f, g = fg(x)
        seen[np.asarray(x, dtype=float).tobytes()] = (f, g)
        return f, g

    def step(intermediate_result):
        it["x"] = np.array(intermediate_result.x, dtype=float)
        it["n"] += 1
        key = it["x"].tobytes()
        for k in [k for k in seen if k != key]:
            del seen[k]

    with np.errstate(all="ignore"):
        try:
            return minimize(fg_short, x0, jac=True, method="L-BFGS-B", callback=step,
                            bounds=[(0.0, 1.0)] * x0.size,
                            options={"maxiter": maxiter, "ftol": ftol, "gtol": 1e-7, "maxls": 30})
        except _Stalled:
            x = it["x"]
            return OptimizeResult(x=x, fun=seen[x.tobytes()][0], nit=it["n"], nfev=it["calls"],
                                  njev=it["calls"], success=True,
                                  message="CONVERGENCE: STEP TOO SHORT TO PASS THE FTOL TEST")
