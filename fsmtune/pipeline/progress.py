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
    """Progress lines on stderr (``fsmtune run: [unit] step… done in 1.2 s``) and step times.

    With ``hold`` the lines are kept back until :meth:`release`: the quick first stages, where
    bad input shows, print nothing when :meth:`discard` drops them — a unit that ends in bad
    input then says so in the command's one error line alone (docs/cli.md#exit-statuses)."""

    def __init__(self, enabled=False, unit="", hold=False):
        self.enabled = bool(enabled)
        self.unit = unit
        self.timings = {}
        self._held = [] if hold else None

    def say(self, msg):
        if not self.enabled:
            return
        line = f"fsmtune run: [{self.unit}] {msg}"
        if self._held is not None:
            self._held.append(line)
        else:
            print(line, file=sys.stderr, flush=True)

    def release(self):
        """Print the lines held back, and every later one as it comes."""
        held, self._held = self._held, None
        for line in held or ():
            print(line, file=sys.stderr, flush=True)

    def discard(self):
        """Drop the lines held back, and every later one."""
        self.enabled = False
        self._held = None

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
