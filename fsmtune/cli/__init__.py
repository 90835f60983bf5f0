"""Command-line entry point. Each subcommand lives in its own module with
``add_arguments(parser)`` and ``run(args) -> int``; this module only parses and maps errors to
exit codes (docs/cli.md#exit-statuses: 0 ok, 2 bad usage/input, 3 acceptance test failed).

While a command runs, Python and numpy warnings are silenced (the user sees one summary or one
error line, never library noise), and the numeric failures a hostile input can still provoke
deep in a library (:data:`LAST_RESORT`) become the one-line exit 2 naming the command's input.
With ``--json`` every failure prints a document on stdout (docs/cli.md#error-document).
"""
from __future__ import annotations

import argparse
import importlib
import os
import sys

from .. import __version__

__all__ = ["main", "COMMANDS", "ERROR_SCHEMA", "error_document"]

ERROR_SCHEMA = "fsmtune.error/1"

#: which argument names each command's main input file (for the last-resort message)
_INPUT_ARG = {"identify": "frf", "hysteresis": "log", "simulate": "params", "tune": "plant",
              "export": "params", "run": "frf"}

#: subcommand -> (module, one-line help). Modules are imported lazily: only the one you run.
COMMANDS = {
    "identify": ("fsmtune.cli.identify", "fit k, wn, zeta and delay to an FRF log"),
    "hysteresis": ("fsmtune.cli.hysteresis", "hysteresis loop metrics and models"),
    "simulate": ("fsmtune.cli.simulate", "closed-loop metrics for a parameter set"),
    "tune": ("fsmtune.cli.tune", "tune a controller over simulated closed loops"),
    "export": ("fsmtune.cli.export", "write firmware C for a parameter set"),
    "run": ("fsmtune.cli.run", "the whole pipeline with a report"),
    "demo": ("fsmtune.cli.demo", "the whole pipeline on the bundled example logs"),
}


def error_document(command, message: str, exit_code: int = 2, file=None, row=None,
                   column=None) -> dict:
    """The ``fsmtune.error/1`` document ``--json`` prints on stdout for a failed command.

    Parameters
    ----------
    command : str or None
        The subcommand (``None`` when it could not be parsed).
    message : str
        What is wrong (without the file, row and column).
    exit_code : int
        The command's exit status (2, or 3 for a failed acceptance test).
    file : str, optional
        The file the error is in (``None``: an option or the command line).
    row : int, optional
        1-based line number in ``file``.
    column : str or int, optional
        Header name or 1-based column index in ``file``.
    """
    return {"schema": ERROR_SCHEMA, "version": __version__, "command": command,
            "exit_code": exit_code, "message": message, "file": file, "row": row,
            "column": column}


def _print_json(doc) -> None:
    from .._io import dumps_json

    sys.stdout.write(dumps_json(doc))
    sys.stdout.flush()


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, exit 2 (argparse's default prints usage too)
        if "--json" in sys.argv[1:]:
            parts = self.prog.split()
            _print_json(error_document(parts[1] if len(parts) > 1 else None, message))
        self.exit(2, f"{self.prog}: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="fsmtune", description="Identify, tune and export fast-steering-mirror loops.")
    parser.add_argument("--version", action="version", version=f"fsmtune {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True
    argv = sys.argv[1:]
    # Build the full argument set only for the command being run, so that its start-up pays
    # for its own imports alone; the other subcommands are listed without importing them.
    chosen = next((a for a in argv if a in COMMANDS), None)
    for name, (modname, help_) in COMMANDS.items():
        p = sub.add_parser(name, help=help_, description=help_)
        if name != chosen:
            continue
        try:
            mod = importlib.import_module(modname)
        except ModuleNotFoundError as exc:
            if exc.name != modname:
                raise
            p.set_defaults(_unavailable=name)
            continue
        mod.add_arguments(p)
        p.set_defaults(_run=mod.run)
    return parser


def _input_file(args):
    v = getattr(args, _INPUT_ARG.get(args.command, ""), None)
    if isinstance(v, (list, tuple)):
        v = v[0] if len(v) == 1 else None
    return None if v is None else str(v)


def _last_resort_message(exc) -> str:
    """One line for a numeric failure deep in a library."""
    if isinstance(exc, MemoryError):
        return "out of memory (the input is too large)"
    if isinstance(exc, RecursionError):
        return "input nested too deeply"
    text = " ".join(str(exc).split()) or type(exc).__name__
    return text if len(text) <= 300 else text[:297] + "..."


def _run_command(args) -> int:
    import numpy as np

    from ..errors import FsmtuneError, InputError

    #: failures of numerical libraries that mean "this input cannot be computed" (exit 2);
    #: any other exception is a defect and keeps its traceback
    last_resort = (ValueError, FloatingPointError, np.linalg.LinAlgError, OverflowError,
                   MemoryError, RecursionError)
    want_json = bool(getattr(args, "json", False))
    try:
        return int(args._run(args) or 0)
    except FsmtuneError as exc:
        if want_json and not getattr(exc, "json_printed", False):
            payload = getattr(exc, "payload", None)
            if isinstance(exc, InputError):
                doc = error_document(args.command, exc.message, exc.exit_code, exc.path,
                                     exc.row, exc.column)
            elif isinstance(payload, dict):
                doc = {**payload, "error": {"command": args.command, "exit_code": exc.exit_code,
                                            "message": str(exc)}}
            elif payload is not None:
                doc = payload
            else:
                doc = error_document(args.command, str(exc), exc.exit_code)
            _print_json(doc)
        print(_one_line(f"fsmtune {args.command}: {exc}"), file=sys.stderr)
        return exc.exit_code
    except last_resort as exc:
        what, where = _last_resort_message(exc), _input_file(args)
        if want_json:
            _print_json(error_document(args.command, what, 2, where))
        print(_one_line(f"fsmtune {args.command}: {where or '<input>'}: {what}"), file=sys.stderr)
        return 2


#: characters that end a line (str.splitlines): a key or value quoted from a hostile file
#: may hold them, and the error must stay one line
_LINE_BREAKS = {c: f"\\x{c:02x}" if c < 0x100 else f"\\u{c:04x}"
                for c in (0x0a, 0x0b, 0x0c, 0x0d, 0x1c, 0x1d, 0x1e, 0x85, 0x2028, 0x2029)}


def _one_line(msg: str) -> str:
    return msg.translate(_LINE_BREAKS)


def main(argv=None) -> int:
    """Run ``fsmtune`` with ``argv`` (default ``sys.argv[1:]``); returns the exit status.

    Parameters
    ----------
    argv : list of str, optional
        The arguments after the program name.
    """
    import warnings

    if argv is not None:
        sys.argv = [sys.argv[0], *argv]
    try:
        args = build_parser().parse_args(sys.argv[1:])
    except SystemExit as exc:  # usage error (already printed, one line), --help, --version
        return exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 2)
    if getattr(args, "_unavailable", None):
        msg = "not available in this version"
        if "--json" in sys.argv[1:]:
            _print_json(error_document(args._unavailable, msg))
        print(f"fsmtune {args._unavailable}: {msg}", file=sys.stderr)
        return 2
    import numpy as np

    # worker processes started by the command (process pools) inherit the silence
    saved = os.environ.get("PYTHONWARNINGS")
    os.environ["PYTHONWARNINGS"] = "ignore"
    try:
        with warnings.catch_warnings(), np.errstate(all="ignore"):
            warnings.simplefilter("ignore")
            return _run_command(args)
    except KeyboardInterrupt:
        print("fsmtune: interrupted", file=sys.stderr)
        return 130
    finally:
        if saved is None:
            os.environ.pop("PYTHONWARNINGS", None)
        else:
            os.environ["PYTHONWARNINGS"] = saved


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
