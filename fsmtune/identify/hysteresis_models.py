"""Rate-independent hysteresis models: Bouc–Wen and Prandtl–Ishlinskii (docs/model.md#hysteresis).

Both models map an input signal ``u`` (input units, e.g. V) to ``v`` (the units of their
parameters). They are used twice:

* **fitted** to a log, where ``v`` is in output units and the log's output is
  ``y = offset + v(u)`` (the offset is kept outside the model);
* **in front of the linear plant** in the closed-loop simulator, normalised to unit mean slope
  (``v ≈ u`` on average, ``v`` in *input* units), because the plant's gain ``k``, identified from
  the FRF, already carries the actuator gain: the model adds only the loop's shape. See
  :meth:`BoucWen.normalized` / :meth:`PrandtlIshlinskii.normalized`.

Simulator protocol (shared with ``fsmtune.tune``): ``init_state() -> numpy.ndarray`` and
``step(ops, state, u_new) -> (state_list, v)``. ``state[0]`` is the previous input; at the sample
instant the input jumps from it to ``u_new`` and the model is integrated over that jump (Bouc–Wen:
``substeps`` RK4 steps with ``u`` as the independent variable — exact for a rate-independent
model up to the RK4 error; Prandtl–Ishlinskii: the play operators are exact in one step). ``v``
is the model output after the jump. ``ops`` is the math namespace of
:mod:`fsmtune.controllers.base`; only ``fabs``, ``sgn``, ``fmin``, ``fmax``, ``if_else`` and
arithmetic are used, so the step can be put in a CasADi graph.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .. import validate as _v
from ..errors import InputError

__all__ = ["BoucWen", "PrandtlIshlinskii", "play", "bw_z_batch", "bw_rk4", "model_from_dict",
           "mean_slope", "MAX_RK4_STEPS"]

#: most RK4 steps one :func:`bw_z_batch` call may take over its input path (a fit or a
#: simulated log takes a few thousand; 1e8 is minutes)
MAX_RK4_STEPS = 1e8


# ---------------------------------------------------------------------------------------------
# Bouc–Wen
# ---------------------------------------------------------------------------------------------

class _FloatOps:
    """``sgn``/``fabs`` on plain Python floats (the per-sample fit loop: no array overhead)."""

    @staticmethod
    def sgn(x):
        return 1.0 if x > 0 else -1.0 if x < 0 else 0.0

    fabs = staticmethod(abs)


def bw_rk4(ops, z, du, alpha, sB, G, n, steps: int):
    """The one Bouc–Wen integrator: ``steps`` RK4 steps of ``dz/du = alpha − sB·sgn(z)·|z|^n −
    G·|z|^n`` over the input increment ``du`` (docs/model.md#bouc-wen).

    Parameters
    ----------
    ops : ops namespace
        ``sgn`` and ``fabs`` for the type of ``z`` (floats, numpy arrays or CasADi symbols).
    z : float, array or symbol
        The internal variable before the increment.
    du : float, array or symbol
        Input increment (input units).
    alpha : float or array
        Hysteresis fraction of the (normalised) model (dimensionless, in ``[0.01, 0.99]``).
    G : float or array
        ``gamma``-term of the normalised model, ``gamma·|d_p|^(n−1)`` ((input unit)^(1−n)).
    n : float or array
        Sharpness exponent of the loop (dimensionless, fitted in ``[1, 4]``): the power of
        ``|z|`` in both terms.
    sB : float, array or symbol
        ``sgn(du)`` times the ``beta``-term.
    steps : int
        Number of RK4 steps the increment is split into.

    Returns
    -------
    The internal variable after the increment (same type as ``z``).
    """
    h = du / steps
    linear = np.ndim(n) == 0 and float(n) == 1.0

    def f(z):
        if linear:
            # n = 1, where fitted loops often end: sgn(z)·|z| = z (also for the smooth
            # surrogates), and a graph without the power and the sign is ~20 % cheaper
            return alpha - sB * z - G * ops.fabs(z)
        a = ops.fabs(z) ** n
        return alpha - sB * ops.sgn(z) * a - G * a

    for _ in range(int(steps)):
        k1 = f(z)
        k2 = f(z + 0.5 * h * k1)
        k3 = f(z + 0.5 * h * k2)
        k4 = f(z + h * k3)
        z = z + h / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    return z


def bw_z_batch(u, alpha, B, G, n, substeps: int = 1, z0=None, max_step: float | None = None):
    """Bouc–Wen internal variable ``z`` (input units) for a batch of parameter sets.

    Normalised form ``h = d_p·z`` (docs/model.md#bouc-wen): over an input increment ``du``
    (sign ``s``) ``dz/du = alpha − s·B·z·|z|^(n−1) − G·|z|^n`` with ``B = beta·|d_p|^(n−1)``,
    ``G = gamma·|d_p|^(n−1)``; integrated by RK4 with ``substeps`` steps per sample increment.

    Parameters
    ----------
    u : array (N,)
        Input samples; ``z`` starts at ``z0`` (default 0) at ``u[0]``.
    alpha : array (M,) or float
        Hysteresis fraction of each parameter set.
    B : array (M,) or float
        ``beta·|d_p|^(n−1)`` (input units to the power ``−n``).
    G : array (M,) or float
        ``gamma·|d_p|^(n−1)`` (same units as ``B``).
    n : array (M,) or float
        Sharpness exponent; ``alpha``, ``B``, ``G`` and ``n`` are broadcast together.
    substeps : int
        Least number of RK4 steps per sample increment.
    z0 : float or array (M,), optional
        Initial ``z`` (default 0).
    max_step : float, optional
        Largest RK4 step in input units; a larger increment is split into more steps (keeps
        the integration stable and accurate when the internal variable saturates quickly).
        A path that would need more than :data:`MAX_RK4_STEPS` steps in all is a
        :class:`~fsmtune.validate.LimitError`.

    Returns
    -------
    numpy.ndarray (N, M)
    """
    u = np.asarray(u, dtype=float)
    alpha, B, G, n = np.broadcast_arrays(*(np.atleast_1d(np.asarray(a, dtype=float))
                                           for a in (alpha, B, G, n)))
    m = alpha.shape[0]
    z = np.zeros(m) if z0 is None else np.array(np.broadcast_to(z0, (m,)), dtype=float)
    out = np.empty((u.size, m))
    out[0] = z
    dus = np.diff(u)
    nsub = np.full(dus.size, int(substeps))
    if max_step:
        need = np.ceil(np.abs(dus) / max_step)
        # an input jump far beyond the model's range (a glitch sample) would ask for more steps
        # than an int holds or a run can take
        if not need.sum() <= MAX_RK4_STEPS:
            with _v.value_errors():
                raise InputError(None, f"the input path needs {need.sum():.3g} RK4 steps of at "
                                       f"most {max_step:.3g} input units, more than "
                                       f"{MAX_RK4_STEPS:.0e}: an input far outside the model's "
                                       "range?")
        nsub = np.maximum(nsub, need.astype(int))
    if m <= 16:  # few parameter sets: plain floats are much faster than small numpy arrays
        dl, nl = dus.tolist(), nsub.tolist()
        for j in range(m):
            out[:, j] = _bw_z_scalar(dl, nl, float(alpha[j]), float(B[j]), float(G[j]),
                                     float(n[j]), float(z[j]))
        return out
    from ..controllers.base import NUMPY

    for k, (du, ns) in enumerate(zip(dus, nsub), start=1):
        if du != 0.0:
            z = bw_rk4(NUMPY, z, du, alpha, B if du > 0 else -B, G, n, ns)
        out[k] = z
    return out


def _bw_z_scalar(dus, nsub, alpha, B, G, n, z):
    """:func:`bw_z_batch` for one parameter set, in plain Python floats."""
    out = [z]
    for du, ns in zip(dus, nsub):
        if du != 0.0:
            z = bw_rk4(_FloatOps, z, du, alpha, B if du > 0 else -B, G, n, ns)
        out.append(z)
    return out


@dataclass(frozen=True)
class BoucWen:
    """Rate-independent Bouc–Wen model (docs/model.md#bouc-wen): ``v = d_p·u − h``,
    ``dh = alpha·d_p·du − beta·|du|·h·|h|^(n−1) − gamma·du·|h|^n``.

    Parameters
    ----------
    d_p : float
        Linear gain (units of ``v`` per input unit).
    alpha : float
        Hysteresis fraction, in (0, 1): the slope just after a reversal is ``d_p·(1 − alpha)``.
    beta, gamma : float
        Shape parameters (units of ``v`` to the power ``1 − n``, per input unit); admissible:
        ``beta > 0``, ``|gamma| <= beta``.
    n : float
        Sharpness exponent, ``n >= 1``.
    substeps : int
        RK4 steps per input jump in :meth:`step` and :meth:`simulate`.

    Every parameter is checked when the model is made (docs/limits.md): finite numbers,
    ``d_p != 0``, ``0 <= alpha <= 1``, ``beta > 0``, ``|gamma| <= beta``, ``n`` within
    ``LIMITS["bouc_wen_n"]`` and ``substeps`` an integer within ``LIMITS["substeps"]``; another
    value is a :class:`~fsmtune.validate.LimitError` (an ``InputError`` and a ``ValueError``).
    """

    d_p: float
    alpha: float
    beta: float
    gamma: float
    n: float
    substeps: int = 2

    kind = "bouc-wen"

    def __post_init__(self):
        with _v.value_errors():
            for k, v in _bw_checked(self.d_p, self.alpha, self.beta, self.gamma, self.n,
                                    self.substeps).items():
                object.__setattr__(self, k, v)

    # -- conversions to the normalised z-form used for simulation ----------------------------
    def _zform(self):
        s = abs(self.d_p) ** (self.n - 1.0)
        return self.alpha, self.beta * s, self.gamma * s, self.n

    @property
    def z_sat(self) -> float:
        """Saturation level of ``z = h/d_p`` (input units): ``(alpha/(B+G))^(1/n)``."""
        a, B, G, n = self._zform()
        return (a / (B + G)) ** (1.0 / n) if B + G > 0 else math.inf

    @property
    def max_step(self) -> float:
        """Largest input step of an accurate RK4 sub-step: ``0.25·z_sat/n`` (input units)."""
        return 0.25 * self.z_sat / max(self.n, 1.0)

    def simulate(self, u, h0: float = 0.0) -> np.ndarray:
        """``v`` for the input samples ``u`` (array), starting with ``h = h0`` at ``u[0]``.

        Each sample increment is integrated with ``max(substeps, |du|/max_step)`` RK4 steps.
        """
        a, B, G, n = self._zform()
        z = bw_z_batch(u, a, B, G, n, self.substeps, z0=h0 / self.d_p,
                       max_step=self.max_step)[:, 0]
        return self.d_p * (np.asarray(u, dtype=float) - z)

    def scaled(self, c: float) -> "BoucWen":
        """The model whose output is ``c·v`` (``h → c·h``, so ``beta, gamma → ·|c|^(1−n)``)."""
        s = abs(c) ** (1.0 - self.n)
        return BoucWen(self.d_p * c, self.alpha, self.beta * s, self.gamma * s, self.n,
                       self.substeps)

    def normalized(self, gain: float) -> "BoucWen":
        """Simulator form: output divided by ``gain`` (the fitted model's mean slope)."""
        return self.scaled(1.0 / gain)

    # -- simulator protocol -------------------------------------------------------------------
    def init_state(self) -> np.ndarray:
        """``[u_prev, h]`` at rest: previous input 0, ``h = 0`` (so ``v = 0``)."""
        return np.zeros(2)

    def step(self, ops, state, u_new):
        """Jump the input from ``state[0]`` to ``u_new``; integrate ``h`` over the jump.

        Returns ``([u_new, h_new], v)`` with ``v = d_p·u_new − h_new``.
        """
        u_prev, h = state[0], state[1]
        du = u_new - u_prev
        # dh/du over a jump of sign s: the integrator of the fit, in h = d_p·z
        h = bw_rk4(ops, h, du, self.alpha * self.d_p, ops.sgn(du) * self.beta, self.gamma, self.n,
                   self.substeps)
        return [u_new, h], self.d_p * u_new - h

    def to_dict(self) -> dict:
        return {"d_p": self.d_p, "alpha": self.alpha, "beta": self.beta, "gamma": self.gamma,
                "n": self.n}

    @classmethod
    def from_dict(cls, d, path=None, key="bouc_wen") -> "BoucWen":
        """The model of the dict ``d`` (the :meth:`to_dict` keys, ``substeps`` optional,
        default 2), each value checked as in the constructor; a missing or bad one is an
        ``InputError`` naming ``path`` and ``key.<name>``."""
        d = _v.mapping(d, path=path, key=key)
        vals = {}
        for name in ("d_p", "alpha", "beta", "gamma", "n"):
            if name not in d:
                raise InputError(path, f"{key}.{name}: missing")
            vals[name] = d[name]
        vals["substeps"] = d.get("substeps", 2)
        return cls(**_bw_checked(**vals, path=path, key=key))


def _bw_checked(d_p, alpha, beta, gamma, n, substeps, path=None, key=None) -> dict:
    """Bouc–Wen parameters checked against their limits (:class:`BoucWen`), as floats and an
    int."""
    pre = f"{key}." if key else ""
    big = _v.LIMITS["hysteresis_param"][1]
    d_p = _v.number(d_p, path=path, key=f"{pre}d_p", lo=-big, hi=big)
    if d_p == 0:
        raise InputError(path, f"{pre}d_p: must not be 0 (allowed: [{-big:g}, {big:g}], not 0)")
    alpha = _v.number(alpha, path=path, key=f"{pre}alpha", lo=0.0, hi=1.0)
    beta = _v.number(beta, path=path, key=f"{pre}beta", lo=0.0, lo_open=True)
    gamma = _v.number(gamma, path=path, key=f"{pre}gamma", lo=-beta * (1 + 1e-12),
                      hi=beta * (1 + 1e-12))
    n = _v.number(n, path=path, key=f"{pre}n", lo=_v.LIMITS["bouc_wen_n"][0],
                  hi=_v.LIMITS["bouc_wen_n"][1])
    substeps = _v.integer(substeps, path=path, key=f"{pre}substeps",
                          lo=_v.LIMITS["substeps"][0], hi=_v.LIMITS["substeps"][1])
    return {"d_p": d_p, "alpha": alpha, "beta": beta, "gamma": gamma, "n": n,
            "substeps": substeps}


# ---------------------------------------------------------------------------------------------
# Prandtl–Ishlinskii
# ---------------------------------------------------------------------------------------------

def play(u, r, p0=None) -> np.ndarray:
    """Play (backlash) operators ``F_r``: ``p[k] = max(u[k] − r, min(u[k] + r, p[k−1]))``.

    Parameters
    ----------
    u : array (N,)
        Input.
    r : array (M,)
        Thresholds, ``>= 0`` (input units).
    p0 : array (M,) or None
        State before ``u[0]``; default ``u[0]`` for every operator (relaxed at the first input).

    Returns
    -------
    numpy.ndarray (N, M)
    """
    u = np.asarray(u, dtype=float)
    r = np.asarray(r, dtype=float)
    p = np.full(r.shape, u[0]) if p0 is None else np.array(p0, dtype=float)
    out = np.empty((u.size, r.size))
    for k, uk in enumerate(u):
        p = np.maximum(uk - r, np.minimum(uk + r, p))
        out[k] = p
    return out


@dataclass(frozen=True)
class PrandtlIshlinskii:
    """Prandtl–Ishlinskii model ``v = Σ w_i·F_{r_i}[u]`` (docs/model.md#prandtl-ishlinskii).

    Parameters
    ----------
    thresholds : tuple of float
        ``0 = r_0 < r_1 < …`` (input units). ``r_0 = 0`` is the linear part.
    weights : tuple of float
        ``w_i`` (units of ``v`` per input unit); ``w_0 > 0`` and ``w_0 + … + w_j > 0`` for every
        ``j`` make the model invertible (non-negative weights from the fit guarantee it).

    Both must be finite numbers, at most ``LIMITS["operators"]`` of them (docs/limits.md);
    another value is a :class:`~fsmtune.validate.LimitError` (an ``InputError`` and a
    ``ValueError``).
    """

    thresholds: tuple
    weights: tuple

    kind = "pi"

    def __post_init__(self):
        with _v.value_errors():
            r, w = _pi_checked(self.thresholds, self.weights)
        if len(r) != len(w) or not r:
            raise ValueError("thresholds and weights must be non-empty and of equal length")
        if any(b <= a for a, b in zip(r, r[1:])) or r[0] < 0:
            raise ValueError("thresholds must be non-negative and strictly increasing")
        object.__setattr__(self, "thresholds", r)
        object.__setattr__(self, "weights", w)

    @property
    def r(self) -> np.ndarray:
        return np.asarray(self.thresholds)

    @property
    def w(self) -> np.ndarray:
        return np.asarray(self.weights)

    def simulate(self, u, p0=None) -> np.ndarray:
        """``v`` for the input samples ``u``; play states ``p0`` before ``u[0]`` (default
        relaxed at ``u[0]``)."""
        return play(u, self.r, p0) @ self.w

    def inverse(self) -> "PrandtlIshlinskii":
        """The exact inverse, another PI model (Krejčí–Kuhnen):
        ``r'_j = Σ_{i≤j} w_i·(r_j − r_i)``, ``w'_0 = 1/w_0``,
        ``w'_j = −w_j / ((w_0+…+w_j)(w_0+…+w_{j−1}))``.

        Requires ``r_0 = 0`` and all partial sums ``w_0+…+w_j > 0`` (or all ``< 0``: a negative
        gain, handled through ``−M``). Composition is exact when
        the inverse starts in the state :meth:`inverse_state` of this model's state.
        """
        r, w = self.r, self.w
        if r[0] != 0.0:
            raise ValueError("the inverse needs r_0 = 0 (a linear part)")
        if w[0] < 0:
            # negative gain: M = −N with N positive; play operators are odd, so
            # M⁻¹(v) = N⁻¹(−v) = −N⁻¹(v): same thresholds, weights negated (same state map)
            n_inv = self.scaled(-1.0).inverse()
            return PrandtlIshlinskii(n_inv.thresholds, tuple(-x for x in n_inv.weights))
        cw = np.cumsum(w)
        if np.any(cw <= 0):
            raise ValueError("PI model not invertible: a partial weight sum is <= 0")
        r_inv = np.array([np.sum(w[: j + 1] * (r[j] - r[: j + 1])) for j in range(r.size)])
        w_inv = np.empty_like(w)
        w_inv[0] = 1.0 / w[0]
        w_inv[1:] = -w[1:] / (cw[1:] * cw[:-1])
        return PrandtlIshlinskii(tuple(r_inv), tuple(w_inv))

    def inverse_state(self, p) -> np.ndarray:
        """Inverse model's play states matching this model's states ``p``:
        ``p'_j = (w_0+…+w_j)·p_j + Σ_{i>j} w_i·p_i``."""
        p = np.asarray(p, dtype=float)
        w = self.w
        cw = np.cumsum(w)
        tail = np.r_[np.cumsum((w * p)[::-1])[::-1][1:], 0.0]
        return cw * p + tail

    def scaled(self, c: float) -> "PrandtlIshlinskii":
        """The model whose output is ``c·v``."""
        return PrandtlIshlinskii(self.thresholds, tuple(c * x for x in self.weights))

    def normalized(self, gain: float) -> "PrandtlIshlinskii":
        """Simulator form: output divided by ``gain`` (the fitted model's mean slope)."""
        return self.scaled(1.0 / gain)

    # -- simulator protocol -------------------------------------------------------------------
    def init_state(self) -> np.ndarray:
        """``[u_prev, p_0, …, p_{M−1}]`` at rest: all zero (so ``v = 0``)."""
        return np.zeros(1 + len(self.thresholds))

    def step(self, ops, state, u_new):
        """Jump the input to ``u_new``; the play operators are exact in one step.

        Returns ``([u_new, p_0', …], v)`` with ``v = Σ w_i·p_i'``.
        """
        new, v = [u_new], 0.0
        for i, (r, w) in enumerate(zip(self.thresholds, self.weights)):
            p = ops.fmax(u_new - r, ops.fmin(u_new + r, state[1 + i]))
            new.append(p)
            v = v + w * p
        return new, v

    def to_dict(self) -> dict:
        return {"thresholds": list(self.thresholds), "weights": list(self.weights)}

    @classmethod
    def from_dict(cls, d, path=None, key="prandtl_ishlinskii") -> "PrandtlIshlinskii":
        """The model of the dict ``d`` (``thresholds``, ``weights``), checked as in the
        constructor; a missing or bad value is an ``InputError`` naming ``path`` and
        ``key.<name>``."""
        d = _v.mapping(d, path=path, key=key)
        for name in ("thresholds", "weights"):
            if name not in d:
                raise InputError(path, f"{key}.{name}: missing")
        r, w = _pi_checked(d["thresholds"], d["weights"], path=path, key=key)
        if len(r) != len(w) or not r:
            raise InputError(path, f"{key}: thresholds and weights must be non-empty and of "
                                      f"equal length (got {len(r)} and {len(w)})")
        if any(b <= a for a, b in zip(r, r[1:])) or r[0] < 0:
            raise InputError(path, f"{key}.thresholds: must be non-negative and strictly "
                                      "increasing")
        return cls(r, w)


def _pi_checked(thresholds, weights, path=None, key=None):
    """Thresholds and weights as tuples of finite floats, at most ``LIMITS["operators"]``."""
    pre = f"{key}." if key else ""
    hi = _v.LIMITS["operators"][1]
    big = _v.LIMITS["hysteresis_param"][1]
    out = []
    for name, x in (("thresholds", thresholds), ("weights", weights)):
        if isinstance(x, np.ndarray):
            x = x.tolist()
        x = _v.sequence(x, path=path, key=f"{pre}{name}", max_len=hi)
        out.append(tuple(_v.number(e, path=path, key=f"{pre}{name}[{i}]", lo=-big, hi=big)
                         for i, e in enumerate(x)))
    return out[0], out[1]


def model_from_dict(kind: str, d):
    """The model of ``kind`` read from its dict ``d`` (the ``to_dict()`` form):
    :class:`BoucWen` for ``"bouc-wen"``, :class:`PrandtlIshlinskii` for ``"pi"``; another kind
    is a ``ValueError``."""
    if kind == "bouc-wen":
        return BoucWen.from_dict(d)
    if kind == "pi":
        return PrandtlIshlinskii.from_dict(d)
    raise ValueError(f"unknown hysteresis model {kind!r}; valid: 'bouc-wen', 'pi'")


def mean_slope(u, v) -> float:
    """Least-squares slope of ``v`` against ``u`` (with intercept): the model's mean gain
    (units of ``v`` per unit of ``u``)."""
    u = np.asarray(u, dtype=float) - np.mean(u)
    v = np.asarray(v, dtype=float) - np.mean(v)
    # numpy's own sums, not BLAS dots: a threaded dot sums in an order that depends on the
    # number of BLAS threads, and the simulator's model is divided by this slope, so the last
    # bit would move every tune with the hysteresis in the loop (OMP_NUM_THREADS=1 changed the
    # demo's tuned gains)
    return float(np.sum(u * v) / np.sum(u * u))
