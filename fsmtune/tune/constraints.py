"""Fast linear checks for the tuner: sensitivity peak, closed-loop stability, ILC norm, ESO radius.

The tuner evaluates its constraints thousands of times, so it builds the law's linear part
(:func:`fsmtune.controllers.base.linear_part_function`, the one linearisation) once as a CasADi
``Function`` of the free gains and then works in numpy with the tools of
:mod:`fsmtune.sim.analysis`: the closed loop of
:func:`~fsmtune.sim.analysis.assemble_closed_loop` (inputs ``[w, r, c]``, outputs
``[y_true, y_seen, u]``), stability by :func:`~fsmtune.sim.analysis.excitable_radius`, ``Ms`` by
:func:`~fsmtune.sim.analysis.peak_gain`, the lifted ILC norm by
:func:`~fsmtune.controllers.ilc.ilc_norm_from_response` on the trial's DFT bins, and the
spectral radius of the observer's own error matrix (the "ESO discrete stability" constraint).

What does not depend on the gains is prepared once: the discrete plants (cached across
evaluators, :func:`_plant_ss`), and for the nominal loop and the robustness variants the
controller-free part of the closed loop (:class:`~fsmtune.sim.linear_loop.ClosedLoopStack`;
the variants of one size are assembled and their eigenvalues computed as one stack). The
numbers are those of :func:`~fsmtune.sim.analysis.assemble_closed_loop`,
:func:`~fsmtune.sim.analysis.excitable_radius` and :func:`~fsmtune.sim.analysis.peak_gain` on
each loop, to the last bit.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..controllers import base
from ..controllers.base import ParamSet, linear_part_function, linear_part_matrices
from ..controllers.ilc import ilc_gains, learning_arch
from ..sim.analysis import excitable_radius, freq_grid, freq_response, ilc_loop_response
from ..sim.discretise import plant_ss
from ..sim.linear_loop import ClosedLoopStack
from ..sim.lti import _hautus_radius, _peak_gain, modal_response

__all__ = ["LinearChecks", "CheckValues"]

# discrete plants by (plant, period): the tuner builds several evaluators on the same plant and
# variants, and each ZOH costs matrix exponentials
_PLANT_SS: dict = {}


def _plant_ss(plant, ts):
    """``plant_ss(plant, ts)[:3]``, computed once per (plant, period) when the plant is hashable."""
    try:
        key = (plant, float(ts))
        hit = _PLANT_SS.get(key)
    except TypeError:  # a plant carrying arrays (a measured FRF) is not hashable
        return plant_ss(plant, ts)[:3]
    if hit is None:
        hit = tuple(np.array(m, dtype=float) for m in plant_ss(plant, ts)[:3])
        for m in hit:
            m.setflags(write=False)
        if len(_PLANT_SS) >= 256:
            _PLANT_SS.clear()
        _PLANT_SS[key] = hit
    return hit


#: each loop's stability and response at a trial's DFT bins, by trial length and the loop's
#: matrices (they determine both): the lifted ILC norm of any evaluator on that loop
_ILC_RESPONSES: dict = {}


def _ctrl_key(ctrl) -> bytes:
    """The linear part's matrices as one key (shapes included)."""
    return b"".join(np.asarray(m, dtype=float).tobytes() + bytes(str(np.shape(m)), "ascii")
                    for m in ctrl)


@dataclass(frozen=True)
class CheckValues:
    """Constraint values at one gain vector.

    Attributes
    ----------
    ms : float
        Sensitivity peak of the linear part (``inf`` when the closed loop is unstable); for a
        plant that carries its measured FRF, the worse of the model's and the data's.
    rho_cl : float
        Spectral radius of the linear closed loop over its excitable modes (stable when < 1).
    eso_rho : float
        Spectral radius of the observer's own error matrix (NaN for kinds without ESO; ``inf``,
        not computed, when the closed loop is unstable).
    ilc_norms : tuple of float
        ``‖Q·((1 − φ∞)·I − L·G)‖₂`` per ILC trial length (empty without ILC).
    """

    ms: float
    rho_cl: float
    eso_rho: float
    ilc_norms: tuple

    @property
    def stable(self) -> bool:
        return bool(self.rho_cl < 1.0)


class LinearChecks:
    """Constraint evaluator for one kind/options/plant/delay, fast in the free gains.

    Parameters
    ----------
    plant : PlantModel
    ps : ParamSet
        Kind, options and the values of the gains that are not free.
    free : sequence of str
        Gains given per call (in this order), numbers.
    delay_frames : int, optional
        Camera delay of the loop (default ``ps.delay_frames``).
    ts_s : float, optional
        Controller period (default ``ps.ts_s``).
    trial_lens : sequence of int
        ILC trial lengths to compute the norm for (ignored without ILC).
    variants : sequence of (PlantModel, int)
        Robustness variants (plant, camera delay) whose linear closed-loop stability
        :meth:`variant_radii` reports.
    """

    def __init__(self, plant, ps: ParamSet, free=(), delay_frames=None, ts_s=None, trial_lens=(),
                 variants=()):
        self.ts = float(ps.ts_s if ts_s is None else ts_s)
        self.D = int(ps.delay_frames if delay_frames is None else delay_frames)
        self.ps = ParamSet(ps.controller, self.ts, ps.delay_frames, math.inf, ps.gains, ps.options)
        self.free = tuple(free)
        law = ps.law
        self.law = law
        self.arch = learning_arch(ps)
        self.trial_lens = tuple(int(n) for n in trial_lens) if self.arch else ()
        self._lin = linear_part_function(self.ps, self.free)
        self._nc = law.state_size(self.ps)
        self._plant = _plant_ss(plant, self.ts)
        self._w = freq_grid(self.ts)
        self._z = np.exp(1j * self._w * self.ts)
        self._has_eso = hasattr(law, "feedback")
        self._base_gains = {**getattr(law, "defaults", {}), **dict(ps.gains)}
        self._variants = [(_plant_ss(pv, self.ts), int(dv)) for pv, dv in variants]
        arch = self.arch or "serial"
        self._stack = ClosedLoopStack([(self._plant, self.D)], self._nc, arch)
        # one stack per (plant size, delay), and each variant's place in it
        groups = {}
        for i, (pss, dv) in enumerate(self._variants):
            groups.setdefault((pss[0].shape[0], dv), []).append(i)
        self._groups = [(idx, ClosedLoopStack([self._variants[i] for i in idx], self._nc, arch))
                        for idx in groups.values()]
        self._single = [ClosedLoopStack([v], self._nc, arch) for v in self._variants]
        self._Pd = None
        self._Pm = None
        if getattr(plant, "measured", None) is not None:
            from ..sim.data_loop import sampled_frf

            # the sampled plant on the data, on the check grid, once (docs/model.md#robustness-on-the-data)
            self._Pd = sampled_frf(*plant.measured, plant.model, self.ts, self._w)
        self._variant_keys = [(pv, int(dv)) for pv, dv in variants]
        self._last_ctrl = None
        # values that depend only on the controller's linear part (the learning stage varies
        # gains that do not enter it: its loop's Ms and radii are the same at every point)
        self._by_ctrl = {}

    def variant_ilc_norms(self, pvec, ilc_gains=None) -> tuple:
        """The largest lifted ILC norm over the trial lengths on each variant (``inf`` where the
        variant's linear loop is unstable; empty without ILC)."""
        if not self.trial_lens:
            return ()
        ctrl = self.controller_ss(pvec)
        out = []
        with np.errstate(all="ignore"):
            for i in range(len(self._variants)):
                A, B, C, D = self.closed_loop(pvec, i, ctrl)
                out.append(max(self.ilc_norm(pvec, n, A, B, C, D, ilc_gains) for n in self.trial_lens))
        return tuple(out)

    def variant_index(self, plant, delay_frames) -> int | None:
        """Index of the variant ``(plant, delay_frames)`` among :attr:`variants`, or ``None``."""
        try:
            return self._variant_keys.index((plant, int(delay_frames)))
        except ValueError:
            return None

    def variant_radii(self, pvec) -> tuple:
        """Spectral radius of the linear closed loop on each variant (plant, delay) pair."""
        ctrl = self.controller_ss(pvec)
        key = ("radii", _ctrl_key(ctrl))
        hit = self._by_ctrl.get(key)
        if hit is None:
            hit = self._keep(key, self._variant_radii(ctrl))
        return hit

    def _keep(self, key, value):
        """``value``, kept under ``key`` in the per-controller values (a few, oldest out)."""
        if len(self._by_ctrl) >= 16:
            self._by_ctrl.pop(next(iter(self._by_ctrl)))
        self._by_ctrl[key] = value
        return value

    def _variant_radii(self, ctrl) -> tuple:
        out = [math.inf] * len(self._variants)
        with np.errstate(all="ignore"):
            for idx, stack in self._groups:
                A, B = stack(ctrl)[:2]
                ok = np.isfinite(A).all(axis=(1, 2)) & np.isfinite(B).all(axis=(1, 2))
                if not ok.any():
                    continue
                # the same LAPACK call per matrix as excitable_radius makes, in one go
                mag = np.abs(np.linalg.eigvals(A[ok])).max(axis=1)
                for j, m in zip(np.flatnonzero(ok), mag):
                    # on or outside the circle: excitable_radius decides which modes count
                    out[idx[j]] = float(m) if m < 1.0 else _hautus_radius(A[j], B[j])
        return tuple(out)

    # -- numeric pieces ----------------------------------------------------------------------
    def controller_ss(self, pvec):
        """``(Ac, Bc, Cc, Dc)`` of the linear part at the free-gain vector ``pvec`` (the last
        one is remembered: the constraint and cost evaluations of a point share it)."""
        key = np.asarray(pvec, dtype=float).tobytes()
        if self._last_ctrl is None or self._last_ctrl[0] != key:
            self._last_ctrl = (key, linear_part_matrices(self._lin, self._nc, pvec))
        return self._last_ctrl[1]

    def closed_loop(self, pvec, variant=None, ctrl=None):
        """The linear closed loop ``(A, B, C, D)``: inputs ``[w, r, c]``, outputs
        ``[y_true, y_seen, u]`` (the realisation of :func:`fsmtune.sim.analysis.closed_loop_ss`).

        ``variant``: index into :attr:`variants` (another plant / delay), ``None`` nominal."""
        ctrl = self.controller_ss(pvec) if ctrl is None else ctrl
        stack = self._stack if variant is None else self._single[variant]
        return tuple(m[0] for m in stack(ctrl))

    def sensitivity(self, pvec, w_rad_s=None):
        """``S(e^{jωTs})`` (``w → y_true``) on the check grid or at ``w_rad_s``, as
        ``1/(1 − C_y·P·z^−D)`` from the controller's response and the sampled plant's (on the
        grid: computed once). A fraction of the closed loop's solve on the grid, and bit for
        bit the same loop for a sign-inverted plant (``C_y`` and ``P`` both change sign
        exactly)."""
        from ..sim.data_loop import open_loop_on_data

        if w_rad_s is None:
            z = self._z
            if self._Pm is None:
                Ap, Bp, Cp = self._plant
                self._Pm = freq_response(Ap, Bp[:, 0], Cp[0], 0.0, z)
            P = self._Pm
        else:
            z = np.exp(1j * np.asarray(w_rad_s, dtype=float) * self.ts)
            Ap, Bp, Cp = self._plant
            P = freq_response(Ap, Bp[:, 0], Cp[0], 0.0, z)
        Ac, Bc, Cc, Dc = self.controller_ss(pvec)
        # the controller's modal sum where accurate: a gain's sign enters only its B and D, so
        # the decomposition of its A is the same for a sign-inverted plant
        H = modal_response(Ac, Bc[:, 1], Cc[0], Dc[0, 1])
        Cy = freq_response(Ac, Bc[:, 1], Cc[0], Dc[0, 1], z) if H is None else H(z)
        return 1.0 / (1.0 + open_loop_on_data(Cy, P, z, self.D))

    def data_ms(self, pvec) -> float:
        """``max |S|`` on the measured FRF at ``pvec`` (NaN when the plant carries none)."""
        S = self.data_sensitivity(pvec)
        return math.nan if S is None else float(np.max(np.abs(S)))

    def data_sensitivity(self, pvec):
        """``S`` of the loop on the measured FRF, on the check grid (``None`` when the plant
        carries none)."""
        if self._Pd is None:
            return None
        Ac, Bc, Cc, Dc = self.controller_ss(pvec)
        from ..sim.data_loop import open_loop_on_data

        Cy = freq_response(Ac, Bc[:, 1], Cc[0], Dc[0, 1], self._z)
        return 1.0 / (1.0 + open_loop_on_data(Cy, self._Pd, self._z, self.D))

    def eso_radius(self, pvec) -> float:
        """Spectral radius of the observer's own error matrix (NaN without an ESO)."""
        if not self._has_eso:
            return math.nan
        from ..controllers.eso import eso_form, eso_spectral_radius

        gains = dict(self._base_gains)
        for nm, v in zip(self.free, np.asarray(pvec, dtype=float)):
            gains[nm] = float(v)
        ps = self.law._ps(self.ps)
        g = self.law.derive(base.NUMPY, ps, {k: float(v) for k, v in gains.items()})
        return eso_spectral_radius(g, eso_form(ps))

    def ilc_gains(self, pvec, extra=None) -> dict:
        """Derived ILC gains at ``pvec`` (numbers), with ``extra`` learning gains on top."""
        g = dict(self._base_gains)
        for nm, v in zip(self.free, np.asarray(pvec, dtype=float)):
            g[nm] = float(v)
        if extra:
            g.update({k: float(v) for k, v in extra.items()})
        return ilc_gains(base.NUMPY, self.ps, g)

    def ilc_norm(self, pvec, n, A=None, B=None, C=None, D=None, ilc_gains=None) -> float:
        """Lifted ILC norm on a trial of ``n`` samples (``inf`` when the loop is unstable):
        :func:`~fsmtune.sim.analysis.ilc_norm_of_loop`, with the loop's
        :func:`~fsmtune.sim.analysis.ilc_loop_response` kept per loop. The learning stage varies only the
        learning gains, which do not enter the loop, so each loop's response is computed once
        instead of at every evaluation (it was most of the learning objective's time); the
        responses are kept for the process (:data:`_ILC_RESPONSES`), so the ILC screen's
        learning choices of one architecture share their loops' too."""
        from ..controllers.ilc import ilc_norm_from_response

        if A is None:
            A, B, C, D = self.closed_loop(pvec)
        key = (int(n), A.tobytes(), B.tobytes(), C[1].tobytes(), float(D[1, 2]))
        if key not in _ILC_RESPONSES:
            G = ilc_loop_response(A, B, C, D, n)
            if G is not None:
                G.setflags(write=False)
            if len(_ILC_RESPONSES) >= 256:
                _ILC_RESPONSES.pop(next(iter(_ILC_RESPONSES)))
            _ILC_RESPONSES[key] = G
        G = _ILC_RESPONSES[key]
        return math.inf if G is None else ilc_norm_from_response(
            self.ps, self.ilc_gains(pvec, ilc_gains), G)

    def __call__(self, pvec, ilc_gains=None) -> CheckValues:
        """All constraint values at ``pvec`` (free gains in :attr:`free` order)."""
        pvec = np.asarray(pvec, dtype=float)
        with np.errstate(all="ignore"):
            A, B, C, D = self.closed_loop(pvec)
            if not np.all(np.isfinite(A)):
                return CheckValues(math.inf, math.inf, math.inf, tuple(math.inf for _ in self.trial_lens))
            key = ("loop", _ctrl_key(self.controller_ss(pvec)))
            hit = self._by_ctrl.get(key)
            if hit is None:
                rho = excitable_radius(A, B)
                ms = math.inf
                if rho < 1.0:
                    ms = _peak_gain(A, B[:, 0], C[0], D[0, 0], self.ts, self._w, self._z)[0]
                    if self._Pd is not None:
                        ms = max(ms, self.data_ms(pvec))
                hit = self._keep(key, (rho, ms))
            rho, ms = hit
            if rho < 1.0:
                norms = tuple(self.ilc_norm(pvec, n, A, B, C, D, ilc_gains) for n in self.trial_lens)
                eso = self.eso_radius(pvec)
            else:
                # an unstable loop fails whatever the rest is: most of a DE's points are, and
                # the observer's radius would be a quarter of their checks' time
                ms = math.inf
                norms = tuple(math.inf for _ in self.trial_lens)
                eso = math.inf if self._has_eso else math.nan
        return CheckValues(ms if math.isfinite(ms) else math.inf, rho, eso, norms)
