"""Compile exported firmware C with the system compiler and drive it from Python (ctypes).

Used by the tests (C against the Python laws, in the simulator's own closed loop), by
``benchmarks/bench_c_step.py``, and by anyone who wants to check an exported set on a desktop
before flashing it. Nothing here is needed on the target.

The shared library holds the exported ``fsm_ctrl.c`` (compiled with :data:`WARN_FLAGS`, so any
warning fails the build) and a small harness (:data:`HARNESS_C`) that binds ``FSM_GAINS`` and
reports ``sizeof(fsm_ctrl_t)``.
"""
from __future__ import annotations

import ctypes
import os
import shutil
import subprocess
from pathlib import Path

import numpy as np

__all__ = ["WARN_FLAGS", "HARNESS_C", "find_compiler", "compile_check", "build_shared", "CController",
           "run_c_closed_loop"]

#: The flags under which the C must compile warning-free (docs/formats.md#firmware-c).
WARN_FLAGS = ("-std=c99", "-Wall", "-Wextra", "-Wpedantic", "-Werror", "-Wdouble-promotion",
              "-Wconversion")

#: Harness compiled next to the controller: binds the generated gains, runs a replay loop.
HARNESS_C = r"""
#include <stddef.h>
#include "fsm_ctrl.h"

size_t fsm_harness_sizeof(void) { return sizeof(fsm_ctrl_t); }
size_t fsm_harness_gains_sizeof(void) { return sizeof(fsm_gains_t); }
void fsm_harness_init(fsm_ctrl_t *st) { fsm_ctrl_init(st, &FSM_GAINS); }
/* open-loop replay: u[k] = step(r[k], y[k]) for k < n */
void fsm_harness_run(fsm_ctrl_t *st, const float *r, const float *y, float *u, long n)
{
    long k;
    for (k = 0; k < n; ++k) {
        u[k] = fsm_ctrl_step(st, r[k], y[k]);
    }
}
"""


def find_compiler() -> str | None:
    """The C compiler: ``$CC``, else ``cc``, else ``gcc``; ``None`` when there is none."""
    for name in (os.environ.get("CC"), "cc", "gcc"):
        if name and shutil.which(name):
            return shutil.which(name)
    return None


def _run(cmd, cwd):
    res = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True)
    if res.returncode != 0:
        raise RuntimeError(f"{' '.join(map(str, cmd))} failed:\n{res.stdout}{res.stderr}")
    return res


def compile_check(c_dir, prefix: str = "fsm", opt: str = "-O2", cc: str | None = None) -> str:
    """Compile ``<prefix>_ctrl.c`` to an object with :data:`WARN_FLAGS`; returns the compiler's
    (empty) diagnostics. Raises RuntimeError on any warning or error, or when there is no
    compiler.

    Parameters
    ----------
    c_dir : str or Path
        Directory of the exported files (:func:`fsmtune.export.export_c`); the object file
        ``<prefix>_ctrl.o`` is written there.
    prefix : str
        The export prefix.
    opt : str
        Optimisation flag passed to the compiler.
    cc : str, optional
        Compiler command; default :func:`find_compiler`.
    """
    cc = cc or find_compiler()
    if cc is None:
        raise RuntimeError("no C compiler found ($CC, cc, gcc)")
    c_dir = Path(c_dir)
    res = _run([cc, *WARN_FLAGS, opt, "-c", f"{prefix}_ctrl.c", "-o", f"{prefix}_ctrl.o"], c_dir)
    return res.stdout + res.stderr


def build_shared(c_dir, prefix: str = "fsm", opt: str = "-O2", cc: str | None = None) -> Path:
    """Build ``lib<prefix>_ctrl.so`` from the exported files in ``c_dir`` plus the harness.

    The harness (:data:`HARNESS_C`, renamed for ``prefix``) is written to
    ``<prefix>_harness.c`` in ``c_dir``; everything is compiled with :data:`WARN_FLAGS`, ``opt``
    and ``-fPIC -shared`` by ``cc`` (default :func:`find_compiler`). Returns the library path;
    RuntimeError on any warning or error, or when there is no compiler.
    """
    cc = cc or find_compiler()
    if cc is None:
        raise RuntimeError("no C compiler found ($CC, cc, gcc)")
    c_dir = Path(c_dir)
    harness = HARNESS_C if prefix == "fsm" else HARNESS_C.replace("fsm_", prefix + "_").replace(
        "FSM_", prefix.upper() + "_")
    (c_dir / f"{prefix}_harness.c").write_text(harness)
    lib = c_dir / f"lib{prefix}_ctrl.so"
    _run([cc, *WARN_FLAGS, opt, "-fPIC", "-shared", f"{prefix}_ctrl.c", f"{prefix}_harness.c",
          "-o", lib.name, "-lm"], c_dir)
    return lib


class CController:
    """An exported controller loaded through ctypes.

    Parameters
    ----------
    lib_path : path of the library from :func:`build_shared`
    prefix : str
        The export prefix.

    Attributes
    ----------
    sizeof_state, sizeof_gains : int
        ``sizeof(fsm_ctrl_t)`` and ``sizeof(fsm_gains_t)`` in bytes.
    """

    def __init__(self, lib_path, prefix: str = "fsm"):
        self.lib = ctypes.CDLL(str(lib_path))
        p = prefix
        f = lambda name: getattr(self.lib, f"{p}_{name}")  # noqa: E731
        self._sizeof = f("harness_sizeof")
        self._sizeof.restype = ctypes.c_size_t
        gs = f("harness_gains_sizeof")
        gs.restype = ctypes.c_size_t
        self.sizeof_state = int(self._sizeof())
        self.sizeof_gains = int(gs())
        self._buf = ctypes.create_string_buffer(self.sizeof_state + 16)
        self._init = f("harness_init")
        self._init.argtypes = [ctypes.c_void_p]
        self._reset = f("ctrl_reset")
        self._reset.argtypes = [ctypes.c_void_p]
        self._step = f("ctrl_step")
        self._step.argtypes = [ctypes.c_void_p, ctypes.c_float, ctypes.c_float]
        self._step.restype = ctypes.c_float
        self._runf = f("harness_run")
        fp = ctypes.POINTER(ctypes.c_float)
        self._runf.argtypes = [ctypes.c_void_p, fp, fp, fp, ctypes.c_long]
        self._init(self._buf)

    def reset(self):
        """``fsm_ctrl_reset``."""
        self._reset(self._buf)

    def step(self, reference: float, measurement: float) -> float:
        """``fsm_ctrl_step``: one sample, the saturated command (a float32 value)."""
        return float(self._step(self._buf, reference, measurement))

    def run(self, r, y) -> np.ndarray:
        """Replay: the commands for the sequences ``r``, ``y`` (rounded to float32), in C."""
        r = np.ascontiguousarray(r, dtype=np.float32)
        y = np.ascontiguousarray(y, dtype=np.float32)
        u = np.empty_like(r)
        fp = ctypes.POINTER(ctypes.c_float)
        self._runf(self._buf, r.ctypes.data_as(fp), y.ctypes.data_as(fp), u.ctypes.data_as(fp), len(r))
        return u


class _CLaw:
    """The law protocol around a :class:`CController`: no Python state, ``step`` calls the C.
    ILC is inside the C, so the loop must not add its own (the carrier ParamSet has none)."""

    name = "c"

    def __init__(self, ctrl):
        self.ctrl = ctrl

    def state_size(self, ps) -> int:
        return 0

    def init_state(self, ps):
        return np.zeros(0)

    def derive(self, ops, ps, gains) -> dict:
        return {}

    def step(self, ops, ps, g, x, r, y, u_ff=0.0):
        return [], self.ctrl.step(float(r), float(y))


def run_c_closed_loop(plant, ctrl: CController, sd, hysteresis=None):
    """Run the exported controller in fsmtune's own sampled loop (:func:`fsmtune.sim.run_numpy`).

    The plant, delay line, noise and metrics are the simulator's; the controller (and its ILC,
    trial counter included) is the C. ``ctrl`` is reset first. Returns the loop's ``RawRun``.

    Parameters
    ----------
    plant : PlantModel
        The simulated plant.
    ctrl : CController
        The exported controller.
    sd : fsmtune.sim.loop.ScenarioData
        The scenario's per-sample data (:func:`fsmtune.sim.loop.scenario_data`); its scenario
        gives ``Ts`` and the delay frames of the loop.
    hysteresis : optional
        A hysteresis model in front of the plant
        (:func:`fsmtune.identify.hysteresis.load_hysteresis`).
    """
    from ..controllers.base import ParamSet
    from ..sim import run_numpy

    class _CParams(ParamSet):
        @property
        def law(self):
            return self._claw

    carrier = _CParams("integrator", sd.scenario.ts_s, sd.scenario.delay_frames, options={"ilc": False})
    object.__setattr__(carrier, "_claw", _CLaw(ctrl))
    ctrl.reset()
    return run_numpy(plant, carrier, sd, hysteresis)
