"""Execute every notebook in ``notebooks/`` with nbclient, in the small size (FSMTUNE_NB_SMALL=1).

Each notebook ends its checks with ``assert`` cells against known truths (the example logs'
generating parameters), so an execution that completes is also a correctness check. The
execution time of each notebook is printed (``pytest -s``) and bounded.
"""
import os
import time
from pathlib import Path

import pytest

nbformat = pytest.importorskip("nbformat")
nbclient = pytest.importorskip("nbclient")

NB_DIR = Path(__file__).resolve().parents[1] / "notebooks"
NOTEBOOKS = sorted(NB_DIR.glob("*.ipynb"))
#: wall-time bound per notebook in the small size (s); the whole set must fit the test budget.
MAX_S = {"01_identify": 20, "02_hysteresis": 20, "03_tune_and_export": 60}


def test_the_three_notebooks_exist():
    names = {p.stem for p in NOTEBOOKS}
    assert {"01_identify", "02_hysteresis", "03_tune_and_export"} <= names


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_notebook_executes(path, tmp_path, monkeypatch):
    monkeypatch.setenv("FSMTUNE_NB_SMALL", "0" if os.environ.get("FSMTUNE_FULL") else "1")
    monkeypatch.setenv("MPLBACKEND", "Agg")
    nb = nbformat.read(path, as_version=4)
    client = nbclient.NotebookClient(nb, timeout=600, kernel_name="python3",
                                     resources={"metadata": {"path": str(tmp_path)}})
    t0 = time.perf_counter()
    client.execute()
    dt = time.perf_counter() - t0
    print(f"\n{path.name}: executed in {dt:.1f} s")
    errors = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", [])
              if o.get("output_type") == "error"]
    assert not errors
    # every notebook shows at least one figure
    images = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", [])
              if "image/png" in o.get("data", {})]
    assert images, f"{path.name} produced no figure"
    if not os.environ.get("FSMTUNE_FULL"):
        assert dt < MAX_S.get(path.stem, 60), f"{path.name} took {dt:.1f} s in the small size"
