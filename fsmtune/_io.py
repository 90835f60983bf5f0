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
           "dumps_json", "sha256_file", "source_info", "read_json", "check_output_path",
           "write_files", "replace_dir"]

#: Longest file name component and whole path (bytes) accepted for an output; the common
#: limits of Linux file systems (NAME_MAX, PATH_MAX).
NAME_MAX = 255
PATH_MAX = 4096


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


# ------------------------------------------------------------------ output paths, all-or-nothing

def _shown(path: str) -> str:
    """``path`` short enough for a one-line message."""
    return path if len(path) <= 120 else f"{path[:50]}...{path[-50:]}"


def _first_existing(p: Path) -> Path:
    while not (p.exists() or p.is_symlink()) and p != p.parent:
        p = p.parent
    return p


def check_output_path(path, option: str, *, directory: bool = False, inputs=()) -> Path:
    """Check, before any computation, that ``path`` can be written as the output ``option``.

    The path must be non-empty, have no component longer than :data:`NAME_MAX` bytes and be
    shorter than :data:`PATH_MAX` bytes; the nearest existing ancestor must be a writable
    directory; an existing file output must be a regular file (not a directory, a device or a
    FIFO), an existing directory output a writable directory; and the output must not be one of
    ``inputs`` (docs/cli.md#output-files).

    Parameters
    ----------
    path : str or Path
        The output as given on the command line.
    option : str
        The option that named it (``--out``, ``--plot``, ...), for the message.
    directory : bool
        ``True`` when the output is a directory (created if missing), ``False`` for a file.
    inputs : iterable of str or Path
        The command's input files; an output that is one of them (the same file, through any
        path or link) is refused.

    Returns
    -------
    pathlib.Path
        ``path``.

    Raises
    ------
    InputError
        Naming ``path`` and ``option`` (exit 2).
    """
    from .errors import InputError

    s = os.fspath(path) if path is not None else ""
    if s == "":
        raise InputError(None, f"{option}: empty path")
    shown = _shown(s)
    if "\0" in s:
        raise InputError(shown, f"{option}: the path holds a NUL character")
    raw = os.fsencode(s)
    if any(len(part) > NAME_MAX for part in raw.split(b"/")):
        raise InputError(shown, f"{option}: a name in the path is longer than {NAME_MAX} bytes")
    if len(os.fsencode(os.path.abspath(s))) >= PATH_MAX:
        raise InputError(shown, f"{option}: the path is longer than {PATH_MAX - 1} bytes")
    p = Path(s)
    if not directory and (s.endswith(os.sep) or os.path.basename(s) in (".", "..")):
        raise InputError(shown, f"{option}: names a directory, not a file")
    try:
        if p.exists():
            if directory:
                if not p.is_dir():
                    raise InputError(shown, f"{option}: exists and is not a directory")
                if not os.access(p, os.W_OK | os.X_OK):
                    raise InputError(shown, f"{option}: directory is not writable")
            else:
                if p.is_dir():
                    raise InputError(shown, f"{option}: is an existing directory, not a file name")
                if not p.is_file():
                    raise InputError(shown, f"{option}: exists and is not a regular file")
        anc = _first_existing(Path(os.path.abspath(s)).parent)
        if not anc.is_dir():
            raise InputError(shown, f"{option}: {_shown(str(anc))} is not a directory")
        if not os.access(anc, os.W_OK | os.X_OK):
            raise InputError(shown, f"{option}: cannot write in {_shown(str(anc))} (permission denied)")
        for inp in inputs:
            if inp is None or not Path(inp).is_file():
                continue
            if p.exists() and os.path.samefile(p, inp) or p.resolve() == Path(inp).resolve():
                raise InputError(shown, f"{option}: is the input file {_shown(str(inp))}; "
                                        "it would be overwritten")
    except OSError as exc:  # e.g. a loop of links, a name the file system refuses
        raise InputError(shown, f"{option}: {exc.strerror or exc}") from None
    return p


def _mkdirs(d: Path, created: list) -> None:
    """``d`` and its missing parents; the ones made are appended to ``created`` (outermost
    first) so that a rollback can remove them."""
    missing = []
    q = d
    while not q.exists():
        missing.append(q)
        q = q.parent
    for q in reversed(missing):
        q.mkdir()
        created.append(q)


def _umask() -> int:
    umask = os.umask(0)
    os.umask(umask)
    return umask


def _remove_created(created) -> None:
    """Remove the directories a failed write created (deepest first; a non-empty one stays)."""
    for d in reversed(created):
        try:
            d.rmdir()
        except OSError:
            pass


def write_files(files) -> list:
    """Write several files all or nothing: each to a temporary file beside it, then all renamed
    into place; when any step fails the files written so far are restored to what they were
    (and the directories made for them removed), so no mixture of old and new is left behind.

    Parameters
    ----------
    files : mapping or iterable of (str or Path, bytes or str)
        Destination path and content (``str`` is written as UTF-8), in the order written.

    Returns
    -------
    list of pathlib.Path
        The destinations.

    Raises
    ------
    InputError
        A file that cannot be written (naming it); nothing is changed then.
    """
    from .errors import InputError

    items = [(Path(p), d.encode("utf-8") if isinstance(d, str) else bytes(d))
             for p, d in (files.items() if hasattr(files, "items") else files)]
    created, staged, done = [], [], []  # made dirs; (tmp, dest); (dest, backup or None)
    mode = 0o666 & ~_umask()
    current = None
    try:
        for dest, data in items:
            current = dest
            _mkdirs(dest.parent, created)
            fd, tmp = tempfile.mkstemp(prefix=f".{dest.name[:200]}.", suffix=".tmp", dir=dest.parent)
            staged.append((tmp, dest))
            with os.fdopen(fd, "wb") as fh:
                fh.write(data)
            os.chmod(tmp, mode)
        for tmp, dest in staged:
            current = dest
            backup = None
            if dest.exists() or dest.is_symlink():
                if dest.is_dir() and not dest.is_symlink():
                    raise IsADirectoryError(21, "is a directory", str(dest))
                backup = f"{tmp}.old"
                os.link(dest, backup, follow_symlinks=False)
            os.replace(tmp, dest)
            done.append((dest, backup))
    except BaseException as exc:
        for dest, backup in reversed(done):
            try:
                if backup is None:
                    os.unlink(dest)
                else:
                    os.replace(backup, dest)
            except OSError:
                pass
        for tmp, _dest in staged:
            for junk in (tmp, f"{tmp}.old"):
                try:
                    os.unlink(junk)
                except OSError:
                    pass
        _remove_created(created)
        if isinstance(exc, OSError):
            raise InputError(_shown(str(current)), f"cannot write: {exc.strerror or exc}") from None
        raise
    for _dest, backup in done:
        if backup is not None:
            try:
                os.unlink(backup)
            except OSError:
                pass
    return [dest for dest, _ in items]


def replace_dir(out_dir, files) -> Path:
    """Replace the directory ``out_dir`` as a whole by one holding ``files``: built in a
    temporary sibling directory, then renamed into place (the old one removed after), so the
    folder holds either its old content or the complete new one, never a mixture.

    Parameters
    ----------
    out_dir : str or Path
        The directory (created with its parents; an existing one is replaced, with everything
        in it).
    files : iterable of (str, bytes)
        Paths relative to ``out_dir`` (no ``..``, not absolute) and their content.

    Returns
    -------
    pathlib.Path
        ``out_dir``.

    Raises
    ------
    ValueError
        A file path that is absolute, empty or leaves ``out_dir``; nothing is written.
    InputError
        The directory cannot be written (naming it); the old one is left as it was.
    """
    import shutil

    from .errors import InputError

    items = []
    for name, blob in files:
        rel = Path(name)
        if rel.is_absolute() or ".." in rel.parts or not rel.parts:
            raise ValueError(f"file {name!r} is not a path inside the directory")
        items.append((rel, blob))
    out = Path(out_dir)
    target = Path(os.path.realpath(out)) if out.is_symlink() else Path(os.path.abspath(out))
    created = []
    tmp = None
    try:
        _mkdirs(target.parent, created)
        tmp = Path(tempfile.mkdtemp(prefix=f".{target.name[:200]}.", suffix=".new", dir=target.parent))
        for rel, blob in items:
            dest = tmp / rel
            dest.parent.mkdir(parents=True, exist_ok=True)
            dest.write_bytes(blob)
        mode = 0o777 & ~_umask()
        for d in [tmp, *(p for p in tmp.rglob("*") if p.is_dir())]:
            os.chmod(d, mode)
        if target.exists():
            if not target.is_dir():
                raise NotADirectoryError(20, "not a directory", str(target))
            old = Path(f"{tmp}.old")
            os.rename(target, old)
            try:
                os.rename(tmp, target)
            except BaseException:
                os.rename(old, target)
                raise
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.rename(tmp, target)
    except BaseException as exc:
        if tmp is not None and tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
        _remove_created(created)
        if isinstance(exc, OSError):
            raise InputError(_shown(str(out)), f"cannot write the directory: {exc.strerror or exc}") from None
        raise
    return out
