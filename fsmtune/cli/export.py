"""``fsmtune export params.json --c-dir DIR [--prefix fsm] [--toml FILE] [--ilc-trial-len N] [--json]``.

Writes ``<prefix>_gains.h`` (generated), ``<prefix>_ctrl.h`` and ``<prefix>_ctrl.c`` (shipped) and,
with ``--toml``, a TOML copy of the parameter set, all or nothing (every file to a temporary
beside it, then all renamed; a failure restores the old ones). Exit 3 (nothing written) for a
set that is non-finite or whose params.json records a failed validation; exit 2 for bad input,
including an output path that cannot be written (checked before anything is computed).
"""
from __future__ import annotations

import sys

__all__ = ["add_arguments", "run"]


def add_arguments(parser):
    from ..validate import LIMITS
    from ._options import c_prefix, integer

    parser.add_argument("params", help="params.json, or a preset (paper:improved-adrc, paper:improved-adrc-ilc)")
    parser.add_argument("--c-dir", metavar="DIR", help="directory for the C files")
    parser.add_argument("--prefix", default="fsm", type=c_prefix, help="file and identifier prefix (default fsm)")
    parser.add_argument("--toml", metavar="FILE", help="also write the parameter set as TOML")
    parser.add_argument("--ilc-trial-len", type=integer(lo=1, hi=LIMITS["ilc_trial_len"][1]), metavar="N",
                        help="ILC trial length in samples (needed when the set has ilc_trial_len = 0)")
    parser.add_argument("--json", action="store_true", help="print one JSON document to stdout")


def _outputs(args) -> list:
    """``(option, path, is a directory)`` of every output, the C files named one by one so
    that an existing directory in the place of one of them is refused too."""
    from pathlib import Path

    from ..export.firmware import C_SOURCES, _rename

    outs = []
    if args.c_dir is not None:
        outs.append(("--c-dir", args.c_dir, True))
        if args.c_dir != "":
            for name in (f"{args.prefix}_gains.h", *(_rename(n, args.prefix) for n in C_SOURCES)):
                outs.append(("--c-dir", Path(args.c_dir) / name, False))
    if args.toml is not None:
        outs.append(("--toml", args.toml, False))
    return outs


def run(args) -> int:
    import hashlib
    from pathlib import Path

    from .._io import dumps_json, sha256_file, write_files
    from ..errors import AcceptanceError, InputError
    from ..export.firmware import render_c_files
    from ..export.header import NonFiniteGain
    from ..export.params_io import load_params_document, params_to_toml
    from ._options import check_outputs

    if args.c_dir is None and args.toml is None:
        raise InputError(None, "nothing to write: give --c-dir DIR and/or --toml FILE")
    check_outputs(_outputs(args), [args.params])
    ps, doc, path = load_params_document(args.params)  # exit 3 on a failed/non-finite set
    src_name = path.name if path else str(args.params)
    src_sha = sha256_file(path) if path else ""
    outputs = {}
    layout = None
    if args.c_dir is not None:
        try:
            files, layout = render_c_files(ps, args.prefix, ilc_trial_len=args.ilc_trial_len,
                                           source_name=src_name, source_sha256=src_sha)
        except NonFiniteGain as exc:
            raise AcceptanceError(f"{src_name}: refusing to export: {exc}",
                                  payload={"file": src_name, "reasons": [str(exc)]}) from None
        except ValueError as exc:
            raise InputError(path or args.params, str(exc)) from None
        for name, text in files.items():
            outputs[Path(args.c_dir) / name] = text.encode("utf-8")
    if args.toml is not None:
        text = params_to_toml(doc, f"{src_name}" + (f", sha256 {src_sha}" if src_sha else ""))
        outputs[Path(args.toml)] = text.encode("utf-8")
    # everything computed: write all of it or none of it
    written = write_files(outputs)
    summary = {"schema": "fsmtune.export/1", "controller": ps.controller,
               "ilc_trial_len": layout.ilc_trial_len if layout else None, "source": src_name,
               "files": [{"path": str(p), "sha256": hashlib.sha256(outputs[p]).hexdigest()}
                         for p in written]}
    print(f"fsmtune export: {ps.controller} from {src_name} -> "
          + ", ".join(str(p) for p in written), file=sys.stderr)
    if args.json:
        sys.stdout.write(dumps_json(summary))
    return 0
