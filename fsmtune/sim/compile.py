"""Compiled CasADi functions with a persistent on-disk cache.

A tuning problem's cost, its gradient and its per-scenario mean squares are CasADi functions of
the free gains whose whole graph — controller, plant, scenario data — is fixed once the problem
is built. :func:`compiled` generates C for them (``CodeGenerator``), compiles that once with the
system C compiler into a shared library and loads it with ``casadi.external``: one compiler run
instead of one per JIT-compiled sub-function, and faster calls.

The library is kept in a cache folder, keyed by the SHA-256 of the serialised functions (their
whole expression graphs, constants included) or of their recipe (below), the CasADi version and
the compiler flags, so a
structurally identical problem — the next run, another process, another worker of a batch on the
same machine — loads it instead of compiling. Writes are atomic (temporary file, then rename), so
no process loads a partial library.

Building and serialising a problem's graph costs about a second, so a second index, keyed by the
problem's *recipe* (:func:`recipe_key`: the SHA-256 of everything the graph is made from — the
plant, controller set, scenarios, hysteresis model, free gains and options — and of fsmtune's own
source), names the library of that recipe; :func:`cached` loads it without building anything.
A process that builds a recipe holds the recipe's lock (:func:`building`), so the workers of a
tune that need the same functions at once build them once: the others wait and load.

Folder: ``$FSMTUNE_CACHE_DIR``, else ``$XDG_CACHE_HOME/fsmtune``, else ``~/.cache/fsmtune``;
when that cannot be written, a private temporary folder removed at exit. Without a C compiler the
functions are returned uncompiled (CasADi's virtual machine: correct, several times slower).
"""
from __future__ import annotations

import contextlib
import hashlib
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

__all__ = ["compiled", "cached", "building", "cached_or_compiled", "recipe_key", "cache_dir",
           "cache_is_private", "openmp_notes_hidden", "CC_FLAGS"]

#: compiler flags of the cached libraries (part of the cache key). ``-O1``: the generated loops
#: run as fast as with ``-O2`` (a 1.3 MB improved-adrc cost: 7.5 ms per cost and 42 ms per cost
#: and gradient either way) and compile in two thirds of the time (1.9 s instead of 2.9 s).
#: ``-fopenmp``: the runs of a scenario group (an OpenMP map, :mod:`fsmtune.sim.graph`) are
#: evaluated in parallel threads; a compiler without OpenMP builds the same code serially
CC_FLAGS = ("-O1", "-shared", "-fPIC", "-fopenmp")
#: threads of the parallel loops unless ``OMP_NUM_THREADS`` says otherwise: a scenario group
#: has a few runs, and a batch runs one tuner per core
OMP_THREADS_MAX = 2

_TMP = None
_OMP = None


def _openmp_runtime():
    """Load the OpenMP runtime once, globally, before the first library that may use it.

    Loaded by a library alone, it would be unloaded with it while its idle threads still run
    (a crash at exit). Its threads sleep when idle (``OMP_WAIT_POLICY=passive`` unless set):
    spinning would take the core from the other worker of a tune."""
    global _OMP
    if _OMP is None:
        import ctypes

        os.environ.setdefault("OMP_WAIT_POLICY", "passive")
        _OMP = False
        for name in ("libgomp.so.1", "libgomp.dylib", "libomp.dylib"):
            try:
                _OMP = ctypes.CDLL(name, mode=ctypes.RTLD_GLOBAL)
                break
            except OSError:
                continue
        if _OMP and "OMP_NUM_THREADS" not in os.environ:
            _OMP.omp_set_num_threads(max(1, min(OMP_THREADS_MAX, os.cpu_count() or 1)))
    return _OMP


class _DropOpenMPNotes:
    """A ``sys.stderr`` that passes everything but CasADi's lines about its own build lacking
    OpenMP (the generated C is what runs the OpenMP maps, compiled with it)."""

    def __init__(self, out):
        self._out, self._line = out, ""

    def write(self, s):
        self._line += s
        while "\n" in self._line:
            line, self._line = self._line.split("\n", 1)
            if "WITH_OPENMP" not in line:
                self._out.write(line + "\n")
        return len(s)

    def __getattr__(self, name):  # fileno, isatty, encoding, …: the real stream's
        return getattr(self._out, name)

    def flush(self):
        if self._line and "WITH_OPENMP" not in self._line:
            self._out.write(self._line)
        self._line = ""
        self._out.flush()


@contextlib.contextmanager
def openmp_notes_hidden():
    """Within: CasADi's warning that its evaluator runs an OpenMP map serially is dropped
    (printed at every construction of one, and of its derivatives); other output passes."""
    real = sys.stderr
    sys.stderr = _DropOpenMPNotes(real)
    try:
        yield
    finally:
        sys.stderr.flush()
        sys.stderr = real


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


def cache_is_private() -> bool:
    """The cache folder is this process's own temporary one (:func:`cache_dir` found no
    writable shared folder): what it compiles, no other process loads."""
    return _TMP is not None and cache_dir() == Path(_TMP)


def _compiler():
    for cc in (os.environ.get("CC"), "gcc", "cc", "clang"):
        if cc and shutil.which(cc):
            return cc
    return None


_SOURCE = None


def _source_digest() -> str:
    """SHA-256 of fsmtune's own source files (a recipe means another graph after any change)."""
    global _SOURCE
    if _SOURCE is None:
        root = Path(__file__).resolve().parent.parent
        h = hashlib.sha256()
        for f in sorted(root.rglob("*.py")):
            h.update(str(f.relative_to(root)).encode())
            h.update(f.read_bytes())
        _SOURCE = h.hexdigest()
    return _SOURCE


def _canon(obj, h) -> None:
    """Feed a canonical, exact text of ``obj`` into the hash ``h``: dataclasses by their fields,
    arrays by dtype, shape and bytes, floats by their shortest exact repr."""
    import dataclasses

    import numpy as np

    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        h.update(f"<{type(obj).__module__}.{type(obj).__qualname__}".encode())
        for f in dataclasses.fields(obj):
            h.update(f" {f.name}=".encode())
            _canon(getattr(obj, f.name), h)
        h.update(b">")
    elif isinstance(obj, np.ndarray):
        a = np.ascontiguousarray(obj)
        h.update(f"<array {a.dtype.str} {a.shape}>".encode())
        h.update(a.tobytes())
    elif isinstance(obj, dict) or hasattr(obj, "keys") and hasattr(obj, "items"):
        h.update(b"{")
        for k in sorted(obj, key=repr):
            _canon(k, h)
            h.update(b":")
            _canon(obj[k], h)
            h.update(b",")
        h.update(b"}")
    elif isinstance(obj, (list, tuple)):
        h.update(b"(" if isinstance(obj, tuple) else b"[")
        for v in obj:
            _canon(v, h)
            h.update(b",")
        h.update(b")")
    elif isinstance(obj, (str, bytes, int, float, bool, complex, np.generic)) or obj is None:
        h.update(f"{type(obj).__name__}:{obj!r}".encode())
    else:
        raise TypeError(f"no canonical form for {type(obj).__name__}")


def recipe_key(*parts) -> str:
    """The cache key of a graph made from ``parts`` (dataclasses, arrays, numbers, strings and
    containers of them), of fsmtune's source and of the CasADi version and compiler flags."""
    import casadi as ca

    h = hashlib.sha256()
    h.update(f"casadi {ca.__version__} {' '.join(CC_FLAGS)} {_source_digest()}".encode())
    for p in parts:
        _canon(p, h)
        h.update(b";")
    return h.hexdigest()[:32]


def cached(recipe: str, names):
    """The functions ``names`` of the library compiled for ``recipe`` (:func:`compiled` with
    ``recipe=``), loaded without building their graphs; ``None`` when there is none."""
    import casadi as ca

    if _compiler() is None:
        return None
    d = cache_dir()
    idx = d / f"recipe-{recipe}.txt"
    try:
        lib = d / idx.read_text().strip()
    except OSError:
        return None
    if lib.parent != d or not lib.is_file():
        return None
    _openmp_runtime()
    try:
        return [ca.external(n, str(lib)) for n in names]
    except RuntimeError:  # a library without these functions: build again
        return None


@contextlib.contextmanager
def building(recipe: str):
    """Within: this process holds the lock of ``recipe`` in the cache folder (an advisory
    ``flock``, released by the system when the process ends however it ends). Check
    :func:`cached` inside it, and build and :func:`compiled` only on a miss: a process that
    waited finds the library its peer compiled. Where there is no lock — no ``fcntl``
    (Windows), a folder whose file system refuses ``flock`` (some network file systems) — at
    worst two processes compile the same library."""
    fh = None
    try:
        import fcntl

        fh = open(cache_dir() / f"recipe-{recipe}.lock", "a")
        fcntl.flock(fh, fcntl.LOCK_EX)
    except (ImportError, OSError):
        if fh is not None:
            fh.close()
        fh = None
    try:
        yield
    finally:
        if fh is not None:
            fcntl.flock(fh, fcntl.LOCK_UN)
            fh.close()


def cached_or_compiled(recipe: str, names, build, name: str):
    """``(functions, loaded)``: the functions ``names`` of ``recipe``'s library, loaded from the
    cache (``loaded`` true), else what ``build`` returns when called — a list of
    ``casadi.Function``, the first ones named ``names`` — :func:`compiled` under ``name`` and
    the recipe. The lookup and the build
    hold the recipe's lock (:func:`building`), so concurrent processes build it once."""
    with building(recipe):
        fns = cached(recipe, names)
        if fns is not None:
            return fns, True
        return compiled(build(), name, recipe=recipe), False


def compiled(functions, name: str = "fsmtune_fn", recipe: str | None = None):
    """``functions`` (a list of ``casadi.Function``) compiled to one shared library, cached.

    Parameters
    ----------
    functions : sequence of casadi.Function
        Functions with distinct names; they are returned in the same order, each as a
        ``casadi.external`` of the library (same inputs and outputs).
    name : str
        Stem of the generated C file (informative).
    recipe : str, optional
        :func:`recipe_key` of what the functions were built from: the library is named by it
        (instead of by the serialised functions, so the recipe must determine them) and
        recorded under it for :func:`cached`.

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
        # a recipe names its graph already; serialising a cost's graph takes 0.2-0.4 s
        h.update((f"recipe {recipe}" if recipe is not None else f.serialize()).encode())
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
            for flags in (CC_FLAGS, tuple(f for f in CC_FLAGS if f != "-fopenmp")):
                res = subprocess.run([cc, *flags, str(work / f"{name}.c"), "-o", str(tmp), "-lm"],
                                     capture_output=True, text=True)
                if res.returncode == 0:
                    break
            if res.returncode != 0:
                return functions
            os.replace(tmp, lib)
        finally:
            shutil.rmtree(work, ignore_errors=True)
    if recipe is not None:
        _write_atomic(d / f"recipe-{recipe}.txt", lib.name)
    _openmp_runtime()
    return [ca.external(f.name(), str(lib)) for f in functions]


def _write_atomic(path: Path, text: str) -> None:
    fd, tmp = tempfile.mkstemp(prefix=".recipe-", dir=path.parent)
    try:
        with os.fdopen(fd, "w") as fh:
            fh.write(text)
        os.replace(tmp, path)
    except OSError:
        Path(tmp).unlink(missing_ok=True)
