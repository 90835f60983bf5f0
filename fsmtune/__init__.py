"""fsmtune: identification, robust tuning and firmware export for fast-steering-mirror loops.

Import is deliberately light (no CasADi, no matplotlib) so that ``fsmtune identify`` starts fast.
"""
__version__ = "0.1.0"
__all__ = ["__version__"]
