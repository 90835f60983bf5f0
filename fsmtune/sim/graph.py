"""The closed loop as a CasADi graph of the free gains (the tuner's fast path).

:func:`build_closed_loop` makes one SX step ``Function`` of a loop period
(:func:`fsmtune.sim.loop.step` on CasADi ops) per group of structurally identical scenarios
(:func:`_group_scenarios`). A group without ILC rolls it over the horizon with ``mapaccum`` and
evaluates it with ``map`` over its scenarios (:func:`_horizon_outputs`); a learning group rolls
it over one trial and unrolls the trials in an MX graph with the kind's ``ilc_update`` between
them as a vector operation (:func:`_trial_outputs`). The scenario data are embedded as ``DM``
constants once, so a call converts nothing, or, for a loop whose function is generated as C,
made inputs of the function (a :class:`GraphPool`: gcc then has no data table to read). Loops
built with one pool (a cost's nominal loop and its robustness variants) also share their step
functions where only the plant's coefficients differ: those are then an input of the step.
The rolled functions are optionally compiled with gcc into the on-disk cache
(docs/model.md#the-sampled-loop, docs/tuning.md#compiled-cost-and-the-cache).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..controllers import base
from ..controllers.ilc import ilc_gains, ilc_update, learning_arch
from .oracle import trial_plan
from .loop import DIVERGENCE_FACTOR, OUTPUTS, init_state, scenario_data, step, trial_length

__all__ = ["ClosedLoop", "GraphPool", "build_closed_loop", "loop_data"]


@dataclass(frozen=True)
class _Group:
    """Scenarios sharing one step structure (same plant discretisation, delay, length, ...)."""

    indices: tuple
    key: tuple


class ClosedLoop:
    """The closed loop over a scenario set as a CasADi function of the free gains.

    Attributes
    ----------
    function : casadi.Function
        ``function(p) -> (e_0, …, e_{S−1}, u_0, …, u_{S−1})``: ``p`` is the column vector of the
        free gains in the order of :attr:`free`; ``e_i`` (1×n_i) the true error of scenario ``i``
        at every sample (``r − x`` or ``−(x + w)``, no noise), ``u_i`` the saturated command.
        Everything else (the other gains, plant, scenario data, noise) is a numeric constant;
        built with a :class:`GraphPool` that makes data inputs, the scenario data are inputs
        after ``p`` instead (:attr:`data`).
    free : tuple of str
        Names of the free gains.
    p0 : numpy.ndarray
        The ParamSet's values of the free gains (a starting point).
    scenarios : tuple of Scenario
    masks : list of numpy.ndarray (bool)
        Metric window of each scenario (``t >= metric_start_s``).
    weights : list of casadi.DM
        ``mask / mask.sum()`` as row vectors, so ``ca.dot(w_i, e_i**2)`` is a mean square.
    scales : list of float
        Signal scale of each scenario (for divergence checks: |e| > DIVERGENCE_FACTOR·scale).
    trial_len : list of int
        ILC trial length per scenario (0 without ILC).
    data : tuple of (casadi.MX, numpy.ndarray)
        The data inputs of :attr:`function` after ``p`` (symbol and value), in order; empty
        when the data are constants.

    Examples
    --------
    A cost is one line on top::

        cl = build_closed_loop(plant, ps, paper_table1(), free=("g", "g2"))
        p = ca.MX.sym("p", 2)
        ms = cl.mean_squares(p)               # list of MX, one per scenario
        cost = sum(ms)                        # sum of window mean squares (µrad²)
        # numeric: cl.evaluate(np.array([0.34, 0.05])) -> dict of numpy arrays
    """

    def __init__(self, function, free, p0, scenarios, masks, scales, trial_len, n_out, data=()):
        import casadi as ca

        self.function = function
        self.free = tuple(free)
        self.p0 = np.asarray(p0, dtype=float)
        self.scenarios = tuple(scenarios)
        self.masks = list(masks)
        self.weights = [ca.DM(m.astype(float) / max(1, m.sum())).T for m in masks]
        self.scales = list(scales)
        self.trial_len = list(trial_len)
        self._n = n_out
        self.data = tuple(data)

    def __call__(self, p, data=None):
        """``(e_list, u_list)`` for a symbolic or numeric gain vector ``p``; ``data``: the data
        inputs (default their values; their symbols keep them inputs of a larger graph)."""
        res = self.function(p, *(v for _, v in self.data) if data is None else data)
        if not isinstance(res, (list, tuple)):
            res = [res]
        S = len(self.scenarios)
        return list(res[:S]), list(res[S:2 * S])

    def mean_squares(self, p):
        """Mean square of ``e`` over each scenario's metric window (list, one per scenario)."""
        import casadi as ca

        e, _ = self(p)
        return [ca.dot(w, ei * ei) for w, ei in zip(self.weights, e)]

    def evaluate(self, p=None) -> dict:
        """Numeric run at ``p`` (default :attr:`p0`): ``{'e': [...], 'u': [...], 'rmse': array,
        'max_abs': array, 'diverged': array}`` with numpy arrays."""
        p = self.p0 if p is None else np.asarray(p, dtype=float)
        e, u = self(p)
        e = [np.asarray(x).ravel() for x in e]
        u = [np.asarray(x).ravel() for x in u]
        rmse, mx, div = [], [], []
        for ei, m, s in zip(e, self.masks, self.scales):
            bad = not np.all(np.abs(ei) <= DIVERGENCE_FACTOR * s)
            div.append(bad)
            rmse.append(math.inf if bad else float(np.sqrt(np.mean(ei[m] ** 2))))
            mx.append(math.inf if bad else float(np.max(np.abs(ei[m]))))
        return {"e": e, "u": u, "rmse": np.array(rmse), "max_abs": np.array(mx),
                "diverged": np.array(div)}


def _jit_dir() -> str:
    """A private temporary directory for CasADi's JIT objects, removed at interpreter exit.

    CasADi's shell compiler otherwise writes ``jit_tmp*.c`` / ``*.so`` into the current working
    directory and leaves them there, which litters the user's project folder."""
    global _JIT_DIR
    if _JIT_DIR is None:
        import atexit
        import shutil
        import tempfile

        _JIT_DIR = tempfile.mkdtemp(prefix="fsmtune-jit-")
        atexit.register(shutil.rmtree, _JIT_DIR, True)
    return _JIT_DIR


_JIT_DIR = None


def _jit_opts(flags=("-O1",)) -> dict:
    # CasADi's own clean-up would run after our rmtree at exit and warn; the directory is ours.
    return {"jit": True, "compiler": "shell", "jit_cleanup": False,
            "jit_options": {"compiler": "gcc", "flags": list(flags), "verbose": False,
                            "cleanup": False, "directory": _jit_dir() + "/"}}


#: a step shares its function with other plants only up to this many coefficients: the rolled
#: step repeats its inputs at every sample, and the some 200 coefficients of the 17-mode
#: CubeSpec model repeated over 4000 samples made its costs twice as slow; the 8 of a single
#: mode cost some 5 % of a gradient, which a cold tune's shorter compile pays for
SHARED_STEP_COEFS_MAX = 32


class GraphPool:
    """What closed loops built together share (:func:`build_closed_loop`'s ``pool``).

    The loops of one pool must have the same controller set, free gains, smoothing and
    hysteresis model (a cost's nominal loop and its robustness variants); they may differ in the
    plant and the scenarios. Groups of scenarios whose steps differ only in the plant's
    coefficients (a gain variant) share one step function, rolled once, with the coefficients
    as its input (up to :data:`SHARED_STEP_COEFS_MAX` of them). With ``data_inputs`` the data of the groups without learning are inputs of
    the loops' functions too, identical data under one symbol (:attr:`data`).
    """

    def __init__(self, data_inputs: bool = True):
        self.data_inputs = bool(data_inputs)
        #: ``{(shape, digest): (casadi.MX, numpy.ndarray)}``, in the order of registration
        self.data = {}
        self._steps = {}
        self._rolled = {}


class _Coef:
    """The plant's coefficients as entries of a symbol (see :func:`step`'s ``coef``)."""

    def __init__(self, disc, m):
        nx, M = disc.nx, disc.substeps
        self.Ad = np.zeros((nx, nx), dtype=object)
        self.G0 = np.zeros(nx, dtype=object)
        self.G1 = np.zeros(nx, dtype=object)
        self.Phi = np.zeros((nx, M), dtype=object)
        self.feedthrough = 0.0
        i = 0
        for name, at in disc.terms.items():
            for ix in at:
                if name == "feedthrough":
                    self.feedthrough = m[i]
                else:
                    getattr(self, name)[ix] = m[i]
                i += 1


def _coef_values(disc) -> np.ndarray:
    """The coefficients of ``disc`` in the order of :class:`_Coef`'s symbol."""
    vals = []
    for name, at in disc.terms.items():
        a = getattr(disc, name)
        vals += [float(a) if name == "feedthrough" else float(a[ix]) for ix in at]
    return np.array(vals, dtype=float)


def _step_function(law, ps, plant_g, disc, topology, D, arch, hysteresis, ops, free, nz, ndata,
                   name="loop_step", eps_input=False, coef_input=False):
    """SX Function ``(z, dk, c, p) -> (z_next, out)`` of one period; with ``coef_input`` a fifth
    input ``m``, the plant's coefficients (:func:`_coef_values`), instead of their numbers."""
    import casadi as ca

    z = ca.SX.sym("z", nz)
    dk = ca.SX.sym("dk", ndata)
    c = ca.SX.sym("c")
    p = ca.SX.sym("p", len(free) + (1 if eps_input else 0))
    if eps_input:  # the smoothing width is the last entry of p (one compile serves every stage)
        ops = base.casadi_ops(eps=p[len(free)])
    gains = dict(plant_g)
    for i, nm in enumerate(free):
        gains[nm] = p[i]
    g = law.derive(ops, ps, gains)
    zl = [z[i] for i in range(nz)]
    dl = [dk[i] for i in range(ndata)]
    m = ca.SX.sym("m", sum(map(len, disc.terms.values()))) if coef_input else None
    zn, out = step(ops, law, ps, g, disc, topology, D, zl, dl, c, arch, hysteresis,
                   coef=None if m is None else _Coef(disc, [m[i] for i in range(m.numel())]))
    ins, names = [z, dk, c, p], ["z", "dk", "c", "p"]
    if m is not None:
        ins, names = ins + [m], names + ["m"]
    return ca.Function(name, ins, [ca.vertcat(*zn), ca.vertcat(*out)], names, ["z_next", "out"])


#: compiled functions of this process (rolled horizons and trials by step function and length;
#: the learning update by its serialisation), at most 32: a JIT compile is the dominant cost of
#: building a problem, and structurally identical loops recur (the ILC learning choices differ
#: only in the trial update, not in the step; smoothing stages)
_COMPILED: dict = {}


def _kept(key, make):
    """``make()`` once per ``key`` in this process (:data:`_COMPILED`, the oldest out first)."""
    fn = _COMPILED.get(key)
    if fn is None:
        if len(_COMPILED) >= 32:
            _COMPILED.pop(next(iter(_COMPILED)))
        fn = _COMPILED[key] = make()
    return fn


def _mapaccum(F, name, n, opts):
    """``F.mapaccum(name, n, [0], [0])``, compiled when ``opts`` is non-empty, and cached.

    Compiled means generated as C with its first reverse derivative (the tuner's gradients are
    reverse mode) and built into a shared library of the on-disk cache (:func:`fsmtune.sim.compile.compiled`, keyed
    by the serialised step function, its whole expression graph with its constants, and the
    length): the next process loads it instead of running gcc again, and CasADi finds the
    derivatives in the same library. Without a C compiler CasADi's own JIT (``opts``) is
    tried. In this process at most 32 functions are kept."""
    if not opts:
        return F.mapaccum(name, n, [0], [0], opts)
    import hashlib

    digest = hashlib.sha256(F.serialize().encode()).hexdigest()
    return _kept(("mapaccum", digest, name, int(n)), lambda: _compiled_mapaccum(
        F, name, n, digest) or F.mapaccum(name, n, [0], [0], opts))


def _compiled_function(fn, name):
    """``fn`` with its first reverse derivative as an external function of a cached library
    (keyed by the serialised function), or ``fn`` itself when it cannot be compiled. In this
    process at most 32 are kept."""
    import hashlib

    from .compile import cached_or_compiled, recipe_key

    digest = hashlib.sha256(fn.serialize().encode()).hexdigest()
    return _kept(("function", digest, name), lambda: cached_or_compiled(
        recipe_key("function-adj1", digest, name), (name,), lambda: [fn, fn.reverse(1)],
        f"fsmtune_{name}")[0][0])


def _compiled_mapaccum(F, name, n, digest):
    """The rolled ``F`` as an external function of a cached library, or ``None``."""
    from .compile import cached_or_compiled, recipe_key

    built = []

    def build():
        built.append(F.mapaccum(name, n, [0], [0]))
        return [built[0], built[0].reverse(1)]

    out, _ = cached_or_compiled(recipe_key("mapaccum-adj1", digest, name, int(n)), (name,), build,
                                f"fsmtune_{name}")
    return None if built and out[0] is built[0] else out[0]  # (the same one: not compiled)


def build_closed_loop(plant, ps, scenarios, hysteresis=None, free=(), ops=None, eps=None,
                      jit=False, seed=0, outputs="eu", parallel=False, pool=None):
    """The closed loop over ``scenarios`` as one CasADi function of the free gains.

    Parameters
    ----------
    plant : PlantModel
        The plant, discretised exactly per scenario (its data are constants of the graph).
    ps : ParamSet
        Controller kind, options and the values of all gains (the non-free ones are constants).
    scenarios : sequence of Scenario, or a set name / file (see :func:`~.scenarios.get_scenarios`)
        The runs; scenarios of one structure share a step function.
    hysteresis : object, optional
        Hysteresis model in front of the plant (``init_state()``, ``step(ops, state, u)``; see
        :func:`fsmtune.sim.loop.step`).
    free : sequence of str
        Names of the gains that become the entries of the symbolic vector ``p``. Gains named here
        but absent from ``ps.gains`` take the law's default or 0.
    ops : ops namespace, optional
        Default ``casadi_ops(eps)``: exact CasADi math when ``eps is None``; smooth surrogates of
        ``sgn``/``|·|``/``sig`` with width ``eps`` for gradient-based optimisation.
    eps : float, ``'input'`` or None, optional
        See ``ops``. ``'input'``: the smooth surrogates' width is not a constant of the graph but
        an extra last entry of the function's input ``p`` (length ``len(free) + 1``; :attr:`p0`
        still holds the free gains only), so one JIT compile serves every smoothing stage.
    jit : bool
        Compile the per-scenario horizon functions with gcc (``compiler: 'shell'``). Costs a few
        seconds once; evaluation is then several times faster.
    seed : int
        Run seed combined with each scenario's seed for the noise.
    parallel : bool
        The caller generates C for the function (:func:`fsmtune.sim.compile.compiled`): the
        scenarios of a group are an OpenMP map, whose generated loop runs them in parallel
        threads (CasADi's own evaluator runs it serially).
    outputs : {'eu', 'all'}
        ``'all'`` additionally returns, per scenario, the whole output matrix
        (:data:`OUTPUTS` rows then the controller state) as extra outputs after the ``u_i``.
    pool : GraphPool, optional
        Share step functions with the other loops of the pool; with its ``data_inputs`` the
        data of each group without learning are an input of the function
        (:attr:`ClosedLoop.data`, :func:`loop_data`) instead of a constant. Learning groups
        keep their data constant.

    Returns
    -------
    ClosedLoop
    """
    import casadi as ca
    from .scenarios import get_scenarios

    scs = get_scenarios(scenarios)
    law = ps.law
    eps_input = isinstance(eps, str)
    if eps_input and eps != "input":
        raise ValueError(f"eps must be a number, None or 'input', not {eps!r}")
    ops_given = ops is not None
    if ops is None:
        ops = base.casadi_ops(eps=None if eps_input else eps)
    free = tuple(free)
    base_g = dict(getattr(law, "defaults", {}))
    base_g.update(ps.gains)
    p0 = np.array([base_g.get(nm, 0.0) for nm in free], dtype=float)
    const_g = {k: v for k, v in base_g.items() if k not in free}
    arch = learning_arch(ps)
    ilc = arch is not None
    sds = [scenario_data(plant, sc, seed) for sc in scs]
    groups = _group_scenarios(ps, scs, sds, ilc)
    data = _register_data(pool, groups, sds) if pool is not None and pool.data_inputs else {}
    nc = law.state_size(ps)
    n_out = len(OUTPUTS) + nc
    p = ca.MX.sym("p", len(free) + (1 if eps_input else 0))
    results = {}
    mx_ops = base.casadi_ops(eps=p[len(free)] if eps_input else eps)
    for key, idx in groups.items():
        sd0 = sds[idx[0]]
        sc0 = sd0.scenario
        D = sc0.delay_frames
        z0 = init_state(law, ps, sd0.disc, D, hysteresis)
        opts = _jit_opts() if jit else {}

        def make(coef_input, sd0=sd0, sc0=sc0, D=D, z0=z0):
            return _step_function(law, ps, const_g, sd0.disc, sc0.topology, D, arch, hysteresis,
                                  ops, free, len(z0), sd0.data.shape[0], eps_input=eps_input,
                                  coef_input=coef_input)

        shared = None  # the pool, where this group's rolled functions are shared
        if pool is None or sum(map(len, sd0.disc.terms.values())) > SHARED_STEP_COEFS_MAX:
            F, coef = make(False), None
        else:
            # everything the step depends on but the plant's coefficients (the loops of a pool
            # share the controller set, free gains, smoothing and hysteresis model)
            skey = (id(ps), id(hysteresis), free, eps_input, None if ops_given else eps,
                    id(ops) if ops_given else None, key[:6], sc0.topology, arch, len(z0),
                    sd0.data.shape[0], sd0.disc.m, sd0.disc.C.tobytes(),
                    tuple((k, tuple(v)) for k, v in sd0.disc.terms.items()))
            if skey not in pool._steps:
                # the objects named by id stay referenced while the pool is: no id is reused
                pool._steps[skey] = (make(True), (ps, hysteresis, ops))
            F, coef, shared = pool._steps[skey][0], ca.DM(_coef_values(sd0.disc)), pool
        if not ilc:
            results.update(_horizon_outputs(F, idx, sds, z0, p, opts, parallel,
                                            data[key][0] if key in data else None, coef, shared))
        else:
            gains = {**const_g, **{nm: p[j] for j, nm in enumerate(free)}}
            results.update(_trial_outputs(F, idx, sds, z0, p, opts, key[5], ps, gains, mx_ops,
                                          coef, shared))
    inputs = _distinct(data)
    fun = _loop_function(p, [results[i] for i in range(len(scs))], outputs,
                         [sym for sym, _ in inputs])
    return ClosedLoop(fun, free, p0, scs, [sd.mask for sd in sds], [sd.scale for sd in sds],
                      [trial_length(ps, sc) if ilc else 0 for sc in scs], n_out, inputs)


def loop_data(plant, ps, scenarios, seed, pool) -> list:
    """Register in ``pool`` the data that :func:`build_closed_loop` with ``pool=pool`` makes
    inputs, without building anything (the values a cost loaded from the cache is called
    with); returns the loop's ``(symbol, value)`` inputs in order.

    Parameters
    ----------
    plant, ps, scenarios, seed
        As for :func:`build_closed_loop`.
    pool : GraphPool
        The pool (its :attr:`GraphPool.data`), filled in place.
    """
    from .scenarios import get_scenarios

    scs = get_scenarios(scenarios)
    ilc = learning_arch(ps) is not None
    sds = [scenario_data(plant, sc, seed) for sc in scs]
    return _distinct(_register_data(pool, _group_scenarios(ps, scs, sds, ilc), sds))


def _distinct(data) -> list:
    """The ``(symbol, value)`` inputs of ``data`` (:func:`_register_data`) in order, once each."""
    return list({id(v[0]): v for v in data.values()}.values())


def _register_data(pool, groups, sds) -> dict:
    """``{group key: (symbol, value)}`` for the groups without learning (``key[5] == 0``): each
    group's data side by side (the order of its ``map``), under one symbol per distinct value
    in ``pool``."""
    import hashlib

    import casadi as ca

    out = {}
    for key, idx in groups.items():
        if key[5]:
            continue
        arr = np.ascontiguousarray(np.hstack([sds[i].data for i in idx]), dtype=float)
        k = (arr.shape, hashlib.sha256(arr.tobytes()).hexdigest())
        if k not in pool.data:
            pool.data[k] = (ca.MX.sym(f"data_{len(pool.data)}", *arr.shape), arr)
        out[key] = pool.data[k]
    return out


def _group_scenarios(ps, scs, sds, ilc) -> dict:
    """The scenarios that share one step structure — period, delay, topology, sub-steps,
    length, ILC trial and the plant discretisation's matrices — as ``{key: [indices]}`` in the
    order of first appearance; ``key[5]`` is the ILC trial length (0 without ILC). A learning
    set on a scenario without a trial is a ``ValueError``."""
    groups = {}
    for i, (sc, sd) in enumerate(zip(scs, sds)):
        N = trial_length(ps, sc) if ilc else 0
        if ilc and N <= 0:
            raise ValueError(f"scenario {sc.name!r} has no ILC trial length (not periodic in samples)")
        key = (sc.ts_s, sc.delay_frames, sc.topology, sd.disc.substeps, sd.n, N,
               sd.disc.Ad.tobytes(), sd.disc.G0.tobytes(), sd.disc.G1.tobytes(), sd.disc.Phi.tobytes(),
               sd.disc.C.tobytes(), sd.disc.feedthrough)
        groups.setdefault(key, []).append(i)
    return groups


def _rolled(pool, key, build):
    """``build()`` once per ``key`` in ``pool`` (without a pool, every time). The keys name
    functions by ``id``: only those the pool keeps (its shared steps and what it rolled) may be
    keys, so that no id is reused while the pool lives."""
    if pool is None:
        return build()
    if key not in pool._rolled:
        pool._rolled[key] = build()
    return pool._rolled[key]


def _horizon_outputs(F, idx, sds, z0, p, opts, parallel=False, data=None, coef=None,
                     pool=None) -> dict:
    """The horizon path of a group without learning: the step ``F`` rolled over the horizon with
    ``mapaccum`` (the state accumulated; data, correction and gains mapped), one call mapped
    over the group's scenarios ``idx`` (an OpenMP map when ``parallel``); ``data``: the
    symbol of the group's data (default: their values as a constant); ``coef``: the plant's
    coefficients when ``F`` takes them; ``pool``: where the rolled functions are shared.
    Returns ``{scenario index: output matrix}``."""
    import casadi as ca

    from .compile import openmp_notes_hidden

    sd0 = sds[idx[0]]
    S = len(idx)
    # z accumulated; dk, c, p (and the coefficients) mapped
    H = _rolled(pool, (id(F), "horizon", sd0.n, bool(opts)),
                lambda: _mapaccum(F, "horizon", sd0.n, opts))
    Hm = H
    if S > 1 and parallel:
        # generated as C: its loop runs the group's scenarios in parallel threads (the same
        # arithmetic per run, so the same bits); CasADi's own evaluator would run them serially
        def par():
            with openmp_notes_hidden():
                return H.map(S, "openmp")

        Hm = _rolled(pool, (id(H), "openmp", S), par)
    elif S > 1:
        Hm = _rolled(pool, (id(H), "serial", S), lambda: H.map(S))
    Z0 = ca.DM(np.tile(z0[:, None], (1, S)))
    Dall = ca.DM(np.hstack([sds[i].data for i in idx])) if data is None else data
    _, OUT = Hm(Z0, Dall, 0, p, *(() if coef is None else (coef,)))
    return {i: OUT[:, s * sd0.n:(s + 1) * sd0.n] for s, i in enumerate(idx)}


def _trial_outputs(F, idx, sds, z0, p, opts, N, ps, gains, mx_ops, coef=None, pool=None) -> dict:
    """The unrolled-ILC path of a learning group: the step ``F`` rolled over one trial of ``N``
    samples, the trials of each scenario of ``idx`` chained in an MX graph with the kind's
    ``ilc_update`` between them (a vector operation on the correction, from the error the
    controller saw; a last partial trial is padded, run and cut, without an update). ``gains``
    are the gains (the free ones entries of ``p``), ``mx_ops`` the MX math; ``coef`` and
    ``pool`` as for :func:`_horizon_outputs`. Returns ``{scenario index: output matrix}``."""
    import casadi as ca

    T = _rolled(pool, (id(F), "trial", N, bool(opts)), lambda: _mapaccum(F, "trial", N, opts))
    extra = () if coef is None else (coef,)
    g_num = ilc_gains(mx_ops, ps, ps.law.derive(mx_ops, ps, gains))
    update = _update_function(mx_ops, ps, g_num, N, compile_=bool(opts))
    ndata = sds[idx[0]].data.shape[0]
    out = {}
    for i in idx:
        sd = sds[i]
        z = ca.DM(z0)
        c = ca.MX(N, 1)
        c1 = ca.MX(N, 1)
        cols = []
        for j, (s0, L) in enumerate(trial_plan(sd.n, N), start=1):
            cseq = mx_ops.circshift(c, 1).T
            dtr = sd.data[:, s0:s0 + L]
            if L < N:  # a last partial trial: pad, run, keep the first L samples
                dtr = np.hstack([dtr, np.zeros((ndata, N - L))])
            Zs, OUT = T(z, ca.DM(dtr), cseq, p, *extra)
            z = Zs[:, -1]
            cols.append(OUT[:, :L])
            if L == N:
                e_seen = OUT[1, :]
                c = update(c, c1, e_seen.T, j)
        out[i] = ca.horzcat(*cols)
    return out


def _update_function(mx_ops, ps, g_num, N, compile_=False):
    """``update(c_j, c_1, e_j, j)``: the kind's ``ilc_update`` as one call of a CasADi
    ``Function`` made once, its learning gains and forgetting weight inputs. The unrolled graph
    makes one update per trial and scenario (over a thousand per problem), and each update
    built inline is some forty vector nodes, most of the build's time; the call computes the
    same operations. Inline where a gain the update needs as a number is a symbol. With
    ``compile_`` the function (and its reverse derivative) is compiled like the trial function
    (:func:`_compiled_function`): a Q filter of ``m`` taps is ``3m`` vector nodes, which
    CasADi's virtual machine runs one by one at every trial of every evaluation."""
    import casadi as ca

    from ..controllers.ilc import ilc_phi

    def inline(c, c1, e, j):
        return ilc_update(mx_ops, ps, g_num, c, c1, e, j)

    names = ("ilc_p", "ilc_gamma")
    # the lead and the Q-filter's taps shape the update (shifts, weights): numbers
    fixed = {k: v for k, v in g_num.items() if k == "ilc_lead" or k.startswith("ilc_q_")}
    if any(isinstance(v, (ca.MX, ca.SX)) for v in fixed.values()):
        return inline
    cj, c1, e = (ca.MX.sym(n, N) for n in ("c_j", "c_1", "e_j"))
    phi, *gs = (ca.MX.sym(n) for n in ("phi", *names))
    out = ilc_update(mx_ops, ps, {**fixed, **dict(zip(names, gs))}, cj, c1, e, 1, phi=phi)
    fn = ca.Function("ilc_update", [cj, c1, e, phi, *gs], [out])
    if compile_:
        fn = _compiled_function(fn, "ilc_update")

    def call(c, c_1, e_j, j):
        return fn(c, c_1, e_j, ilc_phi(ps, g_num, j), *(g_num[n] for n in names))

    return call


def _loop_function(p, results, outputs, data=()):
    """``casadi.Function('closed_loop', [p, *data], e_0.., u_0.. [, out_0..])`` from the output
    matrix of each scenario (rows :data:`OUTPUTS`, then the controller state)."""
    import casadi as ca

    S = len(results)
    outs = [results[i][0, :] for i in range(S)] + [results[i][2, :] for i in range(S)]
    names = [f"e_{i}" for i in range(S)] + [f"u_{i}" for i in range(S)]
    if outputs == "all":
        outs += [results[i] for i in range(S)]
        names += [f"out_{i}" for i in range(S)]
    return ca.Function("closed_loop", [p, *data], outs,
                       ["p", *(f"data_{i}" for i in range(len(data)))], names)
