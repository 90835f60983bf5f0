"""Count contract breaks per input class, the census behind the fuzz suite (tests/test_fuzz.py).

Draws ``--cases`` random inputs per class from the suite's own strategies, runs each through
the CLI in-process and counts the cases that break the contract (exit other than 0/2/3, a
traceback, more than a one-line message, a file written on failure, an input overwritten, or
longer than the suite's limit), with the slowest failing case. Run it against another checkout
by putting that checkout first on ``PYTHONPATH``::

    python benchmarks/fuzz_census.py --cases 100
    PYTHONPATH=/path/to/old/checkout python benchmarks/fuzz_census.py --cases 100
"""
from __future__ import annotations

import argparse
import sys
import tempfile
import time
import warnings
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

import test_fuzz as F  # noqa: E402


def _classes(work: Path):
    """``{class: (strategy, case function)}``: each function runs one drawn input."""
    def identify_text(text):
        d = F._fresh(work, "identify")
        src = work / "frf.csv"
        src.write_text(text, encoding="utf-8")
        return F.check_contract(["identify", src, "--out", d / "plant.json", "--plot", d / "fit.png"], d, [src])

    def identify_bytes(data):
        d = F._fresh(work, "identify_bytes")
        src = work / "frf.bin.csv"
        src.write_bytes(data)
        return F.check_contract(["identify", src, "--out", d / "plant.json"], d, [src])

    def hysteresis_text(text):
        d = F._fresh(work, "hysteresis")
        src = work / "log.csv"
        src.write_text(text, encoding="utf-8")
        return F.check_contract(["hysteresis", src, "--out", d / "h.json"], d, [src])

    def doc_case(name, args_fn):
        def run(doc):
            d = F._fresh(work, name)
            src = work / f"{name}.json"
            src.write_text(F._json_text(doc))
            return F.check_contract(args_fn(src, d), d, [src], F.nonfinite(doc))
        return run

    tiny = F._tiny_scenarios(work)
    return {
        "FRF text": (F.csv_text(F.FRF_HEADERS), identify_text),
        "FRF bytes": (F.st.binary(max_size=400), identify_bytes),
        "hysteresis log": (F.csv_text(F.LOG_HEADERS), hysteresis_text),
        "plant document": (F.plant_docs(), doc_case("plant", lambda s, d: [
            "simulate", "--plant", s, "--params", "paper:improved-adrc", "--scenarios", tiny, "--json"])),
        "scenario document": (F.scenario_docs(), doc_case("scen", lambda s, d: [
            "simulate", "--plant", "paper", "--params", "paper:improved-adrc", "--scenarios", s,
            "--plot", d / "plots"])),
        "params document": (F.params_docs(), doc_case("params", lambda s, d: [
            "export", s, "--c-dir", d / "c", "--toml", d / "p.toml"])),
        "hysteresis document": (F.hysteresis_docs(), doc_case("hyst", lambda s, d: [
            "simulate", "--plant", "paper", "--params", "paper:improved-adrc", "--hysteresis", s,
            "--scenarios", tiny])),
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", type=int, default=60, help="inputs drawn per class")
    ap.add_argument("--only", default="", help="comma-separated classes to run")
    a = ap.parse_args(argv)
    warnings.simplefilter("ignore")
    import fsmtune

    print(f"fsmtune from {Path(fsmtune.__file__).parent}")
    print(f"{'class':22s} {'cases':>5s} {'breaks':>6s} {'slowest failure (s)':>20s}  first break")
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        for name, (strategy, run) in _classes(work).items():
            if a.only and name not in a.only.split(","):
                continue
            breaks, slowest, first = 0, 0.0, ""
            for _ in range(a.cases):
                value = strategy.example()
                t0 = time.perf_counter()
                try:
                    code = run(value)
                except AssertionError as exc:
                    breaks += 1
                    first = first or str(exc).replace("\n", " ")[:150]
                    code = None
                except Exception as exc:  # the command itself let an exception out
                    breaks += 1
                    first = first or f"{type(exc).__name__}: {exc}".replace("\n", " ")[:150]
                    code = None
                dt = time.perf_counter() - t0
                if code != 0:
                    slowest = max(slowest, dt)
            print(f"{name:22s} {a.cases:5d} {breaks:6d} {slowest:20.2f}  {first}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
