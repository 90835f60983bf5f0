"""``export_c``: the firmware files of a parameter set (docs/formats.md#firmware-c).

Writes ``<prefix>_gains.h`` (generated, :mod:`.header`) and copies the shipped
``<prefix>_ctrl.h`` / ``<prefix>_ctrl.c`` (package data ``fsmtune/export/c/``). With the default
prefix ``fsm`` the two shipped files are copied byte for byte; another prefix (e.g. ``fsm_x``,
``fsm_y`` for the two axes linked into one firmware) renames the files and every ``fsm_``/``FSM_``
identifier, so two exported controllers can live in one program.
"""
from __future__ import annotations

from dataclasses import dataclass
from importlib import resources
from pathlib import Path

from ..controllers.base import ParamSet, caveats
from .header import GainsLayout, NonFiniteGain, effective_params, gains_layout, render_gains_header, _ident

__all__ = ["C_SOURCES", "ExportResult", "shipped_source", "render_c_files", "export_c"]

#: The shipped C files (package data).
C_SOURCES = ("fsm_ctrl.h", "fsm_ctrl.c")


@dataclass(frozen=True)
class ExportResult:
    """Paths written by :func:`export_c` and the header layout they hold."""

    paths: tuple
    layout: GainsLayout

    def to_dict(self) -> dict:
        from .._io import sha256_file

        return {"controller": self.layout.kind, "ilc_trial_len": self.layout.ilc_trial_len,
                "files": [{"path": str(p), "sha256": sha256_file(p)} for p in self.paths]}


def shipped_source(name: str) -> str:
    """The text of the shipped C file ``name`` (``fsm_ctrl.h`` or ``fsm_ctrl.c``, with the
    default prefix); another name is a ``ValueError``."""
    if name not in C_SOURCES:
        raise ValueError(f"unknown C source {name!r}; valid: {', '.join(C_SOURCES)}")
    return resources.files("fsmtune.export").joinpath("c", name).read_text(encoding="utf-8")


def _rename(text: str, prefix: str) -> str:
    if prefix == "fsm":
        return text
    return text.replace("fsm_", prefix + "_").replace("FSM_", prefix.upper() + "_")


def render_c_files(ps: ParamSet, prefix: str = "fsm", *, ilc_trial_len: int | None = None,
                   source_name: str = "<preset>", source_sha256: str = "",
                   units=None) -> tuple:
    """``({file name: text}, GainsLayout)`` of the three firmware files, computed without
    writing anything.

    Parameters
    ----------
    ps : ParamSet
        The parameter set.
    prefix : str
        File and identifier prefix (a C identifier, docs/formats.md#prefix).
    ilc_trial_len : int, optional
        ILC trial length in samples, overriding the set's (:func:`.header.gains_layout`).
    source_name : str
        Name of the params file the set came from, for the header comment.
    source_sha256 : str
        Its sha256 (empty: none).
    units : (output unit, input unit), optional
        As in :func:`.header.render_gains_header`.

    Raises ValueError for a set the firmware cannot take (see :func:`.header.gains_layout`) or
    a prefix that is not a C identifier.
    """
    _ident(prefix)
    layout = gains_layout(ps, ilc_trial_len)
    warn = caveats(effective_params(ps))
    files = {f"{prefix}_gains.h": render_gains_header(layout, source_name=source_name,
                                                      source_sha256=source_sha256, units=units,
                                                      caveats=warn, prefix=prefix)}
    for name in C_SOURCES:
        files[_rename(name, prefix)] = _rename(shipped_source(name), prefix)
    return files, layout


def export_c(params, c_dir, prefix: str = "fsm", *, ilc_trial_len: int | None = None) -> list:
    """Write ``<prefix>_gains.h``, ``<prefix>_ctrl.h``, ``<prefix>_ctrl.c`` into ``c_dir``.

    Parameters
    ----------
    params : ParamSet, preset name (``paper:improved-adrc-ilc``) or path of a params.json
    c_dir : path
        Output directory (created if missing). The files are written only after everything
        was computed, all or nothing (:func:`fsmtune._io.write_files`: a failure leaves the
        directory as it was).
    prefix : str
        File and identifier prefix (a C identifier).
    ilc_trial_len : int, optional
        ILC trial length in samples when the set's ``ilc_trial_len`` is 0 ("the scenario's
        trial"); it overrides the set's value when given.

    Returns
    -------
    list of pathlib.Path
        The written files, header first.

    Raises
    ------
    AcceptanceError
        (exit 3) the params.json is non-finite or records a failed validation.
    InputError
        (exit 2) not a parameter set, or one the firmware cannot take (e.g. ILC without a
        trial length).
    """
    return list(export_files(params, c_dir, prefix, ilc_trial_len=ilc_trial_len).paths)


def export_files(params, c_dir, prefix: str = "fsm", *, ilc_trial_len: int | None = None,
                 units=None) -> ExportResult:
    """:func:`export_c` returning an :class:`ExportResult` (paths and layout)."""
    from .._io import sha256_file
    from ..errors import AcceptanceError, InputError
    from .params_io import load_params_document

    if isinstance(params, ParamSet):
        ps, path = params, None
    else:
        ps, _doc, path = load_params_document(params)
    try:
        files, layout = render_c_files(
            ps, prefix, ilc_trial_len=ilc_trial_len,
            source_name=path.name if path else (str(params) if not isinstance(params, ParamSet) else "<ParamSet>"),
            source_sha256=sha256_file(path) if path else "", units=units)
    except NonFiniteGain as exc:
        raise AcceptanceError(f"{path or params}: refusing to export: {exc}",
                              payload={"file": str(path or params), "reasons": [str(exc)]}) from None
    except ValueError as exc:
        raise InputError(path if path else str(params), str(exc)) from None
    from .._io import write_files

    out = Path(c_dir)
    paths = tuple(write_files({out / name: text for name, text in files.items()}))
    return ExportResult(paths, layout)
