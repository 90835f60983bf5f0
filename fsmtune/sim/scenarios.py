"""Simulation scenarios (docs/model.md#the-sampled-loop, docs/model.md#scenario-sets).

A :class:`Scenario` says everything about one closed-loop run that is *not* the controller or the
plant: topology, reference ``r(t)``, beam disturbance ``w(t)`` (``ccd``), input disturbance
``d(t, x)`` (added to ``b·u`` in eq. 1), sampling period, camera delay, noise, horizon, metric
window, ILC trial length and seed.

Built-in sets (:data:`SETS`): ``paper-table1`` (the default; ccd, 5/10/15/20 Hz) and
``paper-sim`` (tracking, ``r = sin t``). A scenario FILE (TOML or JSON; read by
:func:`load_scenarios`, :mod:`fsmtune.sim.scenario_file`) holds a list of scenarios in the same
terms::

    # scenarios.toml
    [[scenario]]
    name = "ccd-30hz"
    topology = "ccd"
    beam = [{amplitude = 50.0, freq_hz = 30.0}]
    duration_s = 4.0
    metric_start_s = 3.0
    noise_rms = 0.1

Keys: ``name`` (required), ``topology`` (``tracking``|``ccd``), ``reference`` / ``beam`` /
``disturbance`` (lists of sines ``{amplitude, freq_hz, phase_rad}``), ``reference_offset``,
``disturbance_x1`` / ``disturbance_x2`` (state-feedback terms of ``d``), ``disturbance_noise``
(half-width of the uniform noise in ``d``), ``disturbance_noise_hold_s``, ``duration_s``,
``ts_s``, ``delay_frames``, ``noise_rms``, ``metric_start_s``, ``ilc_trial_len`` (0: derive from
the beam/reference periods when whole), ``seed``, ``substeps``. Unknown keys are errors
(docs/formats.md#scenario-files).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace
from fractions import Fraction
from pathlib import Path
from typing import Literal, Mapping, Sequence

import numpy as np

from ..errors import InputError
from ..validate import check_samples, check_scenario_dict, check_sine, value_errors
from .scenario_file import load_scenarios  # re-exported

__all__ = ["Sine", "Scenario", "SETS", "get_scenarios", "load_scenarios", "paper_table1",
           "paper_sim", "whole_period_samples"]

Topology = Literal["tracking", "ccd"]


@dataclass(frozen=True)
class Sine:
    """``amplitude·sin(2π·freq_hz·t + phase_rad)`` (amplitude in the signal's unit).

    Each value must be a finite number within docs/limits.md (``amplitude``, ``freq_hz``,
    ``phase_rad``); another is a :class:`~fsmtune.validate.LimitError` (an ``InputError`` and a
    ``ValueError``)."""

    amplitude: float
    freq_hz: float
    phase_rad: float = 0.0

    def __post_init__(self):
        with value_errors():
            d = check_sine({"amplitude": self.amplitude, "freq_hz": self.freq_hz,
                            "phase_rad": self.phase_rad})
        for k, v in d.items():
            object.__setattr__(self, k, v)

    def __call__(self, t):
        return self.amplitude * np.sin(2.0 * np.pi * self.freq_hz * np.asarray(t, dtype=float)
                                       + self.phase_rad)

    def to_dict(self) -> dict:
        return {"amplitude": self.amplitude, "freq_hz": self.freq_hz, "phase_rad": self.phase_rad}

    @classmethod
    def from_dict(cls, d: Mapping) -> "Sine":
        with value_errors():
            return cls(**check_sine(d))


def _sum_sines(sines, t):
    t = np.asarray(t, dtype=float)
    out = np.zeros_like(t)
    for s in sines:
        out = out + s(t)
    return out


def whole_period_samples(sines: Sequence[Sine], ts_s: float) -> int:
    """The shortest number of samples holding a whole number of periods of every sine.

    ``f·Ts`` is read as an exact decimal fraction ``p/q``; the answer is the lcm of the ``q``
    (200, 100, 200, 50 samples for 5, 10, 15, 20 Hz at 1 ms; docs/model.md#ilc-trial-length).

    Parameters
    ----------
    sines : sequence of Sine
        The periodic signal's sines (frequencies in Hz); those of zero frequency or amplitude
        are skipped.
    ts_s : float
        Sampling period (s).

    Returns
    -------
    int
        The number of samples; 0 when there is no such sine or the result would exceed 10^6
        samples (not periodic in samples for practical use).
    """
    n = 1
    any_ = False
    for s in sines:
        if s.freq_hz == 0 or s.amplitude == 0:
            continue
        any_ = True
        q = (Fraction(repr(float(s.freq_hz))) * Fraction(repr(float(ts_s)))).limit_denominator(10 ** 7)
        n = n * q.denominator // math.gcd(n, q.denominator)
        if n > 10 ** 6:
            return 0
    return n if any_ else 0


@dataclass(frozen=True)
class Scenario:
    """One closed-loop run (docs/model.md#the-sampled-loop, docs/formats.md#scenario-files).

    Parameters
    ----------
    name : str
        Scenario name as reported (``ccd-5hz``, ``paper-sim``, ...).
    topology : {'tracking', 'ccd'}
        ``tracking``: the sensor measures the mirror position ``y = x`` and the loop follows
        ``r(t)``. ``ccd``: the camera sees the residual ``y = x + w(t)``; the reference is 0.
    reference : tuple of Sine
        ``r(t)`` (output unit) = ``reference_offset`` + sum of sines. Ignored for ``ccd``.
    beam : tuple of Sine
        Beam disturbance ``w(t)`` (output unit), ``ccd`` only.
    disturbance : tuple of Sine
        Time-varying part of the input disturbance ``d`` (eq. 1, in units of ``b·u``).
    disturbance_x1, disturbance_x2 : float
        State-feedback part of ``d``: ``d += disturbance_x1·x + disturbance_x2·ẋ`` (1/s², 1/s).
    disturbance_noise : float
        Half-width of a uniform noise added to ``d``, held for ``disturbance_noise_hold_s``.
    duration_s, ts_s : float
        Horizon and controller period (s). The run has ``round(duration_s/ts_s)`` samples.
    delay_frames : int
        Measurement delay in controller periods (the camera delay).
    noise_rms : float
        Gaussian measurement noise, rms (output unit).
    metric_start_s : float
        RMSE and max |e| are taken over samples with ``t >= metric_start_s``.
    ilc_trial_len : int
        ILC trial length in samples; 0 = derived by :func:`whole_period_samples`.
    seed : int
        Seed of this scenario's noise (combined with the run seed).
    substeps : int
        Sub-steps per period for the input disturbance (0 = automatic: 1 when ``d`` has no
        time-varying part, else ``ceil(Ts/1e-4)`` and at least 10).
    """

    name: str
    topology: Topology = "ccd"
    reference: tuple = ()
    reference_offset: float = 0.0
    beam: tuple = ()
    disturbance: tuple = ()
    disturbance_x1: float = 0.0
    disturbance_x2: float = 0.0
    disturbance_noise: float = 0.0
    disturbance_noise_hold_s: float = 1e-3
    duration_s: float = 4.0
    ts_s: float = 1e-3
    delay_frames: int = 1
    noise_rms: float = 0.0
    metric_start_s: float = 0.0
    ilc_trial_len: int = 0
    seed: int = 0
    substeps: int = 0

    def __post_init__(self):
        # every value against its stated limit (docs/limits.md) before anything is derived
        # from it; LimitError is an InputError and a ValueError
        with value_errors():
            kw = check_scenario_dict({f.name: getattr(self, f.name) for f in fields(self)})
            for k, v in kw.items():
                object.__setattr__(self, k, tuple(Sine(**s) for s in v) if isinstance(v, tuple) else v)
            check_samples(self.n_samples * self.n_substeps, key="duration_s/ts_s x substeps",
                          what="simulated sub-steps")

    # --- derived quantities -------------------------------------------------------------
    @property
    def n_samples(self) -> int:
        return int(round(self.duration_s / self.ts_s))

    @property
    def time(self) -> np.ndarray:
        """Sample instants ``t_k = k·Ts`` (s)."""
        return np.arange(self.n_samples) * self.ts_s

    @property
    def metric_mask(self) -> np.ndarray:
        """Boolean mask of the samples the metrics are taken over."""
        return self.time >= self.metric_start_s - 1e-9 * self.ts_s

    @property
    def trial_len(self) -> int:
        """ILC trial length in samples (0 when the scenario is not periodic in samples)."""
        if self.ilc_trial_len:
            return self.ilc_trial_len
        sines = self.beam if self.topology == "ccd" else self.reference
        return whole_period_samples(sines, self.ts_s)

    @property
    def n_substeps(self) -> int:
        if self.substeps:
            return self.substeps
        if not self.disturbance and self.disturbance_noise == 0:
            return 1
        return max(10, int(math.ceil(self.ts_s / 1e-4 - 1e-9)))

    def reference_at(self, t):
        if self.topology == "ccd":
            return np.zeros_like(np.asarray(t, dtype=float))
        return self.reference_offset + _sum_sines(self.reference, t)

    def beam_at(self, t):
        if self.topology != "ccd":
            return np.zeros_like(np.asarray(t, dtype=float))
        return _sum_sines(self.beam, t)

    def with_overrides(self, ts_s=None, delay_frames=None, noise_rms=None) -> "Scenario":
        """The same scenario with the sampling period, delay or noise replaced (``None``: keep).

        With a new ``ts_s`` the explicit ``ilc_trial_len`` is rescaled to the same time span."""
        kw = {}
        if ts_s is not None:
            kw["ts_s"] = float(ts_s)
            if self.ilc_trial_len:
                kw["ilc_trial_len"] = max(1, int(round(self.ilc_trial_len * self.ts_s / ts_s)))
        if delay_frames is not None:
            kw["delay_frames"] = int(delay_frames)
        if noise_rms is not None:
            kw["noise_rms"] = float(noise_rms)
        return replace(self, **kw) if kw else self

    def to_dict(self) -> dict:
        d = {}
        for f in fields(self):
            v = getattr(self, f.name)
            d[f.name] = [s.to_dict() for s in v] if isinstance(v, tuple) else v
        return d

    @classmethod
    def from_dict(cls, d: Mapping) -> "Scenario":
        """The scenario of the keys ``d`` (docs/formats.md#scenario-files); a missing name, an
        unknown key or a value outside its limit is a :class:`~fsmtune.validate.LimitError`."""
        with value_errors():
            return cls(**check_scenario_dict(d))


def paper_table1() -> tuple[Scenario, ...]:
    """The set ``paper-table1`` (docs/model.md#paper-table1): ccd, ``w = 50·sin(2π·f·t)`` µrad, f = 5/10/15/20 Hz, 1 ms,
    1 frame, 0.1 µrad rms noise, 4 s, metrics over the last 1 s."""
    return tuple(
        Scenario(name=f"ccd-{f}hz", topology="ccd", beam=(Sine(50.0, float(f)),), duration_s=4.0,
                 ts_s=1e-3, delay_frames=1, noise_rms=0.1, metric_start_s=3.0, seed=i)
        for i, f in enumerate((5, 10, 15, 20)))


def paper_sim() -> tuple[Scenario, ...]:
    """The set ``paper-sim`` (docs/model.md#paper-sim): tracking ``r = sin t`` µm, ``d = −25·x2 + 33·sin(π·t) + N``
    with ``N`` uniform in [−5, 5] held 1 ms, no delay, no measurement noise, 10 s, metrics
    after 5 s."""
    return (Scenario(name="paper-sim", topology="tracking", reference=(Sine(1.0, 1.0 / (2 * np.pi)),),
                     disturbance=(Sine(33.0, 0.5),), disturbance_x2=-25.0, disturbance_noise=5.0,
                     disturbance_noise_hold_s=1e-3, duration_s=10.0, ts_s=1e-3, delay_frames=0,
                     noise_rms=0.0, metric_start_s=5.0, seed=0),)


#: Built-in scenario sets by name.
SETS = {"paper-table1": paper_table1, "paper-sim": paper_sim}


def get_scenarios(spec="paper-table1", *, ts_s=None, delay_frames=None, noise_rms=None
                  ) -> tuple[Scenario, ...]:
    """Scenarios from a set name, a file path, a :class:`Scenario` or a sequence of them, with
    optional overrides applied to all (:meth:`Scenario.with_overrides`).

    Parameters
    ----------
    spec : str, Path, Scenario or sequence of Scenario
        A name of :data:`SETS` (``paper-table1``, ``paper-sim``), a ``.toml``/``.json`` scenario
        file (:func:`load_scenarios`), one scenario or several.
    ts_s : float, optional
        Controller period (s) for every scenario (an explicit ``ilc_trial_len`` is rescaled to
        the same time span).
    delay_frames : int, optional
        Camera delay (periods) for every scenario.
    noise_rms : float, optional
        Measurement noise rms (output unit) for every scenario.

    Returns
    -------
    tuple of Scenario

    Raises
    ------
    InputError
        For an unknown set name that is not a scenario file, or a defective file.
    TypeError
        For a sequence holding something other than :class:`Scenario` objects.
    """
    if isinstance(spec, Scenario):
        scs = (spec,)
    elif isinstance(spec, (list, tuple)):
        scs = tuple(spec)
        if not all(isinstance(s, Scenario) for s in scs):
            raise TypeError("a sequence of scenarios must hold Scenario objects")
    elif str(spec) in SETS:
        scs = SETS[str(spec)]()
    else:
        p = Path(spec)
        if p.suffix.lower() not in (".toml", ".json") and not p.exists():
            raise InputError(p, f"unknown scenario set; valid names: {', '.join(SETS)}, or a .toml/.json file")
        scs = load_scenarios(p)
    return tuple(s.with_overrides(ts_s, delay_frames, noise_rms) for s in scs)
