"""The HTML report and its figures, built from real results of the library (reduced size).

Checked: the 95 % model band holds the true plant (an independent truth: the FRF is synthetic),
the sensitivity curve peaks at the analysis' ``Ms``, the page is self-contained (every image
embedded, decodable PNG, nothing fetched), text is escaped, a failed unit's page says why, and
headless Chromium renders the page to a non-blank screenshot.
"""
import base64
import importlib.util
import re
import shutil
from pathlib import Path

import numpy as np
import pytest

from fsmtune.controllers.base import ParamSet
from fsmtune.data.frf import synthetic_frf
from fsmtune.identify.plant_fit import fit_plant
from fsmtune.plant import PAPER_PLANT
from fsmtune.report import ControllerRun, ReportData, build_figures, render_report
from fsmtune.report.figures import model_band, sensitivity_curve
from fsmtune.sim.analysis import analyse_loop
from fsmtune.sim.scenarios import Scenario, Sine
from fsmtune.sim.simulate import simulate

ROOT = Path(__file__).resolve().parents[1]
PNG = b"\x89PNG\r\n\x1a\n"
TRUTH = PAPER_PLANT.scaled(delay_add_s=1e-3)
SCS = tuple(Scenario(name=f"ccd-{f}hz", topology="ccd", beam=(Sine(50.0, float(f)),),
                     duration_s=0.5, metric_start_s=0.3, noise_rms=0.1, seed=i)
            for i, f in enumerate((10, 20)))


@pytest.fixture(scope="module")
def data():
    frf = synthetic_frf(TRUTH, np.geomspace(5, 5000, 150), noise=0.015, seed=4)
    fit = fit_plant(frf)
    plant = PAPER_PLANT  # the loop: the 1 ms is the camera frame
    runs = []
    for label, ps, role in (("integrator", ParamSet("integrator", gains={"k": plant.k}), "tuned"),
                            ("pid", ParamSet("pid"), "baseline")):
        runs.append(ControllerRun(label, ps.controller, role, None,
                                  simulate(plant, ps, SCS, seed=0), analyse_loop(plant, ps, SCS),
                                  file="params.json" if role == "tuned" else None))
    runs.append(ControllerRun("adrc", "adrc", "baseline", error="tuning failed <on purpose>"))
    d = ReportData(unit="unit <7> & co", frf=frf, fit=fit, scenarios=SCS, runs=tuple(runs),
                   commands=("fsmtune run u.csv --out o",), files=("plant.json", "report.html"),
                   inputs={"frf": {"file": "u.csv", "sha256": "ab" * 32}}, version="0.1.0")
    figs = build_figures(d)
    from dataclasses import replace

    return replace(d, figures=figs)


def test_model_band_contains_the_true_plant(data):
    w = np.geomspace(2 * np.pi * 5, 2 * np.pi * 5000, 300)
    lo, hi, plo, phi = model_band(data.fit, w)
    true_db = 20 * np.log10(np.abs(TRUTH.freqresp(w)))
    true_ph = np.degrees(np.unwrap(np.angle(TRUTH.freqresp(w))))
    inside = (true_db >= lo) & (true_db <= hi)
    assert inside.mean() > 0.8, inside.mean()
    ph_inside = (true_ph >= plo - 1e-9) & (true_ph <= phi + 1e-9)
    assert ph_inside.mean() > 0.8
    assert np.all(hi >= lo) and np.all(phi >= plo)
    # the band narrows with the intervals: a fit with no intervals has no band
    from dataclasses import replace

    assert model_band(replace(data.fit, ci95={**data.fit.ci95, "k": None}), w) is None


def test_sensitivity_curve_peaks_at_ms(data):
    la = data.runs[0].loop
    f, S = sensitivity_curve(la, n=4000)
    assert la.stable
    assert S.max() == pytest.approx(la.ms, rel=0.02)
    # at a disturbance frequency the curve is the analysis' predicted rejection
    i = np.argmin(np.abs(f - 10.0))
    assert S[i] == pytest.approx(la.rejection[10.0], rel=0.02)


def test_figures_are_pngs(data):
    assert set(data.figures) == {"bode", "responses", "sensitivity"}
    for png in data.figures.values():
        assert png[:8] == PNG and len(png) > 5000


def test_page_is_self_contained_and_escaped(data):
    html = render_report(data)
    srcs = re.findall(r'<img[^>]*src="([^"]+)"', html)
    assert len(srcs) == 3
    for s in srcs:
        assert s.startswith("data:image/png;base64,")
        assert base64.b64decode(s.split(",", 1)[1])[:8] == PNG
    assert not re.search(r'(src|href)="https?:', html)
    assert "unit &lt;7&gt; &amp; co" in html and "<7>" not in html
    assert "tuning failed &lt;on purpose&gt;" in html
    # the comparison shows the simulated numbers, to 3 significant digits
    s = data.runs[0].sim["ccd-20hz"]
    assert f"{s.rmse:.3g} / {s.max_abs:.3g}" in html
    assert "fsmtune run u.csv --out o" in html and "OK" in html


def test_failed_unit_page_says_why(data):
    from dataclasses import replace

    d = replace(data, status="rejected", reason="plant fit not accepted (rms log error 0.9 > 0.3)",
                runs=(), figures={"bode": data.figures["bode"]})
    html = render_report(d)
    assert "NOT OK" in html and "rms log error 0.9 &gt; 0.3" in html
    assert html.count("data:image/png;base64,") == 1
    # an empty result renders too (bad input before any step)
    html = render_report(ReportData(unit="x", status="error", reason="x.csv, row 3: bad"))
    assert "bad input (exit 2)" in html and "x.csv, row 3: bad" in html


@pytest.mark.skipif(not (Path("/usr/bin/chromium").exists() or shutil.which("chromium")),
                    reason="chromium not installed")
def test_chromium_renders_the_report(data, tmp_path):
    spec = importlib.util.spec_from_file_location("check_report", ROOT / "scripts" / "check_report.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    page = tmp_path / "report.html"
    page.write_text(render_report(data), encoding="utf-8")
    assert mod.check_html(page) == []
    shot = tmp_path / "shot.png"
    assert mod.main([str(page), "--out", str(shot), "--height", "2400"]) == 0
    import matplotlib.image as mpimg

    img = mpimg.imread(shot)
    assert img.shape[1] == 1280 and img.shape[0] == 2400
    # not blank: the page has text and figures, so the pixels vary, and the top band (title,
    # status) differs from the figures further down
    gray = img[..., :3].mean(axis=2)
    assert gray.std() > 0.05
    assert (gray < 0.5).mean() > 0.005  # dark pixels: text and plot lines


def test_a_baseline_that_beats_the_delivered_set_is_named_in_the_banner():
    from types import SimpleNamespace as NS

    from fsmtune.report.html import outperformed_by
    from fsmtune.report.html_sections import _section_status

    def sim(*rmse):
        return NS(scenarios=[NS(name=f"s{i}", rmse=r, diverged=False) for i, r in enumerate(rmse)])

    delivered, better, worse = sim(1.0, 2.0), sim(0.5, 3.0), sim(2.0, 4.0)
    assert outperformed_by(delivered, [("pid", better), ("adrc", worse)]) == {"s0": {"pid": 0.5}}
    assert outperformed_by(delivered, [("adrc", worse), ("x", None)]) == {}
    runs = [NS(kind="improved-adrc-ilc", role="tuned", error=None, rejected=None, sim=delivered,
               file="params.json"),
            NS(kind="pid", role="baseline", error=None, rejected=None, sim=better, file=None)]
    html = _section_status(NS(status="ok", runs=runs, reason=None))
    assert "a baseline beats the delivered set on 1 scenario" in html and "s0: pid 0.5" in html
    assert "status warn" in html
    runs[1].sim = worse
    assert "status ok" in _section_status(NS(status="ok", runs=runs, reason=None))


class _Failing:
    """An executor whose every task fails, as on a lost worker."""

    def submit(self, fn, *args, **kw):
        from concurrent.futures import Future

        fut = Future()
        fut.set_exception(RuntimeError("worker lost"))
        return fut


class _Recording:
    """A pool that keeps the futures of the tasks given to it."""

    def __init__(self, ex):
        self.ex, self.futs = ex, []

    def submit(self, fn, *args, **kw):
        fut = self.ex.submit(fn, *args, **kw)
        self.futs.append((fn.__name__, fut))
        return fut


def test_figures_drawn_on_a_pool_are_the_ones_drawn_here(data):
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    with ProcessPoolExecutor(2, mp_context=multiprocessing.get_context("spawn")) as ex:
        rec = _Recording(ex)
        pooled = build_figures(data, executor=rec)
    # every figure but the last was drawn there, without an error
    assert [n for n, _ in rec.futs] == [f"{n}_figure" for n in list(data.figures)[:-1]]
    assert all(f.exception() is None for _, f in rec.futs)
    assert list(pooled) == list(data.figures)  # the same figures, in the same order
    assert pooled == data.figures  # and the same PNG bytes
    # a task that fails on the pool is drawn here
    assert build_figures(data, executor=_Failing()) == data.figures
