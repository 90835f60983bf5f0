"""Exceptions that the CLI turns into one-line messages and exit codes
(docs/cli.md#exit-statuses)."""
from __future__ import annotations

__all__ = ["FsmtuneError", "InputError", "AcceptanceError"]


class FsmtuneError(Exception):
    """Base class; ``exit_code`` is what the CLI returns."""

    exit_code = 2


class InputError(FsmtuneError):
    """Bad input (exit 2). The message names the file and, where it applies, row and column.

    ``row`` is the 1-based line number in the file; ``column`` is a header name or 1-based index.
    """

    exit_code = 2

    def __init__(self, path, message: str, row: int | None = None, column=None):
        self.path = str(path) if path is not None else None
        self.row = row
        self.column = column
        self.message = message
        where = self.path or "<input>"
        if row is not None:
            where += f", row {row}"
        if column is not None:
            where += f", column {column!r}" if isinstance(column, str) else f", column {column}"
        super().__init__(f"{where}: {message}")


class AcceptanceError(FsmtuneError):
    """A fit or tuning run that did not meet its own acceptance test (exit 3).

    ``payload`` is the JSON-ready result that says why; the CLI still prints it with ``--json``.
    """

    exit_code = 3

    def __init__(self, message: str, payload: dict | None = None):
        self.payload = payload
        super().__init__(message)
