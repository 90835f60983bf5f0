"""The linear FSM plant ``k·wn²/(s² + 2·zeta·wn·s + wn²)·e^(−s·tau)`` (eq. 1–2,
docs/model.md#the-plant).

:class:`PlantModel` is the one representation every part of fsmtune takes: the identifier
produces one (inside its ``PlantFit``), the simulator and tuner consume one. Canonical units:
rad/s for ``wn_rad_s``, seconds for ``delay_s``; ``k`` in output units per input unit.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass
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
    """

    k: float
    wn_rad_s: float
    zeta: float
    delay_s: float = 0.0
    input_unit: str = "V"
    output_unit: str = "urad"

    def __post_init__(self):
        for name in ("k", "wn_rad_s", "zeta", "delay_s"):
            v = getattr(self, name)
            if not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ValueError(f"PlantModel.{name} must be a finite number, got {v!r}")
        if self.wn_rad_s <= 0 or self.zeta <= 0 or self.delay_s < 0 or self.k == 0:
            raise ValueError(f"PlantModel needs wn_rad_s > 0, zeta > 0, delay_s >= 0, k != 0: {self}")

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
                          self.input_unit, self.output_unit)

    def freqresp(self, w_rad_s):
        """Complex response at angular frequencies ``w_rad_s`` (numpy array)."""
        import numpy as np

        s = 1j * np.asarray(w_rad_s, dtype=float)
        return (self.b / (s * s + self.a1 * s + self.a0)) * np.exp(-s * self.delay_s)

    def to_dict(self) -> dict:
        d = asdict(self)
        d.update(a0=self.a0, a1=self.a1, b=self.b)
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "PlantModel":
        units = d.get("units") or {}
        return cls(k=float(d["k"]), wn_rad_s=float(d["wn_rad_s"]), zeta=float(d["zeta"]),
                   delay_s=float(d.get("delay_s", 0.0)),
                   input_unit=str(units.get("input", d.get("input_unit", "V"))),
                   output_unit=str(units.get("output", d.get("output_unit", "urad"))))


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
    from ._io import read_json
    from .errors import InputError

    if isinstance(spec, PlantModel):
        return spec
    if str(spec) == "paper":
        return PAPER_PLANT
    path = Path(spec)
    data = read_json(path)
    if data.get("schema") != "fsmtune.plant/1":
        raise InputError(path, f"not a plant file (schema {data.get('schema')!r}, expected 'fsmtune.plant/1')")
    try:
        return PlantModel.from_dict(data)
    except (KeyError, TypeError, ValueError) as exc:
        raise InputError(path, f"invalid plant: {exc}") from None
