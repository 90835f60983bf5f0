"""Reading a scenario file: TOML or JSON, every defect an :class:`~fsmtune.errors.InputError`.

The format is that of docs/formats.md#scenario-files (the keys of
:class:`fsmtune.sim.scenarios.Scenario`); :func:`load_scenarios` is also importable from
:mod:`fsmtune.sim.scenarios`.
"""
from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING

from ..errors import InputError
from ..validate import LIMITS, check_scenario_dict, sequence

if TYPE_CHECKING:
    from .scenarios import Scenario

__all__ = ["load_scenarios"]


def _parse_file(path: Path) -> list:
    """The list of scenario tables of a ``.toml``/``.json`` file (``InputError`` otherwise)."""
    suffix = path.suffix.lower()
    try:
        size = path.stat().st_size
    except OSError:
        size = 0  # read_bytes below says why
    if size > LIMITS["file_bytes"][1]:
        raise InputError(path, f"file of {size} bytes is larger than the limit of "
                               f"{LIMITS['file_bytes'][1]} bytes (docs/limits.md)")
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise InputError(path, "file not found") from None
    except (IsADirectoryError, PermissionError) as exc:
        raise InputError(path, f"cannot read ({type(exc).__name__})") from None
    if suffix == ".toml":
        import tomllib

        try:
            data = tomllib.loads(raw.decode("utf-8"))
        except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
            raise InputError(path, f"invalid TOML: {exc}") from None
        except RecursionError:
            raise InputError(path, "invalid TOML: nested too deeply") from None
    elif suffix == ".json":
        try:
            data = json.loads(raw.decode("utf-8"))
        except UnicodeDecodeError:
            raise InputError(path, "invalid JSON: not UTF-8 text") from None
        except json.JSONDecodeError as exc:
            raise InputError(path, f"invalid JSON: {exc.msg}", row=exc.lineno, column=exc.colno) from None
        except RecursionError:
            raise InputError(path, "invalid JSON: nested too deeply") from None
        except ValueError as exc:  # an integer literal beyond the interpreter's digit limit
            raise InputError(path, f"invalid JSON: {exc}") from None
    else:
        raise InputError(path, "scenario file must end in .toml or .json")
    if isinstance(data, dict):
        items = data.get("scenario", data.get("scenarios"))
        extra = set(data) - {"scenario", "scenarios", "schema", "version"}
        if extra:
            raise InputError(path, f"unknown top-level key(s) {sorted(map(str, extra))}; expected 'scenario'")
    else:
        items = data
    if not isinstance(items, list) or not items:
        raise InputError(path, "expected a non-empty list of scenarios under 'scenario'")
    return sequence(items, path=path, key="scenario", max_len=LIMITS["scenarios"][1])


def load_scenarios(path) -> tuple[Scenario, ...]:
    """Read a TOML or JSON scenario file (docs/formats.md#scenario-files).

    Parameters
    ----------
    path : str or Path
        A ``.toml`` or ``.json`` file with a non-empty list of scenarios under ``scenario``
        (or ``scenarios``), or a JSON list of them.

    Returns
    -------
    tuple of Scenario

    Raises
    ------
    InputError
        For any defect (unreadable or too large file, invalid or too deeply nested TOML/JSON,
        unknown key, a value of the wrong type or outside its limit of docs/limits.md, more
        simulated steps than the limit, duplicate names), naming the file, the scenario (by
        index and name), the key and the allowed range; raised before anything is simulated.
    """
    from .scenarios import Scenario

    path = Path(path)
    out = []
    for i, item in enumerate(_parse_file(path), start=1):
        label = f"scenario {i}"
        if not isinstance(item, dict):
            raise InputError(path, f"{label}: expected a table/object")
        if isinstance(item.get("name"), str):
            label += f" ({item['name'][:40]!r})"
        kw = check_scenario_dict(item, path=path, where=label)
        try:
            out.append(Scenario(**kw))
        except InputError as exc:  # a bound spanning several keys (samples x sub-steps)
            raise InputError(path, f"{label}: {exc.message}") from None
    names = [s.name for s in out]
    if len(set(names)) != len(names):
        raise InputError(path, f"duplicate scenario names in {names}")
    return tuple(out)
