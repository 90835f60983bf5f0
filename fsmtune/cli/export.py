"""``fsmtune export params.json --c-dir DIR [--prefix fsm] [--toml FILE] [--ilc-trial-len N] [--json]``.

Writes ``<prefix>_gains.h`` (generated), ``<prefix>_ctrl.h`` and ``<prefix>_ctrl.c`` (shipped) and,
with ``--toml``, a TOML copy of the parameter set. Exit 3 (nothing written) for a set that is
non-finite or whose params.json records a failed validation; exit 2 for bad input.
"""
from __future__ import annotations

import sys

__all__ = ["add_arguments", "run"]


def add_arguments(parser):
    parser.add_argument("params", help="params.json, or a preset (paper:improved-adrc, paper:improved-adrc-ilc)")
    parser.add_argument("--c-dir", metavar="DIR", help="directory for the C files")
    parser.add_argument("--prefix", default="fsm", help="file and identifier prefix (default fsm)")
    parser.add_argument("--toml", metavar="FILE", help="also write the parameter set as TOML")
    parser.add_argument("--ilc-trial-len", type=int, metavar="N",
                        help="ILC trial length in samples (needed when the set has ilc_trial_len = 0)")
    parser.add_argument("--json", action="store_true", help="print one JSON document to stdout")


def run(args) -> int:
    from .._io import dumps_json, sha256_file
    from ..errors import InputError
    from ..export.firmware import render_c_files
    from ..export.header import NonFiniteGain, _ident
    from ..export.params_io import load_params_document, params_to_toml

    if not args.c_dir and not args.toml:
        raise InputError(None, "nothing to write: give --c-dir DIR and/or --toml FILE")
    try:
        _ident(args.prefix)
    except ValueError as exc:
        raise InputError(None, f"--prefix: {exc}") from None
    if args.ilc_trial_len is not None and args.ilc_trial_len <= 0:
        raise InputError(None, "--ilc-trial-len must be a positive number of samples")
    ps, doc, path = load_params_document(args.params)  # exit 3 on a failed/non-finite set
    src_name = path.name if path else str(args.params)
    src_sha = sha256_file(path) if path else ""
    outputs = {}
    layout = None
    if args.c_dir:
        from ..errors import AcceptanceError

        try:
            files, layout = render_c_files(ps, args.prefix, ilc_trial_len=args.ilc_trial_len,
                                           source_name=src_name, source_sha256=src_sha)
        except NonFiniteGain as exc:
            raise AcceptanceError(f"{src_name}: refusing to export: {exc}",
                                  payload={"file": src_name, "reasons": [str(exc)]}) from None
        except ValueError as exc:
            raise InputError(path or args.params, str(exc)) from None
        from pathlib import Path

        for name, text in files.items():
            outputs[Path(args.c_dir) / name] = text
    if args.toml:
        from pathlib import Path

        outputs[Path(args.toml)] = params_to_toml(doc, f"{src_name}" + (f", sha256 {src_sha}" if src_sha else ""))
    # everything computed: write (each file atomically)
    from .._io import atomic_write_text

    written = [atomic_write_text(p, text) for p, text in outputs.items()]
    summary = {"schema": "fsmtune.export/1", "controller": ps.controller,
               "ilc_trial_len": layout.ilc_trial_len if layout else None, "source": src_name,
               "files": [{"path": str(p), "sha256": sha256_file(p)} for p in written]}
    print(f"fsmtune export: {ps.controller} from {src_name} -> "
          + ", ".join(str(p) for p in written), file=sys.stderr)
    if args.json:
        sys.stdout.write(dumps_json(summary))
    return 0
