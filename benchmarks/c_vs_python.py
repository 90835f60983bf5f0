"""C against Python per case of tests/test_export_c.py: max |Δu| and the scenario RMSE per case.

    /work/venv/bin/python benchmarks/c_vs_python.py

For each case (kind and options): ``sizeof(fsm_ctrl_t)``; the largest per-sample |u_C − u_Py|
over the 4 s run in fsmtune's closed loop (C controller in ``run_numpy``'s loop against the
Python law in double), absolute and relative to max|u|; the scenario RMSE of both; and the
open-loop replay against the Python law evaluated in float32.
"""
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))
sys.path.insert(0, str(ROOT))

import test_export_c as T  # noqa: E402  (the cases are defined once, in the test)
from fsmtune.controllers.ilc import ilc_enabled  # noqa: E402
from fsmtune.export import export_c  # noqa: E402
from fsmtune.export.cbuild import CController, build_shared, run_c_closed_loop  # noqa: E402
from fsmtune.export.header import effective_params  # noqa: E402
from fsmtune.plant import PAPER_PLANT  # noqa: E402
from fsmtune import sim as loop  # noqa: E402


def main():
    print("| case | scenario | sizeof B | max abs u | max abs du (closed loop) | rel | RMSE Py | RMSE C | "
          "rel RMSE | replay vs float32 Py (rel) |")
    print("| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |")
    for cid, (ps, sc, _) in T.CASES.items():
        with tempfile.TemporaryDirectory() as d:
            N = sc.trial_len if ilc_enabled(effective_params(ps)) else None
            export_c(ps, d, ilc_trial_len=N)
            c = CController(build_shared(d))
            sd = loop.scenario_data(PAPER_PLANT, sc, seed=1)
            rp = loop.run_numpy(PAPER_PLANT, ps, sd)
            rc = run_c_closed_loop(PAPER_PLANT, c, sd)
            up, uc = rp.out[2], rc.out[2]
            umax, du = np.max(np.abs(up)), np.max(np.abs(up - uc))
            rm = lambda e: float(np.sqrt(np.mean(e[sd.mask] ** 2)))  # noqa: E731
            c.reset()
            u_c = c.run(sd.data[0], rp.out[3])
            u32 = T._python_f32_replay(ps, N or 0, sd.data[0], rp.out[3])
            rep = np.max(np.abs(u_c.astype(float) - u32)) / np.max(np.abs(u32))
            print(f"| {cid} | {sc.name} | {c.sizeof_state} | {umax:.4g} | {du:.3g} | {du / umax:.2g} | "
                  f"{rm(rp.out[0]):.6g} | {rm(rc.out[0]):.6g} | {abs(rm(rc.out[0]) / rm(rp.out[0]) - 1):.2g} | "
                  f"{rep:.2g} |")


if __name__ == "__main__":
    main()
