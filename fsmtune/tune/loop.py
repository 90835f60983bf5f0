"""The sampled closed loop of CONTROL.md, written once as an ops-generic step.

Sampling convention (the one the reference figures of CONTROL.md were reproduced with)
--------------------------------------------------------------------------------------
At each sample instant ``t_k = k·Ts``:

1. the sensor samples the plant *at* ``t_k``: ``y_k = x(t_k)`` (``tracking``) or
   ``y_k = x(t_k) + w(t_k)`` (``ccd``), plus noise ``n_k`` (data, seeded);
2. the measurement goes through a delay line of ``delay_frames`` periods: the controller called
   at ``t_k`` sees ``y_{k−D}`` (zeros before the first frame arrives);
3. the controller computes the saturated command ``u_k`` from ``r_k`` and ``y_{k−D}``
   (serial ILC adds its correction to ``r_k``; parallel ILC passes it as ``u_ff``);
4. the hysteresis model (if any) maps ``u_k`` to the plant input ``v_k``;
5. ``v_k`` is held over ``[t_k, t_{k+1})`` and the plant is integrated *exactly* (matrix
   exponential), the input disturbance ``d`` with ``substeps`` piecewise-constant sub-steps
   (midpoint values) inside the period. A plant delay ``delay_s`` (from identification) is
   discretised exactly as a fractional input delay.

So a command computed at ``t_k`` first shows in ``x(t_{k+1})`` and reaches the controller at
``t_{k+1+D}``: with ``delay_frames = 1`` the loop has two periods of delay from command to
measurement (ZOH + camera frame). The metric error is the true error at the sample instants,
``e_k = r_k − x(t_k)`` (``tracking``) or ``e_k = −(x(t_k) + w(t_k))`` (``ccd``), without noise.

Implementations
---------------
* :func:`step` — the loop of one period, for any ``ops`` (numpy or CasADi).
* :func:`run_numpy` — a plain Python loop over :func:`step` with numpy floats: the oracle.
* :func:`build_closed_loop` — the fast path: a CasADi ``Function`` of one step, rolled with
  ``mapaccum``, mapped over scenarios, ILC trials unrolled; optionally JIT-compiled with gcc.

ILC (CONTROL.md eq. 29 and item 4 of "Measured")
------------------------------------------------
Trials of ``N = scenario.trial_len`` samples run back to back from ``t = 0``. The controller call
at in-trial sample ``t`` uses the correction ``c[(t+1) mod N]`` (the correction is indexed by the
sample at which its effect on the plant starts). Between trials ``c`` is updated as one vector
operation with the kind's ``ilc_update(ops, ps, g, c_j, c_1, e_j, j)`` from the error the
controller saw, ``e_seen = r − y_{k−D}``. ILC is active when the ParamSet option ``ilc_arch`` is
``serial`` or ``parallel`` (``improved-adrc-ilc`` defaults to ``parallel``).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..controllers import base
from ..controllers.ilc import ilc_update

__all__ = ["PlantDiscretisation", "discretise_plant", "ScenarioData", "scenario_data", "IlcConfig",
           "ilc_config", "step", "run_numpy", "ClosedLoop", "build_closed_loop", "OUTPUTS",
           "DIVERGENCE_FACTOR"]

#: Rows of the per-sample output of :func:`step`, in order (the controller state follows).
OUTPUTS = ("e", "e_seen", "u", "y_seen", "v")

#: A run is *diverged* when any |e| exceeds this factor times the scenario's signal scale.
DIVERGENCE_FACTOR = 1e4


# --------------------------------------------------------------------------------------------
# plant
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class PlantDiscretisation:
    """Exact ZOH discretisation of eq. 1 over one period with sub-steps and input delay.

    ``x_{k+1} = Ad·x_k + G0·v_{k−m} + G1·v_{k−m−1} + Σ_j Phi[:, j]·d_j`` with ``x = [x, ẋ]``.
    ``m`` whole periods of plant delay; ``G1 = 0`` when the delay is a whole number of periods.
    """

    Ad: np.ndarray
    G0: np.ndarray
    G1: np.ndarray
    Phi: np.ndarray
    m: int
    substeps: int

    @property
    def n_vbuf(self) -> int:
        """Past plant inputs kept in the loop state (``m + 1`` when delayed, else 0)."""
        return 0 if (self.m == 0 and not np.any(self.G1)) else self.m + 1


def _expm_int(A, B, h):
    """``(e^{A·h}, ∫_0^h e^{A·s} ds·B)`` via the augmented matrix exponential (exact ZOH)."""
    from scipy.linalg import expm

    n, p = A.shape[0], B.shape[1]
    M = np.zeros((n + p, n + p))
    M[:n, :n] = A
    M[:n, n:] = B
    E = expm(M * h)
    return E[:n, :n], E[:n, n:]


def discretise_plant(plant, ts_s: float, substeps: int = 1, dx1: float = 0.0, dx2: float = 0.0
                     ) -> PlantDiscretisation:
    """Discretise ``ẍ + a1·ẋ + a0·x = b·v(t − delay) + dx1·x + dx2·ẋ + d(t)`` exactly.

    Parameters
    ----------
    plant : PlantModel
    ts_s : float
        Period (s).
    substeps : int
        Number of piecewise-constant values of ``d`` per period.
    dx1, dx2 : float
        State-feedback part of the input disturbance (CONTROL.md paper-sim: ``dx2 = −25``),
        folded into the system matrix so it is integrated exactly.
    """
    A = np.array([[0.0, 1.0], [-plant.a0 + dx1, -plant.a1 + dx2]])
    Bv = np.array([[0.0], [plant.b]])
    Bd = np.array([[0.0], [1.0]])
    M = int(substeps)
    h = ts_s / M
    Ah, Bdh = _expm_int(A, Bd, h)
    Ad = np.linalg.matrix_power(Ah, M)
    Phi = np.column_stack([np.linalg.matrix_power(Ah, M - 1 - j) @ Bdh[:, 0] for j in range(M)])
    tau = float(plant.delay_s)
    m = int(math.floor(tau / ts_s + 1e-12))
    frac = tau - m * ts_s
    if frac <= 1e-12 * ts_s:
        _, G0 = _expm_int(A, Bv, ts_s)
        G1 = np.zeros_like(G0)
    else:
        # v_{k-m} acts over [t_k + frac, t_{k+1}), v_{k-m-1} over [t_k, t_k + frac)
        _, G0 = _expm_int(A, Bv, ts_s - frac)
        Ea, Gf = _expm_int(A, Bv, frac)
        E_rest, _ = _expm_int(A, Bv, ts_s - frac)
        G1 = E_rest @ Gf
    return PlantDiscretisation(Ad, G0[:, 0], G1[:, 0], Phi, m, M)


# --------------------------------------------------------------------------------------------
# scenario data (everything time-varying, supplied to the step as data)
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class ScenarioData:
    """Per-sample inputs of one scenario: rows ``r, w, n, d_0..d_{M−1}`` (``data``, shape
    ``(3 + M, n)``), the metric mask, the plant discretisation and the signal scale."""

    scenario: object
    data: np.ndarray
    mask: np.ndarray
    disc: PlantDiscretisation
    scale: float

    @property
    def n(self) -> int:
        return self.data.shape[1]


def scenario_data(plant, sc, seed: int = 0) -> ScenarioData:
    """Generate the seeded data of scenario ``sc`` for ``plant`` (noise drawn here, once)."""
    n, ts, M = sc.n_samples, sc.ts_s, sc.n_substeps
    t = np.arange(n) * ts
    r = sc.reference_at(t)
    w = sc.beam_at(t)
    rng_meas = np.random.default_rng(np.random.SeedSequence([int(seed), int(sc.seed), 1]))
    rng_dist = np.random.default_rng(np.random.SeedSequence([int(seed), int(sc.seed), 2]))
    noise = rng_meas.normal(0.0, sc.noise_rms, n) if sc.noise_rms > 0 else np.zeros(n)
    # input disturbance at the sub-step midpoints
    tm = (t[:, None] + (np.arange(M)[None, :] + 0.5) * (ts / M))
    d = np.zeros((n, M))
    for s in sc.disturbance:
        d += s(tm)
    if sc.disturbance_noise > 0:
        nh = int(math.ceil(sc.duration_s / sc.disturbance_noise_hold_s)) + 2
        held = rng_dist.uniform(-sc.disturbance_noise, sc.disturbance_noise, nh)
        d += held[np.floor(tm / sc.disturbance_noise_hold_s + 1e-9).astype(int)]
    data = np.vstack([r, w, noise, d.T])
    disc = discretise_plant(plant, ts, M, sc.disturbance_x1, sc.disturbance_x2)
    scale = max(float(np.max(np.abs(r), initial=0.0)), float(np.max(np.abs(w), initial=0.0)),
                sc.noise_rms, 1e-6)
    return ScenarioData(sc, data, sc.metric_mask.copy(), disc, scale)


# --------------------------------------------------------------------------------------------
# ILC configuration
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class IlcConfig:
    """Where the learned signal is applied (``serial``: reference; ``parallel``: plant input)."""

    arch: str


def ilc_config(ps) -> IlcConfig | None:
    """The ILC configuration of a ParamSet, or ``None`` without ILC.

    Same semantics as ``fsmtune.controllers.ilc``: learning is on with option ``ilc = True``
    or for kind ``improved-adrc-ilc``; option ``ilc_arch`` is ``parallel`` (default) or
    ``serial``."""
    if not bool(ps.option("ilc", ps.controller == "improved-adrc-ilc")):
        return None
    arch = ps.option("ilc_arch", "parallel")
    if arch not in ("serial", "parallel"):
        raise ValueError(f"option ilc_arch={arch!r} is not valid; valid: 'parallel', 'serial'")
    return IlcConfig(str(arch))


def _ilc_gains(ops, ps, g):
    """``g`` completed with the resolved ILC constants (``ilc_derive`` of the controllers)."""
    from ..controllers.ilc import ilc_derive

    return {**g, **ilc_derive(ops, ps, g)}


# --------------------------------------------------------------------------------------------
# the step
# --------------------------------------------------------------------------------------------
def state_layout(law, ps, disc: PlantDiscretisation, delay_frames: int, hysteresis=None):
    """Sizes of the loop state ``[plant(2), controller, hysteresis, y delay line, v buffer]``."""
    nc = law.state_size(ps)
    nh = 0 if hysteresis is None else len(np.asarray(hysteresis.init_state()))
    return 2, nc, nh, int(delay_frames), disc.n_vbuf


def init_state(law, ps, disc, delay_frames, hysteresis=None) -> np.ndarray:
    parts = [np.zeros(2), np.asarray(law.init_state(ps), dtype=float)]
    if hysteresis is not None:
        parts.append(np.asarray(hysteresis.init_state(), dtype=float))
    parts += [np.zeros(int(delay_frames)), np.zeros(disc.n_vbuf)]
    return np.concatenate(parts)


def step(ops, law, ps, g, disc: PlantDiscretisation, topology: str, delay_frames: int,
         z, dk, c=0.0, arch=None, hysteresis=None):
    """One controller period of the closed loop (see the module docstring for the convention).

    Parameters
    ----------
    ops : base ops namespace (numpy or CasADi)
    law, ps, g : the controller law, its ParamSet and derived gains (``law.derive``)
    disc : PlantDiscretisation
    topology : {'tracking', 'ccd'}
    delay_frames : int
    z : sequence
        Loop state (see :func:`state_layout`).
    dk : sequence
        This sample's data ``[r, w, n, d_0..d_{M−1}]``.
    c : scalar
        ILC correction for this call (0 without ILC).
    arch : {None, 'serial', 'parallel'}
    hysteresis : object with ``init_state()`` and ``step(ops, state, u_new) -> (state, v)``

    Returns
    -------
    z_next : list of scalars
    out : list of scalars
        ``[e, e_seen, u, y_seen, v, *controller_state]`` (:data:`OUTPUTS`).
    """
    n2, nc, nh, D, nvb = state_layout(law, ps, disc, delay_frames, hysteresis)
    i = 0
    xp = [z[0], z[1]]
    i = 2
    xc = [z[i + j] for j in range(nc)]
    i += nc
    xh = [z[i + j] for j in range(nh)]
    i += nh
    ybuf = [z[i + j] for j in range(D)]
    i += D
    vbuf = [z[i + j] for j in range(nvb)]
    r, w, noise = dk[0], dk[1], dk[2]
    M = disc.substeps
    d = [dk[3 + j] for j in range(M)]

    y_true = xp[0] + w if topology == "ccd" else xp[0]
    y_meas = y_true + noise
    if D > 0:
        y_seen = ybuf[0]
        ybuf_next = ybuf[1:] + [y_meas]
    else:
        y_seen = y_meas
        ybuf_next = []
    if arch == "serial":
        xc_next, u = law.step(ops, ps, g, xc, r + c, y_seen, 0.0)
    elif arch == "parallel":
        xc_next, u = law.step(ops, ps, g, xc, r, y_seen, c)
    else:
        xc_next, u = law.step(ops, ps, g, xc, r, y_seen, 0.0)
    if hysteresis is not None:
        xh_next, v = hysteresis.step(ops, xh, u)
        xh_next = list(xh_next)
    else:
        xh_next, v = [], u
    # plant input after the plant's own delay: v_{k-m} and v_{k-m-1}
    if nvb:
        hist = [v] + vbuf  # hist[i] = v_{k-i}
        v0, v1 = hist[disc.m], hist[disc.m + 1]
        vbuf_next = hist[:nvb]
    else:
        v0, v1 = v, 0.0
        vbuf_next = []
    Ad, G0, G1, Phi = disc.Ad, disc.G0, disc.G1, disc.Phi
    xp_next = []
    for row in range(2):
        acc = float(Ad[row, 0]) * xp[0] + float(Ad[row, 1]) * xp[1] + float(G0[row]) * v0
        if nvb and G1[row] != 0.0:
            acc = acc + float(G1[row]) * v1
        for j in range(M):
            if Phi[row, j] != 0.0:
                acc = acc + float(Phi[row, j]) * d[j]
        xp_next.append(acc)
    z_next = xp_next + list(xc_next) + xh_next + ybuf_next + vbuf_next
    out = [r - y_true, r - y_seen, u, y_seen, v] + list(xc_next)
    return z_next, out


# --------------------------------------------------------------------------------------------
# numpy oracle
# --------------------------------------------------------------------------------------------
@dataclass
class RawRun:
    """Outputs of one scenario run: ``out`` has shape ``(len(OUTPUTS) + nc, n)``; ``c_trials``
    the ILC correction used in each trial (list of arrays), ``diverged`` a flag."""

    out: np.ndarray
    diverged: bool
    c_trials: list = field(default_factory=list)


def _trial_plan(n, N):
    """Start indices and lengths of the ILC trials of an ``n``-sample run."""
    starts = list(range(0, n, N))
    return [(s, min(N, n - s)) for s in starts]


def run_numpy(plant, ps, sd: ScenarioData, hysteresis=None) -> RawRun:
    """The oracle: a plain Python loop over :func:`step` with numpy floats.

    Stops at the first sample whose |e| is non-finite or beyond ``DIVERGENCE_FACTOR·scale``;
    the remaining outputs are NaN and ``diverged`` is set."""
    law = ps.law
    g = law.derive(base.NUMPY, ps, dict(ps.gains))
    sc = sd.scenario
    D = sc.delay_frames
    ilc = ilc_config(ps)
    arch = ilc.arch if ilc else None
    z = list(init_state(law, ps, sd.disc, D, hysteresis))
    nc = law.state_size(ps)
    n = sd.n
    out = np.full((len(OUTPUTS) + nc, n), np.nan)
    limit = DIVERGENCE_FACTOR * sd.scale
    N = sc.trial_len if ilc else 0
    if ilc and N <= 0:
        raise ValueError(f"scenario {sc.name!r} has no ILC trial length (not periodic in samples)")
    c = np.zeros(N) if ilc else None
    c1 = c.copy() if ilc else None
    update = ilc_update if ilc else None
    if ilc:
        g = _ilc_gains(base.NUMPY, ps, g)
    c_trials = []
    plan = _trial_plan(n, N) if ilc else [(0, n)]
    diverged = False
    with np.errstate(all="ignore"):
        for j, (s0, L) in enumerate(plan, start=1):
            if ilc:
                c_trials.append(c.copy())
            for t in range(L):
                k = s0 + t
                ck = float(c[(t + 1) % N]) if ilc else 0.0
                z, o = step(base.NUMPY, law, ps, g, sd.disc, sc.topology, D, z, sd.data[:, k], ck,
                            arch, hysteresis)
                z = [float(v) for v in z]
                out[:, k] = [float(v) for v in o]
                if not (abs(out[0, k]) <= limit):
                    diverged = True
                    break
            if diverged:
                break
            if ilc and L == N:
                e_seen = out[1, s0:s0 + N]
                c = np.asarray(update(base.NUMPY, ps, g, c, c1, e_seen.copy(), j), dtype=float)
    return RawRun(out, diverged, c_trials)


# --------------------------------------------------------------------------------------------
# CasADi fast path
# --------------------------------------------------------------------------------------------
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
        Everything else (the other gains, plant, scenario data, noise) is a numeric constant.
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

    Examples
    --------
    A cost is one line on top::

        cl = build_closed_loop(plant, ps, paper_table1(), free=("g", "g2"))
        p = ca.MX.sym("p", 2)
        ms = cl.mean_squares(p)               # list of MX, one per scenario
        cost = sum(ms)                        # sum of window mean squares (µrad²)
        # numeric: cl.evaluate(np.array([0.34, 0.05])) -> dict of numpy arrays
    """

    def __init__(self, function, free, p0, scenarios, masks, scales, trial_len, n_out):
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

    def __call__(self, p):
        """``(e_list, u_list)`` for a symbolic or numeric gain vector ``p``."""
        res = self.function(p)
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


def _jit_opts(flags=("-O2",)) -> dict:
    # CasADi's own clean-up would run after our rmtree at exit and warn; the directory is ours.
    return {"jit": True, "compiler": "shell", "jit_cleanup": False,
            "jit_options": {"compiler": "gcc", "flags": list(flags), "verbose": False,
                            "cleanup": False, "directory": _jit_dir() + "/"}}


def _step_function(law, ps, plant_g, disc, topology, D, arch, hysteresis, ops, free, nz, ndata,
                   name="loop_step", eps_input=False):
    """SX Function ``(z, dk, c, p) -> (z_next, out)`` of one period."""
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
    zn, out = step(ops, law, ps, g, disc, topology, D, zl, dl, c, arch, hysteresis)
    return ca.Function(name, [z, dk, c, p], [ca.vertcat(*zn), ca.vertcat(*out)],
                       ["z", "dk", "c", "p"], ["z_next", "out"])


#: compiled horizon/trial functions by (step function, length, options): a JIT compile is
#: the dominant cost of building a problem, and structurally identical loops recur (the ILC
#: learning choices differ only in the trial update, not in the step; smoothing stages)
_MAPACCUM_CACHE: dict = {}


def _mapaccum(F, name, n, opts):
    """``F.mapaccum(name, n, [0], [0], opts)``, cached when compiled (``opts`` non-empty).

    The key is the serialised step function (its whole expression graph, constants included),
    so a hit is the very same computation; the cache holds at most 32 functions."""
    if not opts:
        return F.mapaccum(name, n, [0], [0], opts)
    import hashlib

    key = (hashlib.sha256(F.serialize().encode()).hexdigest(), name, int(n), repr(sorted(opts["jit_options"].items())))
    fn = _MAPACCUM_CACHE.get(key)
    if fn is None:
        if len(_MAPACCUM_CACHE) >= 32:
            _MAPACCUM_CACHE.pop(next(iter(_MAPACCUM_CACHE)))
        fn = _MAPACCUM_CACHE[key] = F.mapaccum(name, n, [0], [0], opts)
    return fn


def build_closed_loop(plant, ps, scenarios, hysteresis=None, free=(), ops=None, eps=None,
                      jit=False, seed=0, outputs="eu"):
    """The closed loop over ``scenarios`` as one CasADi function of the free gains.

    Parameters
    ----------
    plant : PlantModel
    ps : ParamSet
        Controller kind, options and the values of all gains (the non-free ones are constants).
    scenarios : sequence of Scenario, or a set name / file (see :func:`~.scenarios.get_scenarios`)
    hysteresis : optional hysteresis model (protocol in the module docstring of ``loop``)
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
    outputs : {'eu', 'all'}
        ``'all'`` additionally returns, per scenario, the whole output matrix
        (:data:`OUTPUTS` rows then the controller state) as extra outputs after the ``u_i``.

    Returns
    -------
    ClosedLoop

    Notes
    -----
    Structure: one SX step Function per group of structurally identical scenarios; rolled over
    the horizon (or over one ILC trial) with ``mapaccum``; a group of scenarios without ILC is
    evaluated with ``map`` over the scenarios; ILC trials are unrolled in an MX graph with the
    kind's ``ilc_update`` between trials as a vector operation. The scenario data are embedded
    as ``DM`` constants once, so a call converts nothing.
    """
    import casadi as ca
    from .scenarios import get_scenarios

    scs = get_scenarios(scenarios)
    law = ps.law
    eps_input = isinstance(eps, str)
    if eps_input and eps != "input":
        raise ValueError(f"eps must be a number, None or 'input', not {eps!r}")
    if ops is None:
        ops = base.casadi_ops(eps=None if eps_input else eps)
    free = tuple(free)
    base_g = dict(getattr(law, "defaults", {}))
    base_g.update(ps.gains)
    p0 = np.array([base_g.get(nm, 0.0) for nm in free], dtype=float)
    const_g = {k: v for k, v in base_g.items() if k not in free}
    ilc = ilc_config(ps)
    arch = ilc.arch if ilc else None
    sds = [scenario_data(plant, sc, seed) for sc in scs]
    nc = law.state_size(ps)
    n_out = len(OUTPUTS) + nc
    p = ca.MX.sym("p", len(free) + (1 if eps_input else 0))
    # group scenarios by structure
    groups = {}
    for i, (sc, sd) in enumerate(zip(scs, sds)):
        N = sc.trial_len if ilc else 0
        if ilc and N <= 0:
            raise ValueError(f"scenario {sc.name!r} has no ILC trial length (not periodic in samples)")
        key = (sc.ts_s, sc.delay_frames, sc.topology, sd.disc.substeps, sd.n, N,
               sd.disc.Ad.tobytes(), sd.disc.G0.tobytes(), sd.disc.G1.tobytes(), sd.disc.Phi.tobytes())
        groups.setdefault(key, []).append(i)
    results = [None] * len(scs)
    update = ilc_update if ilc else None
    mx_ops = base.casadi_ops(eps=p[len(free)] if eps_input else eps)
    for key, idx in groups.items():
        sd0 = sds[idx[0]]
        sc0 = sd0.scenario
        D = sc0.delay_frames
        z0 = init_state(law, ps, sd0.disc, D, hysteresis)
        nz, ndata = len(z0), sd0.data.shape[0]
        F = _step_function(law, ps, const_g, sd0.disc, sc0.topology, D, arch, hysteresis, ops,
                           free, nz, ndata, eps_input=eps_input)
        opts = _jit_opts() if jit else {}
        if not ilc:
            H = _mapaccum(F, "horizon", sd0.n, opts)  # z accumulated; dk, c, p mapped
            S = len(idx)
            Hm = H.map(S) if S > 1 else H
            Z0 = ca.DM(np.tile(z0[:, None], (1, S)))
            Dall = ca.DM(np.hstack([sds[i].data for i in idx]))
            _, OUT = Hm(Z0, Dall, 0, p)
            for s, i in enumerate(idx):
                results[i] = OUT[:, s * sd0.n:(s + 1) * sd0.n]
        else:
            N = key[5]
            T = _mapaccum(F, "trial", N, opts)
            g_num = law.derive(mx_ops, ps, {**const_g, **{nm: p[j] for j, nm in enumerate(free)}})
            g_num = _ilc_gains(mx_ops, ps, g_num)
            for i in idx:
                sd = sds[i]
                z = ca.DM(z0)
                c = ca.MX(N, 1)
                c1 = ca.MX(N, 1)
                cols = []
                for j, (s0, L) in enumerate(_trial_plan(sd.n, N), start=1):
                    cseq = mx_ops.circshift(c, 1).T
                    dtr = sd.data[:, s0:s0 + L]
                    if L < N:  # a last partial trial: pad, run, keep the first L samples
                        dtr = np.hstack([dtr, np.zeros((ndata, N - L))])
                    Zs, OUT = T(z, ca.DM(dtr), cseq, p)
                    z = Zs[:, -1]
                    cols.append(OUT[:, :L])
                    if L == N:
                        e_seen = OUT[1, :]
                        c = update(mx_ops, ps, g_num, c, c1, e_seen.T, j)
                results[i] = ca.horzcat(*cols)
    e_out = [results[i][0, :] for i in range(len(scs))]
    u_out = [results[i][2, :] for i in range(len(scs))]
    outs = e_out + u_out
    names = [f"e_{i}" for i in range(len(scs))] + [f"u_{i}" for i in range(len(scs))]
    if outputs == "all":
        outs += [results[i] for i in range(len(scs))]
        names += [f"out_{i}" for i in range(len(scs))]
    fun = ca.Function("closed_loop", [p], outs, ["p"], names)
    return ClosedLoop(fun, free, p0, scs, [sd.mask for sd in sds], [sd.scale for sd in sds],
                      [sc.trial_len if ilc else 0 for sc in scs], n_out)
