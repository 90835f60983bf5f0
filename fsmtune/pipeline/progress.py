"""Progress lines of a unit on stderr and the wall time of its steps (internal).

:class:`_Progress` prints ``fsmtune run: [unit] step… done in 1.2 s`` when enabled and records
each step's time (the summary's ``timings``); :func:`_silent` is the reporter of a stage called
without one. Nothing here is public API.
"""
from __future__ import annotations

import sys
import time

__all__: list = []


class _Progress:
    """Progress lines on stderr (``fsmtune run: [unit] step… done in 1.2 s``) and step times."""

    def __init__(self, enabled=False, unit=""):
        self.enabled = bool(enabled)
        self.unit = unit
        self.timings = {}

    def say(self, msg):
        if self.enabled:
            print(f"fsmtune run: [{self.unit}] {msg}", file=sys.stderr, flush=True)

    def step(self, name, msg):
        return _Step(self, name, msg)


class _Step:
    def __init__(self, prog, name, msg):
        self.prog, self.name, self.msg = prog, name, msg

    def __enter__(self):
        self.t0 = time.perf_counter()
        self.prog.say(f"{self.msg} ...")
        return self

    def __exit__(self, et, ev, tb):
        dt = time.perf_counter() - self.t0
        self.prog.timings[self.name] = self.prog.timings.get(self.name, 0.0) + dt
        self.prog.say(f"{self.msg}: {'done' if et is None else 'failed'} in {dt:.1f} s")
        return False


def _silent(prog):
    return prog if prog is not None else _Progress()
