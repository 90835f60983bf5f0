"""Option checks shared by the subcommands: argparse ``type=`` functions that validate a
numeric option through :mod:`fsmtune.validate` (so the message names the option and the
allowed range, exit 2), the C prefix rule, and the check of every output path before any
computation (docs/cli.md#output-files).
"""
from __future__ import annotations

import argparse
import os
import re

__all__ = ["number", "integer", "c_prefix", "check_outputs", "PREFIX_RE"]

#: A C identifier prefix (docs/formats.md#prefix): at most 64 characters.
PREFIX_RE = re.compile(r"[A-Za-z_][A-Za-z0-9_]{0,63}")


def number(*, lo=None, hi=None, lo_open=False, hi_open=False, limit=None):
    """An argparse ``type=`` that reads a finite float in ``[lo, hi]``.

    Parameters
    ----------
    lo, hi : float, optional
        Bounds (``None``: none); ``limit`` gives them from :data:`fsmtune.validate.LIMITS`.
    lo_open, hi_open : bool
        Exclude the bound itself.
    limit : str, optional
        A key of :data:`fsmtune.validate.LIMITS` supplying ``lo`` and ``hi``.
    """
    from .. import validate
    from ..errors import InputError

    if limit is not None:
        lo, hi = validate.LIMITS[limit]

    def parse(text):
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
        try:
            return validate.number(v, lo=lo, hi=hi, lo_open=lo_open, hi_open=hi_open)
        except InputError as exc:
            raise argparse.ArgumentTypeError(exc.message) from None

    parse.__name__ = "number"
    return parse


def integer(*, lo=None, hi=None, limit=None):
    """An argparse ``type=`` that reads an integer in ``[lo, hi]``.

    Parameters
    ----------
    lo, hi : int, optional
        Bounds (``None``: none); ``limit`` gives them from :data:`fsmtune.validate.LIMITS`.
    limit : str, optional
        A key of :data:`fsmtune.validate.LIMITS` supplying ``lo`` and ``hi``.
    """
    from .. import validate
    from ..errors import InputError

    if limit is not None:
        lo, hi = validate.LIMITS[limit]

    def parse(text):
        try:
            v = int(text, 10)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
        try:
            return validate.integer(v, lo=lo, hi=hi)
        except InputError as exc:
            raise argparse.ArgumentTypeError(exc.message) from None

    parse.__name__ = "integer"
    return parse


def c_prefix(text: str) -> str:
    """An argparse ``type=`` for ``--prefix``: a C identifier of at most 64 characters.

    Parameters
    ----------
    text : str
        The option's value.
    """
    if not PREFIX_RE.fullmatch(text):
        shown = text if len(text) <= 40 else text[:37] + "..."
        raise argparse.ArgumentTypeError(
            f"{shown!r} is not a C identifier of at most 64 characters ([A-Za-z_][A-Za-z0-9_]*)")
    return text


def check_outputs(outputs, inputs=()) -> None:
    """Check every output of a command before it computes anything
    (:func:`fsmtune._io.check_output_path`), and that no two outputs are the same file.

    Parameters
    ----------
    outputs : iterable of (str, str or Path or None, bool)
        ``(option, path, is a directory)``; a ``None`` path (option not given) is skipped.
    inputs : iterable of str or Path or None
        The command's input files (a preset name or ``None`` is skipped).
    """
    from .._io import check_output_path
    from ..errors import InputError

    inputs = [i for i in inputs if i is not None]
    seen = {}
    for option, path, is_dir in outputs:
        if path is None:
            continue
        check_output_path(path, option, directory=is_dir, inputs=inputs)
        key = os.path.realpath(os.fspath(path))
        if key in seen:
            raise InputError(path, f"{option}: the same file as {seen[key]}")
        seen[key] = option
