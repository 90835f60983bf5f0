"""What every controller kind is built on: a small math namespace and the parameter set.

A controller *law* is written once as pure functions of an ``ops`` namespace, so the same code
runs on floats/numpy (the simulator and the oracle for the C code) and on CasADi symbols (the
tuner's graph, and the linearisation used for sensitivity analysis):

``law.step(ops, ps, g, x, r, y, u_ff) -> (x_next, u)``
    one controller call per sample. ``ps`` is the :class:`ParamSet` (static: options, ``ts_s``,
    ``u_max``, ``delay_frames``); ``g`` the gains mapping returned by ``law.derive`` (numbers or
    CasADi symbols); ``x`` the flat state vector; ``r`` the reference seen by the feedback law
    (serial ILC adds its correction here, in the caller); ``y`` the (delayed, noisy) measurement;
    ``u_ff`` a feed-forward added before saturation (parallel ILC). Returns the next state as a
    list of scalars and the *saturated* command ``u`` — the one applied to the plant, and the one
    observers are fed.
``law.derive(ops, ps, gains) -> dict``
    the gains plus the constants computed from them (observer gains, discretised matrices, ...).
    With ``NUMPY`` this is what the firmware header stores, so the C does no design work.
``law.init_state(ps) -> numpy.ndarray`` and ``law.state_size(ps) -> int``.
``law.state_names(ps) -> list[str]``, ``law.default_options`` (the kind's option defaults) and
``law.caveats(ps, gains) -> list[str]``
    the state layout by name; warnings computed from the numbers (e.g. an observer that is
    unstable on its own, docs/controllers.md#eso-caveat), empty when none — see :func:`caveats`.

Kinds (``KINDS``): ``adrc``, ``improved-adrc``, ``improved-adrc-ilc`` (:mod:`.adrc`, composed
from :mod:`.td`, :mod:`.eso`, :mod:`.nlsef`, :mod:`.smc`), ``pid`` (:mod:`.pid`) and
``integrator`` (:mod:`.integrator`); ILC (:mod:`.ilc`) is applied by the caller between trials.
:func:`linearize_law` gives the linear part of any kind as a state space.

Ops variants: :data:`NUMPY` (exact), :func:`casadi_ops` (exact, or smooth surrogates with
``eps`` for optimisation, or ``linear_part=True`` which drops the switching and fractional
terms so that a Jacobian at the origin is the linear part of the loop,
docs/controllers.md#linear-part-of-a-law).
"""
from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Mapping

import numpy as np

__all__ = ["NumpyOps", "NUMPY", "casadi_ops", "ParamSet", "KINDS", "get_law", "caveats",
           "linear_part_function", "linear_part_matrices", "linearize_law"]


class NumpyOps:
    """Exact math on floats and numpy arrays. ``sgn(0) = 0``
    (docs/model.md#units-and-conventions)."""

    name = "numpy"
    eps = None
    linear_part = False

    @staticmethod
    def sgn(x):
        return np.sign(x)

    @staticmethod
    def fabs(x):
        return np.abs(x)

    @staticmethod
    def sig(x, a):
        """``|x|^a·sgn(x)`` (eq. 15)."""
        return np.abs(x) ** a * np.sign(x)

    sqrt = staticmethod(np.sqrt)
    exp = staticmethod(np.exp)
    tanh = staticmethod(np.tanh)
    fmin = staticmethod(np.minimum)
    fmax = staticmethod(np.maximum)

    @staticmethod
    def if_else(cond, a, b):
        if np.ndim(cond) == 0:  # scalar condition (the per-sample oracle): no array round trip
            return a if cond else b
        return np.where(cond, a, b)

    @staticmethod
    def sat(x, lim):
        """Saturation ``|x| <= lim``; ``lim = inf`` means none."""
        return np.clip(x, -lim, lim)

    @staticmethod
    def vec(items):
        return np.array([float(v) for v in items], dtype=float)

    @staticmethod
    def circshift(v, k):
        """``w[i] = v[(i + k) mod N]`` for a 1-D array (ILC lead, circular Q-filter)."""
        return np.roll(np.asarray(v, dtype=float), -int(k))

    @staticmethod
    def is_symbolic(x) -> bool:
        return False


NUMPY = NumpyOps()


class _CasadiOps:
    """CasADi math. ``eps`` set: smooth surrogates of ``sgn``, ``|.|`` and ``sig`` for gradients
    (CasADi gives ``sign`` a zero derivative). ``linear_part``: ``sig`` returns 0, so a Jacobian
    at the origin is the linear part of the law."""

    name = "casadi"

    def __init__(self, eps=None, linear_part=False):
        import casadi as ca

        self.ca = ca
        self.eps = eps
        self.linear_part = linear_part

    def sgn(self, x):
        if self.eps is None:
            return self.ca.sign(x)
        return x / self.ca.sqrt(x * x + self.eps ** 2)

    def fabs(self, x):
        if self.eps is None:
            return self.ca.fabs(x)
        return self.ca.sqrt(x * x + self.eps ** 2)

    def sig(self, x, a):
        if self.linear_part:
            return 0.0 * x
        if self.eps is None:
            return self.ca.fabs(x) ** a * self.ca.sign(x)
        return (x * x + self.eps ** 2) ** (a / 2) * self.sgn(x)

    def sqrt(self, x):
        return self.ca.sqrt(x)

    def exp(self, x):
        return self.ca.exp(x)

    def tanh(self, x):
        return self.ca.tanh(x)

    def fmin(self, a, b):
        return self.ca.fmin(a, b)

    def fmax(self, a, b):
        return self.ca.fmax(a, b)

    def if_else(self, cond, a, b):
        return self.ca.if_else(cond, a, b)

    def sat(self, x, lim):
        if lim is None or (isinstance(lim, (int, float)) and math.isinf(lim)):
            return x
        return self.ca.fmin(self.ca.fmax(x, -lim), lim)

    def vec(self, items):
        return self.ca.vertcat(*items)

    def circshift(self, v, k):
        """``w[i] = v[(i + k) mod N]`` for a column vector (ILC lead, circular Q-filter): one
        gather of the entries (an unrolled ILC graph makes tens of thousands of these; two
        slices and a concatenation took 2.5 times as long to build)."""
        n = v.shape[0]
        k = int(k) % n
        if k == 0:
            return v
        return v[_shift_index(n, k)]

    def is_symbolic(self, x) -> bool:
        return isinstance(x, (self.ca.SX, self.ca.MX))


@functools.lru_cache(maxsize=256)
def _shift_index(n: int, k: int) -> list:
    """``[(i + k) mod n for i in range(n)]`` (the gather of :meth:`_CasadiOps.circshift`)."""
    return [(i + k) % n for i in range(n)]


def casadi_ops(eps=None, linear_part=False):
    """A CasADi ops namespace (imports CasADi on first use only).

    Parameters
    ----------
    eps : float, optional
        ``None`` (default): exact ``sgn``, ``|.|`` and ``sig``. A number: the smooth surrogates
        ``x/sqrt(x² + eps²)``, ``sqrt(x² + eps²)`` and ``(x² + eps²)^(a/2)`` times that smooth
        ``sgn``, whose gradients are useful to an optimiser (``eps`` in the units of the
        argument). CasADi's own ``sign`` has a zero derivative.
    linear_part : bool
        ``sig`` returns 0, so that a Jacobian at the origin is the linear part of the law
        (docs/controllers.md#linear-part-of-a-law); the laws also hold the adaptive gain at 0.
    """
    return _CasadiOps(eps=eps, linear_part=linear_part)


def _frozen(d) -> Mapping:
    return MappingProxyType(dict(d))


@dataclass(frozen=True)
class ParamSet:
    """A controller parameter set: the part of ``params.json`` that defines the controller.

    Parameters
    ----------
    controller : str
        The kind: ``adrc``, ``improved-adrc``, ``improved-adrc-ilc``, ``pid``, ``integrator``
        (:data:`fsmtune.controllers.registry.KINDS`).
    ts_s : float
        Controller period in seconds.
    delay_frames : int
        Measurement delay in controller periods that the loop was designed for.
    u_max : float
        Actuator limit, ``|u| <= u_max`` (``inf``: none).
    gains : mapping of str to float
        Named gains (``w0``, ``c``, ``lambda1``, ...; docs/controllers.md). A name the kind does
        not use, or a value outside the gain's admissible range, is a ``ValueError`` that lists
        the valid names (:mod:`fsmtune.controllers.registry`).
    options : mapping of str to str/bool
        Discrete design choices of the kind (``eso_model``, ``eso_disc``, ``ilc_arch``, ...),
        checked against the registry in the same way.
    """

    controller: str
    ts_s: float = 1e-3
    delay_frames: int = 1
    u_max: float = math.inf
    gains: Mapping[str, float] = field(default_factory=dict)
    options: Mapping[str, object] = field(default_factory=dict)

    def __post_init__(self):
        from . import registry

        for why in (registry.check_kind(self.controller),
                    registry.check_options(self.controller, self.options) if self.controller in registry.KINDS else None,
                    registry.check_gains(self.controller, self.gains) if self.controller in registry.KINDS else None):
            if why:
                raise ValueError(why)
        object.__setattr__(self, "gains", _frozen({k: float(v) for k, v in self.gains.items()}))
        object.__setattr__(self, "options", _frozen(self.options))
        if not (self.ts_s > 0 and math.isfinite(self.ts_s)):
            raise ValueError(f"ts_s must be positive, got {self.ts_s}")
        if int(self.delay_frames) != self.delay_frames or self.delay_frames < 0:
            raise ValueError(f"delay_frames must be a non-negative integer, got {self.delay_frames}")
        object.__setattr__(self, "delay_frames", int(self.delay_frames))
        if not self.u_max > 0:
            raise ValueError(f"u_max must be positive, got {self.u_max}")

    def __reduce__(self):
        # picklable (a process pool, Dask): the read-only mappings travel as plain dicts
        return (ParamSet, (self.controller, self.ts_s, self.delay_frames, self.u_max,
                           dict(self.gains), dict(self.options)))

    def with_gains(self, **gains) -> "ParamSet":
        """A copy with ``gains`` (name=value) added or replaced; the new set is validated like
        any other, so an unknown gain name is a ``ValueError`` listing the valid ones."""
        return ParamSet(self.controller, self.ts_s, self.delay_frames, self.u_max,
                        {**self.gains, **gains}, self.options)

    def with_options(self, **options) -> "ParamSet":
        """A copy with ``options`` (name=value) added or replaced; an unknown option name or
        value is a ``ValueError`` listing the valid ones."""
        return ParamSet(self.controller, self.ts_s, self.delay_frames, self.u_max,
                        self.gains, {**self.options, **options})

    def option(self, name, default=None):
        """The option ``name`` as given in :attr:`options`, else ``default`` (the kind's own
        defaults are not filled in here)."""
        return self.options.get(name, default)

    @property
    def law(self):
        return get_law(self.controller)

    def to_dict(self) -> dict:
        return {"controller": self.controller, "ts_s": self.ts_s, "delay_frames": self.delay_frames,
                "u_max": self.u_max if math.isfinite(self.u_max) else None,
                "gains": dict(self.gains), "options": dict(self.options)}

    @classmethod
    def from_dict(cls, d: Mapping) -> "ParamSet":
        u_max = d.get("u_max")
        return cls(controller=str(d["controller"]), ts_s=float(d.get("ts_s", 1e-3)),
                   delay_frames=int(d.get("delay_frames", 1)),
                   u_max=math.inf if u_max is None else float(u_max),
                   gains=dict(d.get("gains", {})), options=dict(d.get("options", {})))


def _kinds():
    from .registry import KINDS as specs

    return {name: spec.law for name, spec in specs.items()}


#: kind name -> "module:object" of its law (from :mod:`.registry`); resolved by :func:`get_law`.
KINDS = _kinds()


def get_law(kind: str):
    """The law object of the controller kind ``kind`` (docs/controllers.md#law-protocol).

    An unknown kind is a ``ValueError`` listing the valid ones.
    """
    import importlib

    try:
        target = KINDS[kind]
    except KeyError:
        raise ValueError(f"unknown controller kind {kind!r}; valid: {', '.join(sorted(KINDS))}") from None
    modname, obj = target.split(":")
    return getattr(importlib.import_module(modname), obj)


def caveats(ps, gains=None) -> list:
    """Warnings about the design of the parameter set ``ps`` (e.g. an observer unstable on its
    own, docs/controllers.md#eso-caveat), as one-line strings; empty when none.

    ``gains`` (name -> number) default to ``ps.gains``; a law without a ``caveats`` method has
    none.
    """
    law = ps.law
    fn = getattr(law, "caveats", None)
    return list(fn(ps, ps.gains if gains is None else gains)) if fn else []


def linear_part_function(ps, free=()):
    """The law's linear part as a CasADi ``Function`` of the free gains: ``lin(p) -> (A, B, C, D)``.

    ``x[k+1] = A·x[k] + B·[r, y, u_ff]``, ``u = C·x[k] + D·[r, y, u_ff]``: the Jacobians of
    ``law.step`` at the initial state and zero inputs, with ``casadi_ops(linear_part=True)`` (the
    switching and fractional terms of the sliding-mode law dropped,
    docs/model.md#the-linear-part) and ``u_max`` treated as inactive, for the parameter
    set ``ps``. ``p`` holds the gains named in ``free`` (in that order);
    every other gain is ``ps``'s value or the law's default. This is the one linearisation of a
    law: the loop analysis, the tuner's linear checks and the ILC norm all use it.
    """
    import casadi as ca

    law = ps.law
    ps_lin = ParamSet(ps.controller, ps.ts_s, ps.delay_frames, math.inf, ps.gains, ps.options)
    ops = casadi_ops(linear_part=True)
    free = tuple(free)
    p = ca.SX.sym("p", len(free))
    gains = {**getattr(law, "defaults", {}), **dict(ps.gains)}
    for i, nm in enumerate(free):
        gains[nm] = p[i]
    g = law.derive(ops, ps_lin, gains)
    n = law.state_size(ps_lin)
    x = ca.SX.sym("x", n)
    w = ca.SX.sym("w", 3)
    xn, u = law.step(ops, ps_lin, g, [x[i] for i in range(n)], w[0], w[1], w[2])
    xn = ca.vertcat(*xn)
    x0 = np.asarray(law.init_state(ps_lin), dtype=float)
    jac = [ca.jacobian(xn, x), ca.jacobian(xn, w), ca.jacobian(u, x), ca.jacobian(u, w)]
    at0 = ca.DM(np.concatenate([x0, np.zeros(3)]))
    jac = [ca.substitute(J, ca.vertcat(x, w), at0) for J in jac]
    return ca.Function("linear_part", [p], jac, ["p"], ["A", "B", "C", "D"])


def linear_part_matrices(lin, n, pvec=()):
    """Evaluate :func:`linear_part_function` ``lin`` of a law with ``n`` states at ``pvec``:
    numpy ``(A (n×n), B (n×3), C (1×n), D (1×3))``."""
    A, B, C, D = (np.array(m, dtype=float) for m in lin(np.asarray(pvec, dtype=float)))
    return A.reshape(n, n), B.reshape(n, 3), C.reshape(1, n), D.reshape(1, 3)


def linearize_law(ps, gains=None):
    """The linear part of a law at ``ps``'s gains (or ``gains``), as numpy ``(A, B, C, D)`` with
    inputs ``[r, y, u_ff]`` (:func:`linear_part_function` with no free gain)."""
    if gains is not None:
        ps = ParamSet(ps.controller, ps.ts_s, ps.delay_frames, ps.u_max,
                      {k: float(v) for k, v in dict(gains).items()}, ps.options)
    return linear_part_matrices(linear_part_function(ps), ps.law.state_size(ps))
