"""Firmware export (docs/formats.md#firmware-c): the generated gains header, the shipped C99
controller, and the TOML copy of a parameter set.

``export_c(params, c_dir, prefix='fsm') -> list of paths`` is the library call behind
``fsmtune export``; :mod:`.cbuild` compiles and drives the exported C from Python (tests,
benchmarks, and users who want to check a set on their own machine).
"""
from .firmware import C_SOURCES, ExportResult, export_c, export_files, render_c_files, shipped_source
from .header import KIND_IDS, c_float, gains_layout, render_gains_header
from .params_io import export_failures, load_params_document, params_to_toml, write_toml

__all__ = ["export_c", "export_files", "render_c_files", "shipped_source", "C_SOURCES", "ExportResult",
           "KIND_IDS", "c_float", "gains_layout", "render_gains_header", "export_failures",
           "load_params_document", "params_to_toml", "write_toml"]
