"""The units of a batch and the job of one unit: what the client reads, what a worker runs.

:func:`expand_inputs` (the FRF logs a command names), :func:`unit_dirs` (a directory per unit)
and :func:`hysteresis_log_for`; :class:`InputFile` and :class:`UnitJob` carry a unit's inputs
as bytes to any worker (:func:`make_job`, on the client), and :func:`run_job` is the task of
one unit there (docs/batch.md#where-the-results-go--no-shared-file-system-needed). All of it is
re-exported by :mod:`fsmtune.batch`.
"""
from __future__ import annotations

import glob
import tempfile
from dataclasses import dataclass
from pathlib import Path

__all__ = ["expand_inputs", "unit_dirs", "hysteresis_log_for", "InputFile", "UnitJob",
           "make_job", "run_job"]

_GLOB_CHARS = set("*?[")


def expand_inputs(specs) -> tuple[list, bool]:
    """The FRF logs named by ``specs`` (files, folders, globs) and whether this is a batch.

    Folders contribute their ``*.csv`` files (sorted; a ``summary.csv`` batch table is not a
    log); globs are expanded (sorted). A batch is
    more than one spec, a folder, or a glob. Raises InputError for a spec that names nothing."""
    from .errors import InputError

    files, batch = [], len(specs) > 1
    for s in specs:
        p = Path(s)
        if p.is_dir():
            # the batch table fsmtune writes itself is not a unit's log
            found = sorted(q for q in p.iterdir() if q.suffix.lower() == ".csv" and q.is_file()
                           and q.name != "summary.csv")
            if not found:
                raise InputError(p, "folder holds no .csv FRF logs")
            files += found
            batch = True
        elif _GLOB_CHARS & set(str(s)) and not p.exists():
            found = sorted(Path(q) for q in glob.glob(str(s)) if Path(q).is_file())
            if not found:
                raise InputError(s, "glob matches no file")
            files += found
            batch = True
        elif p.is_file():
            files.append(p)
        else:
            raise InputError(p, "file not found")
    seen, out = set(), []
    for f in files:  # the same file named twice runs once
        r = f.resolve()
        if r not in seen:
            seen.add(r)
            out.append(f)
    return out, batch


def unit_dirs(files, out) -> list:
    """The directory of each unit of a batch: ``out/<stem>``, made unique when two logs share a
    stem (``<stem>-2``, ``<stem>-3``, ... in input order; docs/batch.md).

    Parameters
    ----------
    files : list of str or Path
        The units' FRF logs, in input order (:func:`expand_inputs`); only their stems are used
        (nothing is read).
    out : str or Path
        The batch's directory (``fsmtune run --out DIR``).

    Returns
    -------
    list of Path
        One directory per file, in the order of ``files`` (not created here).
    """
    dirs, used = [], {}
    for f in files:
        stem = Path(f).stem
        n = used.get(stem, 0) + 1
        used[stem] = n
        dirs.append(Path(out) / (stem if n == 1 else f"{stem}-{n}"))
    return dirs


def hysteresis_log_for(log, frf):
    """The hysteresis log of the unit ``frf``: ``log`` itself, or ``log/<stem>.csv`` when
    ``log`` is a folder (a missing one becomes that unit's input error)."""
    if log is None:
        return None
    p = Path(log)
    if p.is_dir():
        return p / f"{Path(frf).stem}.csv"
    return p


@dataclass(frozen=True)
class InputFile:
    """An input file as it travels to a worker: the path the client knows it by and its bytes
    (``None``: missing or unreadable on the client; the worker then reports it not found)."""

    path: str
    data: bytes | None

    @classmethod
    def read(cls, path) -> "InputFile":
        try:
            return cls(str(path), Path(path).read_bytes())
        except OSError:
            return cls(str(path), None)

    def materialise(self, folder: Path) -> Path:
        """Write the bytes into ``folder`` under the file's own name; returns that path."""
        folder.mkdir(parents=True, exist_ok=True)
        p = folder / Path(self.path).name
        if self.data is not None:
            p.write_bytes(self.data)
        return p


@dataclass(frozen=True)
class UnitJob:
    """Everything a worker needs for one unit (picklable; no path of the client is opened).

    ``unit_dir`` is where the client writes the unit (named in the summary and the report's
    commands); ``scenarios`` the run's scenarios, read once on the client
    (:func:`fsmtune.pipeline.run_scenarios`)."""

    unit_dir: str
    frf: InputFile
    hysteresis_log: InputFile | None
    options: object
    scenarios: tuple
    progress: bool = False

    @property
    def unit(self) -> str:
        return Path(self.frf.path).stem


def make_job(frf, unit_dir, hysteresis_log, options, scenarios, progress=False) -> UnitJob:
    """Read a unit's inputs into a :class:`UnitJob`, on the client: the worker opens no file of
    the client (docs/batch.md#where-the-results-go--no-shared-file-system-needed).

    Parameters
    ----------
    frf : str or Path
        The unit's FRF log (docs/formats.md#frf-csv; a time-series log also works), read as
        bytes. A missing or unreadable file is carried as ``None`` and becomes the unit's input
        error on the worker (exit 2), not an exception here.
    unit_dir : str or Path
        Where the client writes the unit (:func:`unit_dirs`); only named on the worker (in the
        summary and the report's commands).
    hysteresis_log : str or Path or None
        The unit's ``time_s,input,output`` hysteresis loop log (:func:`hysteresis_log_for`),
        read as bytes like ``frf``; ``None``: the unit runs without hysteresis.
    options : RunOptions
        The run's options (:class:`fsmtune.pipeline.RunOptions`).
    scenarios : iterable of fsmtune.sim.scenarios.Scenario
        The run's scenarios as :func:`fsmtune.pipeline.run_scenarios` gives them (read once on
        the client for every unit).
    progress : bool
        Whether the worker prints the unit's step-by-step progress on stderr (default
        ``False``; the batch prints its own start and end lines).

    Returns
    -------
    UnitJob
    """
    return UnitJob(str(unit_dir), InputFile.read(frf),
                   None if hysteresis_log is None else InputFile.read(hysteresis_log),
                   options, tuple(scenarios), progress)


def run_job(job: UnitJob):
    """The task of one unit on any worker: the inputs into a temporary directory, the unit
    computed there (:func:`fsmtune.pipeline.compute_unit`); returns its
    :class:`~fsmtune.pipeline.UnitOutput` (summary and files as bytes). Writes nothing that
    outlives the call (docs/batch.md#where-the-results-go--no-shared-file-system-needed).

    Parameters
    ----------
    job : UnitJob
        The unit's inputs as bytes, its options and scenarios (:func:`make_job`); messages and
        the summary name the client's paths it holds, not the temporary copies.

    Returns
    -------
    UnitOutput
        What :func:`fsmtune.pipeline.write_unit_output` writes on the client. A bad input or a
        failed acceptance test is a result (``status``, ``exit_code``, ``reason``); any other
        exception propagates (a defect).
    """
    from .pipeline import compute_unit

    with tempfile.TemporaryDirectory(prefix="fsmtune-unit-") as tmp:
        frf = job.frf.materialise(Path(tmp) / "frf")
        shown = {str(frf): job.frf.path}
        log = None
        if job.hysteresis_log is not None:
            log = job.hysteresis_log.materialise(Path(tmp) / "hysteresis")
            shown[str(log)] = job.hysteresis_log.path
        return compute_unit(frf, log, job.options, out_dir=job.unit_dir, progress=job.progress,
                            scenarios=job.scenarios, shown=shown)
