"""Meta-tests of the public API, in the style of python-control's docstrings_test and kwargs_test.

(a) Every function a module lists in ``__all__`` (and defines itself) documents each of its
    parameters: as ``name`` in double backticks, or as a numpydoc line starting with the name
    (``name : type``, ``a, b : type``, ``**kwargs``).
(b) No keyword is silently swallowed: every public function or method with a ``**kwargs``
    parameter is in :data:`KWARGS_ALLOWED`, and a test below shows that it rejects an unknown
    name.
(c) The controller registry (:mod:`fsmtune.controllers.registry`) agrees with the laws' gain
    names and defaults, with every option name the package reads, with the C kind ids of the
    firmware header and with the CLI's ``--controller`` choices.
"""
from __future__ import annotations

import argparse
import importlib
import inspect
import math
import os
import pkgutil
import re
import subprocess
import sys
from pathlib import Path

import pytest

import fsmtune
from fsmtune.controllers import registry
from fsmtune.controllers.base import ParamSet, get_law

PACKAGE_DIR = Path(fsmtune.__file__).resolve().parent

#: Functions whose parameters are not all documented yet (the modules' owners are completing
#: their docstrings). This list must be emptied: an entry is removed as soon as its function
#: documents every parameter (:func:`test_pending_list_is_current` fails until it is).
PENDING: set = set()


def _module_names() -> list:
    """Every module of the package but the command line (``fsmtune.__main__``, ``fsmtune.cli``)."""
    names = ["fsmtune"]
    for info in pkgutil.walk_packages(fsmtune.__path__, "fsmtune."):
        n = info.name
        if n == "fsmtune.__main__" or n == "fsmtune.cli" or n.startswith("fsmtune.cli."):
            continue
        names.append(n)
    return sorted(names)


MODULES = _module_names()


def _public_functions(mod):
    """``(qualified name, function)`` of each function in ``mod.__all__`` defined in ``mod``."""
    for name in getattr(mod, "__all__", ()):
        obj = getattr(mod, name, None)
        if inspect.isfunction(obj) and obj.__module__ == mod.__name__:
            yield f"{mod.__name__}.{name}", obj


def _public_classes(mod):
    for name in getattr(mod, "__all__", ()):
        obj = getattr(mod, name, None)
        if inspect.isclass(obj) and obj.__module__ == mod.__name__:
            yield obj


def _parameters(fn) -> list:
    return [p for p in inspect.signature(fn).parameters.values() if p.name not in ("self", "cls")]


def _documented(name: str, doc: str) -> bool:
    """``name`` appears in double backticks in ``doc`` or heads one of its numpydoc parameter
    lines (``name : type``, ``a, name : type``, ``**name``)."""
    if f"``{name}``" in doc:
        return True
    for line in doc.splitlines():
        s = line.strip()
        head = s.split(" : ", 1)[0] if " : " in s else s
        if name in [h.strip().lstrip("*") for h in head.split(",")]:
            return True
    return False


def _undocumented(fn) -> list:
    doc = inspect.getdoc(fn) or ""
    return [p.name for p in _parameters(fn) if not _documented(p.name, doc)]


def _all_undocumented() -> dict:
    out = {}
    for modname in MODULES:
        for qual, fn in _public_functions(importlib.import_module(modname)):
            missing = _undocumented(fn)
            if missing:
                out[qual] = missing
    return out


# ------------------------------------------------------------------------------------------------
# (a) parameters are documented
# ------------------------------------------------------------------------------------------------

def test_documented_helper():
    assert _documented("x", "x : float\n    A number.")
    assert _documented("b", "a, b : float\n    Two numbers.")
    assert _documented("kw", "**kw\n    Passed on.")
    assert _documented("n", "Repeat ``n`` times.")
    assert not _documented("n", "The number n of repeats; nothing : else.")
    assert not _documented("n", "n_max : int")


@pytest.mark.parametrize("modname", MODULES)
def test_public_functions_document_every_parameter(modname):
    mod = importlib.import_module(modname)
    missing = {q: m for q, fn in _public_functions(mod) if q not in PENDING
               for m in [_undocumented(fn)] if m}
    assert not missing, (f"parameters not documented (``name`` or a numpydoc 'name : type' line) "
                         f"in {modname}: {missing}")


def test_pending_list_is_current():
    """PENDING holds exactly the functions that still miss a parameter: a function that now
    documents all of them must leave the list."""
    undocumented = _all_undocumented()
    done = sorted(q for q in PENDING if q not in undocumented and _exists(q))
    assert not done, f"fully documented now, remove from PENDING: {done}"


def _exists(qual: str) -> bool:
    modname, _, name = qual.rpartition(".")
    try:
        return inspect.isfunction(getattr(importlib.import_module(modname), name, None))
    except ImportError:
        return False


# ------------------------------------------------------------------------------------------------
# (b) no keyword is silently swallowed
# ------------------------------------------------------------------------------------------------

#: every public function or method with a ``**kwargs`` parameter; each has a rejection test below.
KWARGS_ALLOWED = {
    "fsmtune.batch.dask_executor",
    "fsmtune.controllers.base.ParamSet.with_gains",
    "fsmtune.controllers.base.ParamSet.with_options",
    "fsmtune.controllers.presets.params_document",
    "fsmtune.data.frf.load_frf_log",
    "fsmtune.plant.PlantModel.from_a",
}


def _var_keyword(fn) -> bool:
    try:
        params = inspect.signature(fn).parameters.values()
    except (TypeError, ValueError):
        return False
    return any(p.kind is inspect.Parameter.VAR_KEYWORD for p in params)


def _kwargs_callables() -> set:
    found = set()
    for modname in MODULES:
        mod = importlib.import_module(modname)
        for qual, fn in _public_functions(mod):
            if _var_keyword(fn):
                found.add(qual)
        for cls in _public_classes(mod):
            for name, attr in vars(cls).items():
                if name.startswith("_") and name != "__init__":
                    continue
                fn = attr.__func__ if isinstance(attr, (classmethod, staticmethod)) else attr
                if inspect.isfunction(fn) and _var_keyword(fn):
                    found.add(f"{modname}.{cls.__name__}.{name}")
    return found


def test_every_kwargs_callable_is_allowed_and_tested():
    assert _kwargs_callables() == KWARGS_ALLOWED


def test_param_set_rejects_unknown_gain_names():
    with pytest.raises(ValueError, match=r"unknown gain 'lamda1' for improved-adrc; valid: .*lambda1"):
        ParamSet("improved-adrc", gains={"lamda1": 5.0})
    with pytest.raises(ValueError, match=r"unknown gain 'lamda1'.*valid: .*lambda1"):
        ParamSet("improved-adrc").with_gains(lamda1=5.0)
    assert ParamSet("improved-adrc").with_gains(lambda1=5.0).gains["lambda1"] == 5.0


def test_param_set_rejects_unknown_option_names():
    with pytest.raises(ValueError, match=r"unknown option 'eso_modle' for improved-adrc; valid: .*eso_model"):
        ParamSet("improved-adrc").with_options(eso_modle="none")
    with pytest.raises(ValueError, match=r"option eso_model='nonsense' is not valid"):
        ParamSet("improved-adrc").with_options(eso_model="nonsense")
    assert ParamSet("improved-adrc").with_options(eso_model="none").options["eso_model"] == "none"


def test_params_document_rejects_unknown_sections():
    from fsmtune.controllers.presets import PRESETS, params_document

    with pytest.raises(TypeError, match="unknown section 'predicted_rmse'; valid: predicted"):
        params_document(PRESETS["paper:improved-adrc"], predicted_rmse={})
    assert params_document(PRESETS["paper:improved-adrc"], solver={"x": 1})["solver"] == {"x": 1}


def test_plant_from_a_rejects_unknown_units():
    from fsmtune.plant import PlantModel

    with pytest.raises(TypeError, match="input_units"):
        PlantModel.from_a(1.42e7, 6.03e3, 2.26e7, input_units="V")
    assert PlantModel.from_a(1.42e7, 6.03e3, 2.26e7, output_unit="um").output_unit == "um"


def _timeseries_log(tmp_path) -> Path:
    import numpy as np

    t = np.arange(4096) * 1e-4
    u = np.sin(2 * np.pi * 50 * t) + 0.5 * np.sin(2 * np.pi * 210 * t)
    y = 2.0 * u + 0.01 * np.cos(2 * np.pi * 50 * t)
    p = tmp_path / "log.csv"
    p.write_text("time_s,input,output\n" + "\n".join(f"{a:.6g},{b:.9g},{c:.9g}" for a, b, c in zip(t, u, y)))
    return p


def test_load_frf_log_rejects_unknown_estimator_keywords(tmp_path):
    from fsmtune.data.frf import load_frf_log

    log = _timeseries_log(tmp_path)
    with pytest.raises(TypeError, match="npreseg"):
        load_frf_log(log, npreseg=256)
    assert load_frf_log(log, method="welch", nperseg=512).summary["nperseg"] == 512


def test_dask_executor_rejects_unknown_client_keywords():
    """``**client_kw`` goes to ``distributed.Client``, which rejects an unknown keyword (a
    ValueError naming it) before it connects, so no scheduler is needed; a known keyword
    reaches it (the connection timeout it sets is in the error message, after 1 s)."""
    pytest.importorskip("dask.distributed")
    from fsmtune.batch import dask_executor
    from fsmtune.errors import FsmtuneError

    nowhere = "tcp://127.0.0.1:1"  # nothing listens on port 1
    with pytest.raises(ValueError, match="timout"):
        dask_executor(nowhere, timout="1s")
    with pytest.raises(FsmtuneError, match=r"cannot reach the Dask scheduler at tcp://127\.0\.0\.1:1"
                                           r".* after 1 s"):
        dask_executor(nowhere, timeout="1s")


@pytest.mark.xfail(strict=True, raises=pytest.fail.Exception,
                   reason="load_frf_log ignores its estimator keywords when the log is an FRF CSV")
def test_load_frf_log_rejects_unknown_keywords_for_an_frf_log():
    from fsmtune.data.frf import example_frf_path, load_frf_log

    with pytest.raises(TypeError):
        load_frf_log(example_frf_path("paper"), npreseg=256)


# ------------------------------------------------------------------------------------------------
# (c) the registry is the one list of kinds, gains and options
# ------------------------------------------------------------------------------------------------

@pytest.mark.parametrize("kind", registry.KIND_NAMES)
def test_law_gain_names_and_defaults_are_the_registry_s(kind):
    spec = registry.KINDS[kind]
    law = get_law(kind)
    modname, obj = spec.law.split(":")
    assert getattr(importlib.import_module(modname), obj) is law
    assert law.name == kind
    assert tuple(law.gain_names) == spec.gain_names()
    # gains whose registry default is NaN are derived from the set (ilc_lead = delay_frames + 1)
    # and absent from the law's defaults; every other gain has the registry's default there
    for name in spec.gain_names():
        default = registry.GAINS[name].default
        if math.isnan(default):
            assert name not in law.defaults, name
        else:
            assert law.defaults[name] == default, name
    assert set(law.defaults) <= set(spec.gain_names())


@pytest.mark.parametrize("kind", registry.KIND_NAMES)
def test_law_default_options_are_the_kind_s_options(kind):
    spec = registry.KINDS[kind]
    law = get_law(kind)
    assert set(law.default_options) <= set(spec.options)
    for name, value in law.default_options.items():
        assert registry.OPTIONS[name].check(value) is None, name
    assert bool(law.default_options.get("ilc", False)) == spec.learns


_OPTION_READS = (
    re.compile(r"""\boption\(\s*["']([A-Za-z_][A-Za-z0-9_]*)["']"""),  # ps.option("name", ...)
    re.compile(r"""\b_choice\(\s*\w+\s*,\s*["']([A-Za-z_][A-Za-z0-9_]*)["']"""),  # _choice(ps, "name", ...)
    re.compile(r"""\boptions\.get\(\s*["']([A-Za-z_][A-Za-z0-9_]*)["']"""),  # options.get("name")
)


def _option_reads() -> dict:
    found = {}
    for path in sorted(PACKAGE_DIR.rglob("*.py")):
        text = path.read_text(encoding="utf-8")
        for rx in _OPTION_READS:
            for m in rx.finditer(text):
                line = text.count("\n", 0, m.start()) + 1
                found.setdefault(m.group(1), []).append(f"{path.relative_to(PACKAGE_DIR.parent)}:{line}")
    return found


def test_every_option_read_is_in_the_registry():
    reads = _option_reads()
    assert {"eso_model", "adaptive", "ilc"} <= set(reads)  # the scan finds the reads at all
    unknown = {name: where for name, where in reads.items() if name not in registry.OPTIONS}
    assert not unknown, f"options read but not declared in fsmtune.controllers.registry.OPTIONS: {unknown}"


def test_every_registry_option_is_read():
    unread = sorted(set(registry.OPTIONS) - set(_option_reads()))
    assert not unread, f"options declared in the registry that no code reads: {unread}"


def test_c_kind_ids_are_the_registry_s():
    from fsmtune.export.header import KIND_IDS

    assert KIND_IDS == {name: spec.c_id for name, spec in registry.KINDS.items()}
    assert len(set(KIND_IDS.values())) == len(KIND_IDS)


def _controller_choices(modname):
    mod = importlib.import_module(modname)
    parser = argparse.ArgumentParser()
    mod.add_arguments(parser)
    return [a.choices for a in parser._actions if "--controller" in a.option_strings]


def test_cli_controller_choices_are_the_registry_s():
    from fsmtune.cli import COMMANDS

    (tune_choices,) = _controller_choices(COMMANDS["tune"][0])
    assert tuple(tune_choices) == registry.KIND_NAMES
    for command, (modname, _) in COMMANDS.items():
        for choices in _controller_choices(modname):
            assert set(choices) == set(registry.KIND_NAMES), command


def test_tune_help_lists_the_registry_kinds():
    env = {**os.environ, "COLUMNS": "250"}
    res = subprocess.run([sys.executable, "-m", "fsmtune", "tune", "--help"], capture_output=True,
                         text=True, env=env, timeout=120)
    assert res.returncode == 0, res.stderr
    assert f"controller kind: {', '.join(registry.KIND_NAMES)}" in res.stdout
    res = subprocess.run([sys.executable, "-m", "fsmtune", "tune", "--plant", "paper", "--controller",
                          "improved-adrc-ilk"], capture_output=True, text=True, env=env, timeout=120)
    assert res.returncode == 2
    assert "invalid choice: 'improved-adrc-ilk'" in res.stderr
    assert all(f"'{k}'" in res.stderr for k in registry.KIND_NAMES)
