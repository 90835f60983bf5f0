"""Regenerate ``export_ilc_handset.json``: a hand-stabilised improved ADRC-ILC set for the
paper plant (used by tests/test_export_independent.py).

    /work/venv/bin/python tests/data/make_export_ilc_handset.py

Not tuned (``fsmtune tune`` was not available when it was made): linear ESO (``eso_model =
'none'``, Euler, ``w0 = 20``, ``b0 = 100``), SMC ``c = 2``, ``lambda1 = 7``, small fractional and
adaptive terms, parallel ILC ``P = 0.1`` with a Hann Q-filter of half-width 2 (ILC norm 0.97-0.98
on paper-table1), trial 100 samples (the ccd-10hz trial). ``predicted`` is ``fsmtune simulate``'s
result (numpy engine, seed 0) on paper-table1; the simulator takes each scenario's own trial
length, so only ccd-10hz uses the exported trial of 100 samples.
"""
from pathlib import Path

from fsmtune._io import write_json
from fsmtune.controllers.base import ParamSet
from fsmtune.controllers.presets import params_document
from fsmtune.sim.simulate import simulate

PS = ParamSet("improved-adrc-ilc", 1e-3, 1, float("inf"),
              dict(r=50.0, h=0.01, w0=20.0, b0=100.0, c=2.0, lambda1=7.0, mu1=0.5, q1=5.0, p1=7.0,
                   gamma1=0.01, d_max=1.0, ilc_p=0.1, ilc_gamma=0.0, ilc_lead=2, ilc_trial_len=100,
                   ilc_q_halfwidth=2),
              dict(eso_model="none", eso_disc="euler", adaptive="bounded", ilc=True,
                   ilc_arch="parallel", ilc_forget="none"))

if __name__ == "__main__":
    res = simulate("paper", PS, "paper-table1", engine="numpy", seed=0)
    doc = params_document(PS, predicted=res.to_dict(),
                          solver={"status": "hand-set", "note": "tests/data/make_export_ilc_handset.py"})
    out = Path(__file__).with_name("export_ilc_handset.json")
    write_json(out, doc)
    print(res.summary())
    print(f"wrote {out}")
