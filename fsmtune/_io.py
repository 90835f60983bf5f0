"""Small shared I/O helpers: atomic writes, JSON with schema/version, file hashes."""
from __future__ import annotations

import hashlib
import json
import math
import os
import tempfile
from pathlib import Path

from . import __version__

__all__ = ["atomic_write_text", "atomic_write_bytes", "write_json", "to_jsonable",
           "dumps_json", "sha256_file", "source_info", "read_json"]


def atomic_write_bytes(path, data: bytes) -> Path:
    """Write ``data`` to ``path`` via a temporary file in the same directory, then rename.

    A failed run therefore never leaves a partial file behind (docs/formats.md#conventions).
    Missing parent directories are created; the file gets the permissions a plain ``open()``
    would give it (``0o666`` minus the umask).

    Parameters
    ----------
    path : str or Path
        Destination file; replaced if it exists.
    data : bytes
        The complete file content.

    Returns
    -------
    pathlib.Path
        ``path``.
    """
    path = Path(path)
    if path.parent and not path.parent.exists():
        path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent or ".")
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
        # mkstemp creates 0600; give the file the permissions a plain open() would (umask)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise
    return path


def atomic_write_text(path, text: str) -> Path:
    """:func:`atomic_write_bytes` of ``text`` encoded as UTF-8 to ``path``; returns the path."""
    return atomic_write_bytes(path, text.encode("utf-8"))


def to_jsonable(obj):
    """Convert ``obj`` to plain JSON types, recursively.

    Objects with a ``to_dict()`` method are replaced by its result, dict keys become strings,
    tuples and numpy arrays become lists, numpy scalars become ``bool``/``int``/``float``.
    Non-finite floats become ``None`` (JSON has no NaN); callers that must refuse them check
    first. Anything else is returned unchanged.
    """
    try:
        import numpy as np
    except ImportError:  # pragma: no cover
        np = None
    if hasattr(obj, "to_dict") and not isinstance(obj, type):
        return to_jsonable(obj.to_dict())
    if isinstance(obj, dict):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_jsonable(v) for v in obj]
    if np is not None:
        if isinstance(obj, np.ndarray):
            return [to_jsonable(v) for v in obj.tolist()]
        if isinstance(obj, np.bool_):
            return bool(obj)
        if isinstance(obj, np.integer):
            return int(obj)
        if isinstance(obj, np.floating):
            obj = float(obj)
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    return obj


def dumps_json(obj, indent: int | None = 2) -> str:
    """JSON text of :func:`to_jsonable` of ``obj``, with a final newline.

    ``indent`` is passed to :func:`json.dumps` (``None``: one line). A value JSON cannot hold
    (e.g. a complex number or a set) raises ``TypeError``.
    """
    return json.dumps(to_jsonable(obj), indent=indent, allow_nan=False) + "\n"


def write_json(path, obj) -> Path:
    """Write :func:`dumps_json` of ``obj`` atomically to ``path``; returns the path."""
    return atomic_write_text(path, dumps_json(obj))


def read_json(path) -> dict:
    """Read the JSON file ``path``, which must hold an object.

    A missing or unreadable file, invalid JSON (with its line and column) or a top level that
    is not an object is an :class:`~fsmtune.errors.InputError` naming the file.
    """
    from .errors import InputError

    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise InputError(p, "file not found") from None
    except (UnicodeDecodeError, IsADirectoryError, PermissionError) as exc:
        raise InputError(p, f"cannot read as text ({type(exc).__name__})") from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise InputError(p, f"invalid JSON: {exc.msg}", row=exc.lineno, column=exc.colno) from None
    if not isinstance(data, dict):
        raise InputError(p, "expected a JSON object at top level")
    return data


def sha256_file(path) -> str:
    """Hex SHA-256 digest of the bytes of the file ``path``."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 16), b""):
            h.update(chunk)
    return h.hexdigest()


def source_info(path) -> dict:
    """The ``source`` block of output files for the file ``path``: its name and sha256."""
    return {"file": Path(path).name, "sha256": sha256_file(path)}


def header(schema: str) -> dict:
    """The keys every fsmtune JSON file starts with."""
    return {"schema": schema, "version": __version__}
