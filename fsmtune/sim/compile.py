"""Compiled CasADi functions with a persistent on-disk cache.

A tuning problem's cost, its gradient and its per-scenario mean squares are CasADi functions of
the free gains whose whole graph — controller, plant, scenario data — is fixed once the problem
is built. :func:`compiled` generates C for them (``CodeGenerator``), compiles that once with the
system C compiler into a shared library and loads it with ``casadi.external``: one compiler run
instead of one per JIT-compiled sub-function, and faster calls.

The library is kept in a cache folder, keyed by the SHA-256 of the serialised functions (their
whole expression graphs, constants included), the CasADi version and the compiler flags, so a
structurally identical problem — the next run, another process, another worker of a batch on the
same machine — loads it instead of compiling. Writes are atomic (temporary file, then rename), so
concurrent processes at worst compile the same library twice and never load a partial one.

Folder: ``$FSMTUNE_CACHE_DIR``, else ``$XDG_CACHE_HOME/fsmtune``, else ``~/.cache/fsmtune``;
when that cannot be written, a private temporary folder removed at exit. Without a C compiler the
functions are returned uncompiled (CasADi's virtual machine: correct, several times slower).
"""
from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

__all__ = ["compiled", "cache_dir", "CC_FLAGS"]

#: compiler flags of the cached libraries (part of the cache key)
CC_FLAGS = ("-O2", "-shared", "-fPIC")

_TMP = None


def _private_dir() -> Path:
    global _TMP
    if _TMP is None:
        import atexit

        _TMP = tempfile.mkdtemp(prefix="fsmtune-cache-")
        atexit.register(shutil.rmtree, _TMP, True)
    return Path(_TMP)


def cache_dir() -> Path:
    """The folder of the compiled-function cache (created if needed; see the module docstring)."""
    env = os.environ.get("FSMTUNE_CACHE_DIR")
    if env:
        base = Path(env)
    else:
        xdg = os.environ.get("XDG_CACHE_HOME")
        base = (Path(xdg) if xdg else Path.home() / ".cache") / "fsmtune"
    d = base / "compiled"
    try:
        d.mkdir(parents=True, exist_ok=True)
        probe = d / f".probe-{os.getpid()}"
        probe.write_bytes(b"")
        probe.unlink()
        return d
    except OSError:
        return _private_dir()


def _compiler():
    for cc in (os.environ.get("CC"), "gcc", "cc", "clang"):
        if cc and shutil.which(cc):
            return cc
    return None


def compiled(functions, name: str = "fsmtune_fn"):
    """``functions`` (a list of ``casadi.Function``) compiled to one shared library, cached.

    Parameters
    ----------
    functions : sequence of casadi.Function
        Functions with distinct names; they are returned in the same order, each as a
        ``casadi.external`` of the library (same inputs and outputs).
    name : str
        Stem of the generated C file (informative).

    Returns
    -------
    list of casadi.Function
        The compiled functions, or ``functions`` unchanged when no C compiler is found or the
        compile fails (the reason is not fatal: the uncompiled functions compute the same).
    """
    import casadi as ca

    functions = list(functions)
    cc = _compiler()
    if cc is None:
        return functions
    h = hashlib.sha256()
    h.update(f"casadi {ca.__version__} {cc} {' '.join(CC_FLAGS)}".encode())
    for f in functions:
        h.update(f.name().encode())
        h.update(f.serialize().encode())
    key = h.hexdigest()[:32]
    d = cache_dir()
    lib = d / f"{name}-{key}.so"
    if not lib.exists():
        work = Path(tempfile.mkdtemp(prefix="fsmtune-cg-", dir=d))
        try:
            cg = ca.CodeGenerator(f"{name}.c", {"with_header": False})
            for f in functions:
                cg.add(f)
            cg.generate(str(work) + os.sep)
            tmp = work / f"{name}.so"
            res = subprocess.run([cc, *CC_FLAGS, str(work / f"{name}.c"), "-o", str(tmp), "-lm"],
                                 capture_output=True, text=True)
            if res.returncode != 0:
                return functions
            os.replace(tmp, lib)
        finally:
            shutil.rmtree(work, ignore_errors=True)
    return [ca.external(f.name(), str(lib)) for f in functions]
