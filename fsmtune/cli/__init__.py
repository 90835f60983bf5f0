"""Command-line entry point. Each subcommand lives in its own module with
``add_arguments(parser)`` and ``run(args) -> int``; this module only parses and maps errors to
exit codes (docs/cli.md#exit-statuses: 0 ok, 2 bad usage/input, 3 acceptance test failed)."""
from __future__ import annotations

import argparse
import importlib
import sys

from .. import __version__

__all__ = ["main", "COMMANDS"]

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


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, exit 2 (argparse's default prints usage too)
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


def main(argv=None) -> int:
    from ..errors import FsmtuneError

    if argv is not None:
        sys.argv = [sys.argv[0], *argv]
    args = build_parser().parse_args(sys.argv[1:])
    if getattr(args, "_unavailable", None):
        print(f"fsmtune {args._unavailable}: not available in this version", file=sys.stderr)
        return 2
    try:
        return int(args._run(args) or 0)
    except FsmtuneError as exc:
        payload = getattr(exc, "payload", None)
        if payload is not None and getattr(args, "json", False):
            from .._io import dumps_json

            sys.stdout.write(dumps_json(payload))
        print(f"fsmtune {args.command}: {exc}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        print("fsmtune: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
