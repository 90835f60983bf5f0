#!/usr/bin/env python3
"""Write notebooks/01_identify, 02_hysteresis and 03_tune_and_export (unexecuted) from the cell
sources below; edit here and re-run from the repository root: ``python scripts/make_notebooks.py``."""
import nbformat as nbf
from pathlib import Path

def nb(cells):
    n = nbf.v4.new_notebook()
    n.metadata["kernelspec"] = {"name": "python3", "display_name": "Python 3", "language": "python"}
    n.metadata["language_info"] = {"name": "python"}
    for i, (kind, src) in enumerate(cells):
        cell = nbf.v4.new_markdown_cell(src) if kind == "md" else nbf.v4.new_code_cell(src)
        cell.id = f"cell-{i:02d}"  # stable ids: regenerating gives the same files
        n.cells.append(cell)
    return n

SMALL = '''import os
# FSMTUNE_NB_SMALL=1 (the tests) runs a reduced size of every step; unset for the full size.
SMALL = os.environ.get("FSMTUNE_NB_SMALL", "") not in ("", "0")
%matplotlib inline
import numpy as np
import matplotlib.pyplot as plt'''

nb01 = nb([
("md", """# 01 — Identify the FSM plant from an FRF log

The plant of docs/model.md, `G(s) = k·wn²/(s² + 2·zeta·wn·s + wn²)·e^(−s·tau)`, fitted to the
bundled example FRF (the paper's plant with a 1 ms camera delay and realistic noise), through
the library API: `read_frf` → `fit_plant` → `PlantFit`. Frequencies are rad/s inside and shown
in Hz. The truth of the example is known, so the last cell checks the fit against it."""),
("code", SMALL),
("code", """from fsmtune.data.frf import example_frf_path, read_frf, synthetic_frf
from fsmtune.identify.plant_fit import fit_plant
from fsmtune.plant import PAPER_PLANT

path = example_frf_path("paper")
frf = read_frf(path)
print(path.name, frf.n, "points,", f"{frf.f_hz[0]:.3g}-{frf.f_hz[-1]:.4g} Hz")
print(frf.summary)"""),
("code", """fit = fit_plant(frf)
print(fit.fit_report())"""),
("md", """## Bode plot: measurement, fit and its 95 % band

The band comes from the parameter intervals (`fsmtune.report.figures.model_band`); the
bottom panel is the complex log residual (magnitude in dB, phase in degrees)."""),
("code", """from fsmtune.report.figures import model_band

w = np.geomspace(frf.w_rad_s[0], frf.w_rad_s[-1], 400)
G = fit.freqresp(w)
band = model_band(fit, w)
fig, (a1, a2) = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
a1.semilogx(frf.f_hz, 20 * np.log10(abs(frf.H)), ".", ms=3, color="0.4", label="measured")
a1.semilogx(w / 2 / np.pi, 20 * np.log10(abs(G)), "C3", label="fit")
a1.fill_between(w / 2 / np.pi, band[0], band[1], color="C3", alpha=0.3, label="95 % band")
a1.set_ylabel("magnitude (dB)"); a1.legend(); a1.grid(True, which="both", alpha=0.3)
r = np.log(frf.H / fit.freqresp(frf.w_rad_s))
a2.semilogx(frf.f_hz, 20 / np.log(10) * r.real, ".", ms=3, label="magnitude residual (dB)")
a2.semilogx(frf.f_hz, np.degrees(r.imag), ".", ms=3, label="phase residual (deg)")
a2.set_xlabel("frequency (Hz)"); a2.legend(); a2.grid(True, which="both", alpha=0.3)
plt.tight_layout()"""),
("md", """## How well is a known plant recovered?

Synthetic FRFs of the example's truth with fresh noise (`synthetic_frf`): the spread of the
recovered parameters against the intervals a single fit reports. The small size uses fewer
repetitions."""),
("code", """truth = PAPER_PLANT.scaled(delay_add_s=1e-3)
f = np.geomspace(5, 5000, 300)
reps = 5 if SMALL else 40
rows = []
for seed in range(reps):
    fr = fit_plant(synthetic_frf(truth, f, noise=0.015, seed=seed)).plant
    rows.append([fr.k, fr.wn_rad_s, fr.zeta, fr.delay_s])
rows = np.array(rows)
for i, name in enumerate(["k", "wn_rad_s", "zeta", "delay_s"]):
    t = getattr(truth, name)
    print(f"{name:>9}: truth {t:.6g}, mean {rows[:, i].mean():.6g}, "
          f"std {rows[:, i].std(ddof=1):.3g} ({100 * rows[:, i].std(ddof=1) / abs(t):.2g} %)")"""),
("code", """# the example's own truth (written in its header): every parameter within 1 %
p = fit.plant
assert fit.accepted
for name, t in (("k", truth.k), ("wn_rad_s", truth.wn_rad_s), ("zeta", truth.zeta), ("delay_s", truth.delay_s)):
    assert abs(getattr(p, name) / t - 1) < 0.01, name
print("recovered within 1 %")"""),
("md", """## A real mirror: the CubeSpec FSM (channel G11)

The second bundled FRF is a measured mirror; its resonance structure is richer than one mode,
so the fit is restricted to a band (or given extra modes with `n_modes`)."""),
("code", """frf2 = read_frf(example_frf_path("cubespec"))
fit2 = fit_plant(frf2, n_modes=1 if SMALL else 2)
print(fit2.fit_report())
from fsmtune.identify.plots import fit_figure_png
from IPython.display import Image
Image(fit_figure_png(frf2, fit2))"""),
])

nb02 = nb([
("md", """# 02 — The actuator's hysteresis

Loop metrics, a Bouc–Wen and a Prandtl–Ishlinskii model of the bundled example loop log
(synthetic: a Bouc–Wen truth at three amplitudes, noise), through the library API:
`read_timeseries` → `identify_hysteresis` → `HysteresisFit`. Then the exact PI inverse as
feed-forward compensation, and the normalised model the closed-loop simulator uses."""),
("code", SMALL),
("code", """from fsmtune.data.timeseries import read_timeseries
from fsmtune.identify.hysteresis import identify_hysteresis
from fsmtune.pipeline import example_inputs

_, log = example_inputs()
ts = read_timeseries(log)
if SMALL:  # the first amplitude block and a half of the second: enough for both models
    ts = ts.slice(0, ts.n // 2)
print(log.name, ts.n, "samples,", f"dt {ts.dt_s * 1e3:.3g} ms,", ts.input_unit, "->", ts.output_unit)
hfit = identify_hysteresis(ts)
for l in hfit.loops:
    print(f"amplitude {l.amplitude:.3g} {ts.input_unit}: width {l.width_pct:.2f} % of p-p, area {l.area:.4g}")
bw = hfit.bouc_wen
print(f"Bouc-Wen: d_p={bw.d_p:.4g} alpha={bw.alpha:.3g} beta={bw.beta:.3g} gamma={bw.gamma:.3g} n={bw.n:.3g}; "
      f"NRMSE {hfit.bw_nrmse_pct:.2f} %")
print(f"Prandtl-Ishlinskii: {len(hfit.pi.weights)} operators; NRMSE {hfit.pi_nrmse_pct:.2f} %")"""),
("code", """from fsmtune.report.figures import hysteresis_figure
from IPython.display import Image
Image(hysteresis_figure(ts, hfit))"""),
("md", """## Checks against the truth

The log's header states the Bouc–Wen truth (`d_p = 2.0`, `alpha = 0.4`, `beta = 0.03`,
`gamma = 0.015`, `n = 1`). Bouc–Wen parameters are not unique (a scaled `h` gives the same
loops), so the check compares what is identifiable: the model's output on the log, and the
loop width, which the truth model computes independently here."""),
("code", """from fsmtune.identify.hysteresis_models import BoucWen

truth = BoucWen(d_p=2.0, alpha=0.4, beta=0.03, gamma=0.015, n=1.0)
y_true = truth.simulate(ts.input)
y_fit = hfit.predict(ts.input, "bouc-wen") - hfit.bw_offset
err = np.sqrt(np.mean((y_fit - y_true) ** 2)) / np.ptp(y_true) * 100
print(f"fitted Bouc-Wen vs the noiseless truth: {err:.2f} % of p-p")
assert err < 1.0"""),
("md", """## The exact inverse as feed-forward

`PrandtlIshlinskii.inverse()` is another PI model; driving the fitted PI model with the inverse
of a desired output gives that output back exactly (up to the model, not the actuator)."""),
("code", """pi, inv = hfit.pi, hfit.pi.inverse()
t = np.linspace(0, 1, 2000)
desired = 40 * np.sin(2 * np.pi * 3 * t) * np.minimum(1, 2 * t)   # output units, ramped in
u_ff = inv.simulate(desired)
achieved = pi.simulate(u_ff)
print(f"max |achieved - desired| = {np.max(np.abs(achieved - desired)):.2e}")
assert np.max(np.abs(achieved - desired)) < 1e-6 * np.ptp(desired)
fig, ax = plt.subplots(figsize=(6, 4))
ax.plot(desired, pi.simulate(desired / hfit.pi_gain), lw=0.8, label="uncompensated (u = desired / slope)")
ax.plot(desired, achieved, lw=1.2, label="with the exact PI inverse")
ax.set_xlabel("desired output"); ax.set_ylabel("model output"); ax.legend(); ax.grid(alpha=0.3)"""),
("md", """## What the simulator gets

`hfit.simulator()` is the marked model normalised to unit mean slope (input units in, input
units out), so the linear plant's `k` keeps the gain. Its loop at the largest amplitude:"""),
("code", """from fsmtune.controllers.base import NUMPY
from fsmtune.identify.hysteresis_models import mean_slope

model = hfit.simulator()
u = ts.input[::4] if SMALL else ts.input          # the log's own excitation
state, v = model.init_state(), []
for x in u:
    state, out = model.step(NUMPY, state, x)
    v.append(float(out))
v = np.array(v)
slope = mean_slope(u, v)
print(f"mean slope of the simulator's model on the log's input: {slope:.4f} (normalised to 1)")
assert abs(slope - 1) < 0.02
fig, ax = plt.subplots(figsize=(5, 4)); ax.plot(u, v, lw=0.8); ax.plot(u, u, "k:", lw=0.6)
ax.set_xlabel("u (V)"); ax.set_ylabel("v (V, normalised)"); ax.grid(alpha=0.3)"""),
])

out = Path(__file__).resolve().parents[1] / "notebooks"
nbf.write(nb01, out / "01_identify.ipynb")
nbf.write(nb02, out / "02_hysteresis.ipynb")

nb03 = nb([
("md", """# 03 — Tune the controllers and export the firmware

From the bundled logs to a tuned improved ADRC-ILC and its C, through the library API:
`fit_plant` → `split_delay` (the camera frame out of the identified delay) →
`identify_hysteresis` → `tune` (CasADi over the simulated sampled loop, `Ms ≤ 2`, robustness
variants) → `simulate` / `analyse_loop` → `export_c`, then the exported C is compiled and run in
the simulator's own loop against the Python controller.

The small size (`FSMTUNE_NB_SMALL=1`, the tests) tunes on one short scenario with a tiny solver
budget and without the robustness variants; the full size is the `paper-table1` set with the
default budget (minutes)."""),
("code", SMALL),
("code", """from fsmtune.data.frf import read_frf
from fsmtune.data.timeseries import read_timeseries
from fsmtune.identify.hysteresis import identify_hysteresis
from fsmtune.identify.plant_fit import fit_plant
from fsmtune.pipeline import example_inputs, split_delay

frf_path, log_path = example_inputs()
fit = fit_plant(read_frf(frf_path))
plant, D = split_delay(fit.plant, 1e-3)
print(f"identified delay {fit.plant.delay_s * 1e6:.1f} us = {D} camera frame(s) + {plant.delay_s * 1e6:.2f} us in the plant")
ts = read_timeseries(log_path)
hfit = identify_hysteresis(ts.slice(0, ts.n // 2) if SMALL else ts)
hyst = None if SMALL else hfit.simulator()     # the small size tunes without hysteresis (speed)
print(f"hysteresis: max width {hfit.max_width_pct:.1f} %, Bouc-Wen NRMSE {hfit.bw_nrmse_pct:.2f} %")"""),
("code", """from dataclasses import replace
from fsmtune.sim.scenarios import Scenario, Sine, get_scenarios
from fsmtune.tune.tuner import BUDGETS, tune

if SMALL:
    scenarios = (Scenario(name="ccd-20hz", topology="ccd", beam=(Sine(50.0, 20.0),), duration_s=0.4,
                          metric_start_s=0.3, noise_rms=0.1, delay_frames=D),)
    fast = dict(BUDGETS["fast"])
    budget = {**fast, **{k: v for k, v in dict(popsize=2, maxiter_global=1, ilc_popsize=2, ilc_maxiter=1).items() if k in fast}}
    robust = False
else:
    scenarios = get_scenarios("paper-table1", delay_frames=D)
    budget, robust = "default", True

result = tune(plant, "improved-adrc-ilc", scenarios, hyst, budget=budget, robust=robust,
              seed=0, on_reject="return")
print(result.summary())
ps = result.params
print({k: round(v, 5) for k, v in ps.gains.items()})
print(dict(ps.options))"""),
("md", """## Tuned against the paper's gains

`result.predicted` and `result.baseline` are exact (non-smooth) simulations with the run's noise
seed; the baseline is the paper's gains, which a 10 rad/s observer cannot make work against a
10–20 Hz beam disturbance (docs/model.md#reference-results)."""),
("code", """from IPython.display import Image
from fsmtune.report.figures import ilc_trials_figure, responses_figure, sensitivity_figure

windows = {sc.name: sc.metric_start_s for sc in scenarios}
Image(responses_figure([("improved-adrc-ilc (tuned)", result.predicted),
                        ("paper gains", result.baseline)], "µrad", windows))"""),
("code", """Image(ilc_trials_figure([("improved-adrc-ilc (tuned)", result.predicted)]))"""),
("code", """from fsmtune.sim.analysis import analyse_loop
from fsmtune.tune.tuner import baseline_params

la = analyse_loop(plant, ps, scenarios)
la0 = analyse_loop(plant, baseline_params("improved-adrc-ilc", plant, 1e-3, D, float("inf")), scenarios)
print(f"tuned: Ms = {la.ms:.3g}, gain margin {la.gain_margin:.3g}, phase margin {la.phase_margin_deg:.3g} deg")
freqs = [s.freq_hz for sc in scenarios for s in sc.beam]
Image(sensitivity_figure([("tuned", la), ("paper gains", la0)], freqs, 2.0))"""),
("code", """# the tuner's own acceptance: Ms of the linear part within the bound, ILC converging
assert result.accepted, result.reasons
assert la.stable and la.ms <= 2.0 + 1e-6
assert all(s.ilc_convergence_norm < 1 for s in result.predicted.scenarios)
# ... and what it buys: far below the paper's gains (which give ~40 µrad, docs/model.md#reference-results)
assert all(s.rmse < 0.5 * 35.4 for s in result.predicted.scenarios)"""),
("md", """## Export the firmware C and check it against Python

`export_c` writes `fsm_gains.h` (generated) and the shipped `fsm_ctrl.h` / `fsm_ctrl.c`. The ILC
trial length of the firmware is the least common multiple of the scenarios' trials (200 samples
for `paper-table1`). The C is compiled warning-free (`-Wall -Wextra -Wpedantic -Werror
-Wdouble-promotion -Wconversion`) into a shared library and run, through ctypes, inside the
simulator's loop on the same scenario and noise as the Python controller."""),
("code", """import math, tempfile
from pathlib import Path
from fsmtune.export import export_c
from fsmtune.export.cbuild import CController, build_shared, find_compiler, run_c_closed_loop

trial = 1
for sc in scenarios:
    trial = math.lcm(trial, sc.trial_len)
c_dir = Path(tempfile.mkdtemp(prefix="fsmtune-nb03-"))
files = export_c(ps, c_dir, ilc_trial_len=trial)
print([f.name for f in files])
print("\\n".join(files[0].read_text().splitlines()[:30]))"""),
("code", """from fsmtune.sim import run_numpy, scenario_data

sc = replace(scenarios[0], ilc_trial_len=trial)
if find_compiler() is None:
    print("no C compiler: skipped")
else:
    ctrl = CController(build_shared(c_dir))
    sd = scenario_data(plant, sc, 0)
    run_c = run_c_closed_loop(plant, ctrl, sd, hyst)
    run_py = run_numpy(plant, ps.with_gains(ilc_trial_len=float(trial)), sd, hyst)
    e_c, e_py = run_c.out[0], run_py.out[0]
    dev = float(np.max(np.abs(e_c - e_py)))
    print(f"{sc.name}: rmse C {np.sqrt(np.mean(e_c[-100:] ** 2)):.4g}, Python {np.sqrt(np.mean(e_py[-100:] ** 2)):.4g}; "
          f"max |e_C - e_Python| = {dev:.2e} µrad (float32 firmware vs float64)")
    assert dev < 1e-3  # float32 rounding only
    fig, ax = plt.subplots(figsize=(8, 3))
    ax.plot(sc.time, e_py, lw=0.8, label="Python")
    ax.plot(sc.time, e_c, "--", lw=0.8, label="exported C")
    ax.set_xlabel("t (s)"); ax.set_ylabel("error (µrad)"); ax.legend(); ax.grid(alpha=0.3)"""),
])
nbf.write(nb03, out / "03_tune_and_export.ipynb")
