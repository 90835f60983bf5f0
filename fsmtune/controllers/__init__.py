"""Controller laws, each written once for numpy and CasADi (docs/controllers.md).

The parameter set :class:`ParamSet` names a kind of the registry (:mod:`.registry`: gains,
admissible ranges, options); :func:`get_law` gives the law object; :func:`linearize_law` its
linear part; :mod:`.presets` the paper's gains and ``params.json`` reading and writing.
"""
from .base import NUMPY, ParamSet, casadi_ops, caveats, get_law, linear_part_function, linearize_law
from .presets import PRESETS, load_params, params_document, preset
from .registry import GAINS, KIND_NAMES, KINDS, OPTIONS, PAPER_GAINS, kind_spec

__all__ = ["NUMPY", "ParamSet", "casadi_ops", "caveats", "get_law", "linear_part_function",
           "linearize_law", "PRESETS", "load_params", "params_document", "preset", "GAINS",
           "KIND_NAMES", "KINDS", "OPTIONS", "PAPER_GAINS", "kind_spec"]
