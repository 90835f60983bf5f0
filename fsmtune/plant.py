"""The linear FSM plant: ``k·wn²/(s² + 2·zeta·wn·s + wn²)·e^(−s·tau)`` (eq. 1–2,
docs/model.md#the-plant), or its modal form
``e^(−s·tau)·(Σ_i k_i·wn_i²/(s² + 2·zeta_i·wn_i·s + wn_i²) + d)`` (docs/model.md#modal-plant).

:class:`PlantModel` is the one representation every part of fsmtune takes: the identifier
produces one (inside its ``PlantFit``), the simulator and tuner consume one. Canonical units:
rad/s for ``wn_rad_s``, seconds for ``delay_s``; ``k`` in output units per input unit.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

__all__ = ["PlantModel", "PAPER_PLANT", "load_plant"]


@dataclass(frozen=True)
class PlantModel:
    """Second-order plant with pure delay.

    Parameters
    ----------
    k : float
        Static gain (output unit / input unit), may be negative.
    wn_rad_s : float
        Natural frequency in rad/s (> 0).
    zeta : float
        Damping ratio (> 0).
    delay_s : float
        Pure delay in seconds (>= 0). The camera delay of the sampled loop is *not* part of
        this; it is ``delay_frames`` of the simulation.
    input_unit, output_unit : str
        Units of the command and of the measurement (default ``V`` and ``urad``); carried
        into files, never converted.
    modes : tuple of (k_i, wn_i, zeta_i)
        The whole modal model (gain, rad/s, damping of each mode) when the plant has more
        than one mode or a feed-through; empty (default) for the single mode ``(k, wn, zeta)``.
        With modes, ``k`` is the low-frequency gain ``Σ k_i + feedthrough`` and ``wn_rad_s``,
        ``zeta`` are the dominant mode's: the design parameters of the ADRC's ``b0`` and of the
        plant-model ESO (build one with :meth:`modal`).
    feedthrough : float
        The residual ``d`` of modes above the band (output unit / input unit), default 0.
    measured : tuple (w_rad_s, H) or None
        The measured FRF the model was fitted to (angular frequencies in rad/s, complex
        response with the same delay as the model), when the loop is to be checked on the data
        as well (docs/model.md#robustness-on-the-data; :meth:`with_measurement`). Not part of
        equality, of the files or of :meth:`scaled` variants.
    """

    k: float
    wn_rad_s: float
    zeta: float
    delay_s: float = 0.0
    input_unit: str = "V"
    output_unit: str = "urad"
    modes: tuple = ()
    feedthrough: float = 0.0
    measured: tuple | None = field(default=None, compare=False, repr=False)

    def __post_init__(self):
        for name in ("k", "wn_rad_s", "zeta", "delay_s", "feedthrough"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ValueError(f"PlantModel.{name} must be a finite number, got {v!r}")
        if self.wn_rad_s <= 0 or self.zeta <= 0 or self.delay_s < 0 or self.k == 0:
            raise ValueError(f"PlantModel needs wn_rad_s > 0, zeta > 0, delay_s >= 0, k != 0: {self}")
        modes = tuple(tuple(float(x) for x in m) for m in self.modes)
        object.__setattr__(self, "modes", modes)
        for i, m in enumerate(modes):
            if len(m) != 3 or not all(math.isfinite(x) for x in m) or m[1] <= 0 or m[2] <= 0:
                raise ValueError(f"PlantModel.modes[{i}] must be (k, wn_rad_s > 0, zeta > 0), got {m}")
        if self.feedthrough and not modes:
            object.__setattr__(self, "modes", ((self.k - self.feedthrough, self.wn_rad_s, self.zeta),))
        if self.modes:
            total = sum(m[0] for m in self.modes) + self.feedthrough
            if abs(total - self.k) > 1e-6 * max(abs(self.k), abs(total)):
                raise ValueError(f"PlantModel.k = {self.k:g} is not the low-frequency gain "
                                 f"Σ k_i + feedthrough = {total:g} of its modes")
            if len(self.modes) == 1 and not self.feedthrough:
                object.__setattr__(self, "modes", ())

    @classmethod
    def modal(cls, modes, delay_s: float = 0.0, feedthrough: float = 0.0, dominant=None,
              input_unit: str = "V", output_unit: str = "urad") -> "PlantModel":
        """The modal plant ``e^(−s·delay_s)·(Σ_i k_i·wn_i²/(s² + 2·zeta_i·wn_i·s + wn_i²) + d)``.

        Parameters
        ----------
        modes : sequence of (k_i, wn_i, zeta_i)
            Each mode's static gain (output/input unit), natural frequency (rad/s) and damping.
        delay_s : float
            Pure delay (s).
        feedthrough : float
            The residual ``d`` (output/input unit).
        dominant : int, optional
            Index of the mode whose ``wn``/``zeta`` become the design parameters; default the
            mode with the largest ``|k_i|`` (the largest share of the low-frequency gain).
        input_unit, output_unit : str
            Units of command and measurement.
        """
        modes = tuple(tuple(float(x) for x in m) for m in modes)
        if not modes:
            raise ValueError("PlantModel.modal needs at least one mode")
        i = int(max(range(len(modes)), key=lambda j: abs(modes[j][0]))) if dominant is None else int(dominant)
        k = sum(m[0] for m in modes) + float(feedthrough)
        return cls(k, modes[i][1], modes[i][2], float(delay_s), input_unit, output_unit,
                   modes=modes, feedthrough=float(feedthrough))

    def with_measurement(self, w_rad_s, H, extra_delay_s: float = 0.0) -> "PlantModel":
        """This model carrying the measured FRF ``H`` at ``w_rad_s`` (rad/s).

        ``extra_delay_s`` (s) is delay the data hold beyond the model's (e.g. the whole camera
        frames the loop model takes out of the identified delay): it is removed from the data.
        Points that are not finite are dropped.
        """
        import numpy as np

        w = np.asarray(w_rad_s, dtype=float)
        H = np.asarray(H, dtype=complex) * np.exp(1j * w * float(extra_delay_s))
        ok = np.isfinite(w) & np.isfinite(H) & (w > 0)
        order = np.argsort(w[ok])
        return replace(self, measured=(w[ok][order], H[ok][order]))

    @property
    def model(self) -> "PlantModel":
        """The model alone (without :attr:`measured`)."""
        return replace(self, measured=None) if self.measured is not None else self

    @property
    def all_modes(self) -> tuple:
        """Every mode as ``(k_i, wn_i, zeta_i)``: :attr:`modes`, or the single ``(k, wn, zeta)``."""
        return self.modes or ((self.k, self.wn_rad_s, self.zeta),)

    @property
    def is_modal(self) -> bool:
        """True when the plant has more than one mode or a feed-through."""
        return bool(self.modes)

    # eq. 1–2: x'' + a1 x' + a0 x = b u
    @property
    def a0(self) -> float:
        return self.wn_rad_s ** 2

    @property
    def a1(self) -> float:
        return 2.0 * self.zeta * self.wn_rad_s

    @property
    def b(self) -> float:
        return self.k * self.wn_rad_s ** 2

    @classmethod
    def from_a(cls, a0: float, a1: float, b: float, delay_s: float = 0.0, **units) -> "PlantModel":
        """The plant ``x'' + a1·x' + a0·x = b·u`` with pure delay ``delay_s`` (s).

        ``a0`` (1/s², > 0), ``a1`` (1/s) and ``b`` (output unit/(input unit·s²)) are the
        paper's coefficients; ``units`` may be ``input_unit`` and ``output_unit`` (any other
        name is a ``TypeError``).
        """
        wn = math.sqrt(a0)
        return cls(k=b / a0, wn_rad_s=wn, zeta=a1 / (2.0 * wn), delay_s=delay_s, **units)

    def scaled(self, k=1.0, wn=1.0, delay_add_s=0.0) -> "PlantModel":
        """A variant with the gain multiplied by ``k``, the natural frequency by ``wn`` and
        ``delay_add_s`` seconds of delay added (docs/model.md#robustness-variants)."""
        return PlantModel(self.k * k, self.wn_rad_s * wn, self.zeta, self.delay_s + delay_add_s,
                          self.input_unit, self.output_unit,
                          modes=tuple((mk * k, mw * wn, mz) for mk, mw, mz in self.modes),
                          feedthrough=self.feedthrough * k)

    def freqresp(self, w_rad_s):
        """Complex response at angular frequencies ``w_rad_s`` (numpy array)."""
        import numpy as np

        s = 1j * np.asarray(w_rad_s, dtype=float)
        g = np.zeros_like(s) + self.feedthrough
        for k, wn, z in self.all_modes:
            g = g + k * wn * wn / (s * s + 2.0 * z * wn * s + wn * wn)
        return g * np.exp(-s * self.delay_s)

    def to_dict(self) -> dict:
        d = asdict(self.model)
        d.pop("modes")
        d.pop("feedthrough")
        d.pop("measured")
        d.update(a0=self.a0, a1=self.a1, b=self.b)
        if self.modes:
            d["modes"] = [{"k": k, "wn_rad_s": wn, "zeta": z} for k, wn, z in self.modes]
            d["feedthrough"] = self.feedthrough
        return d

    @classmethod
    def from_dict(cls, d: dict, path=None) -> "PlantModel":
        """Inverse of :meth:`to_dict` (also reads a ``plant.json`` document); every value is
        checked against docs/limits.md, a bad one is an ``InputError`` naming ``path``."""
        from . import validate as v

        lo_w, hi_w = v.LIMITS["wn_rad_s"]
        lo_d, hi_d = v.LIMITS["delay_s"]

        def mode(m, where):
            m = v.mapping(m, path=path, key=where or None)
            pre = f"{where}." if where else ""
            return (v.number(m.get("k"), path=path, key=f"{pre}k", lo=-1e12, hi=1e12),
                    v.number(m.get("wn_rad_s"), path=path, key=f"{pre}wn_rad_s", lo=lo_w, hi=hi_w),
                    v.number(m.get("zeta"), path=path, key=f"{pre}zeta", lo=0.0, hi=100.0, lo_open=True))

        units = v.mapping(d.get("units") or {}, path=path, key="units", allowed=("input", "output"))
        unit_in = v.text(units.get("input", d.get("input_unit", "V")), path=path, key="units.input", max_len=32)
        unit_out = v.text(units.get("output", d.get("output_unit", "urad")), path=path, key="units.output", max_len=32)
        delay = v.number(d.get("delay_s", 0.0), path=path, key="delay_s", lo=lo_d, hi=hi_d)
        k, wn, z = mode(d, "")
        if k == 0:
            from .errors import InputError

            raise InputError(path, "k: must not be 0")
        modes = d.get("modes")
        d_ft = v.number(d.get("feedthrough", 0.0), path=path, key="feedthrough", lo=-1e12, hi=1e12)
        if modes is None:
            # a single mode, with a feed-through when the file gives one
            return cls(k, wn, z, delay, unit_in, unit_out, feedthrough=d_ft)
        modes = [mode(m, f"modes[{i}]") for i, m in enumerate(
            v.sequence(modes, path=path, key="modes", max_len=v.LIMITS["modes"][1]))]
        return cls(k, wn, z, delay, unit_in, unit_out, modes=tuple(modes), feedthrough=d_ft)


#: The paper's identified plant (docs/model.md#the-plant): a0 = 1.42e7, a1 = 6.03e3, b = 2.26e7,
#: no delay.
PAPER_PLANT = PlantModel.from_a(1.42e7, 6.03e3, 2.26e7, delay_s=0.0)


def load_plant(spec) -> PlantModel:
    """The :class:`PlantModel` named by ``spec``.

    Parameters
    ----------
    spec : str, Path or PlantModel
        ``'paper'`` (:data:`PAPER_PLANT`), the path of a ``plant.json`` (schema
        ``fsmtune.plant/1``, docs/formats.md#plant-file), or a :class:`PlantModel`, returned as
        it is.

    Raises
    ------
    InputError
        The file is missing, not JSON, of another schema, or not a valid plant.
    """
    from .errors import InputError
    from .validate import read_document

    if isinstance(spec, PlantModel):
        return spec
    if str(spec) == "paper":
        return PAPER_PLANT
    path = Path(spec)
    data = read_document(path)
    if data.get("schema") != "fsmtune.plant/1":
        raise InputError(path, f"not a plant file (schema {data.get('schema')!r}, expected 'fsmtune.plant/1')")
    try:
        return PlantModel.from_dict(data, path=path)
    except (KeyError, TypeError, ValueError) as exc:
        raise InputError(path, f"invalid plant: {exc}") from None
