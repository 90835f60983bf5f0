"""Robust tuning of a controller kind over simulated closed loops (docs/tuning.md).

:func:`tune` is the library call behind ``fsmtune tune``; :func:`acceptance` the exact check of
a set on the nominal plant and the robustness variants; :mod:`.space` the search spaces.
"""
from .acceptance import VARIANT_NAMES, Acceptance, acceptance, robustness_variants
from .space import Space, Var, feedback_spaces, ilc_spaces
from .tuner import BUDGETS, TuneResult, baseline_params, ilc_trial_for, tune

__all__ = ["VARIANT_NAMES", "Acceptance", "acceptance", "robustness_variants", "Space", "Var",
           "feedback_spaces", "ilc_spaces", "BUDGETS", "TuneResult", "baseline_params",
           "ilc_trial_for", "tune"]
