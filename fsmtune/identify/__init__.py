"""Identification from measured logs: the plant fit to an FRF and the hysteresis models
(docs/model.md#plant-identification, docs/model.md#hysteresis-identification)."""
from .hysteresis import HysteresisFit, identify_hysteresis, load_hysteresis
from .plant_fit import PlantFit, fit_plant

__all__ = ["HysteresisFit", "identify_hysteresis", "load_hysteresis", "PlantFit", "fit_plant"]
