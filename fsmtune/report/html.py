"""``report.html``: one self-contained page per unit (figures embedded as base64 PNG).

:func:`render_report` turns a :class:`ReportData` — the results of the pipeline's steps, any of
which may be missing when an earlier step failed — into HTML text; :func:`build_figures` draws
the figures (matplotlib, lazily) that the page embeds. Nothing here writes a file: the pipeline
writes the page atomically after everything succeeded (or, for a unit that failed its
acceptance test, writes the page that says why).

Sections: status (and the reason of a failure), inputs, plant identification (Bode plot of
measurement and fit with its 95 % band, parameter table with intervals), hysteresis (loops and
both models), the Table-1-style comparison of every controller, time responses per scenario
(tuned vs baselines), ILC error per trial and the lifted convergence norm, sensitivity with the
scenario frequencies marked, robustness variants, solver statistics, files written, and the
exact commands that reproduce the run.
"""
from __future__ import annotations

import base64
import html
import math
from dataclasses import dataclass, field

__all__ = ["outperformed_by", "ControllerRun", "ReportData", "build_figures", "render_report", "PAPER_TABLE1"]

#: The paper's Table 1 (hardware, µrad): kind -> {scenario: (rmse, max)} (docs/model.md#reference-results).
PAPER_TABLE1 = {
    "adrc": {"ccd-5hz": (0.75, 1.54), "ccd-10hz": (1.50, 2.24), "ccd-15hz": (2.45, 3.95),
             "ccd-20hz": (3.96, 6.03)},
    "improved-adrc": {"ccd-5hz": (0.57, 1.22), "ccd-10hz": (0.91, 1.75),
                      "ccd-15hz": (1.31, 2.41), "ccd-20hz": (1.73, 2.99)},
    "improved-adrc-ilc": {"ccd-5hz": (0.37, 0.91), "ccd-10hz": (0.60, 1.06),
                          "ccd-15hz": (0.84, 1.50), "ccd-20hz": (1.14, 1.93)},
}


@dataclass(frozen=True)
class ControllerRun:
    """One controller's results, as the report shows them.

    Attributes
    ----------
    label : str
        Row/legend label, e.g. ``"improved-adrc-ilc"`` or ``"paper gains (improved-adrc-ilc)"``.
    kind : str
        Controller kind.
    role : {"tuned", "baseline", "reference"}
        ``tuned``: the default kind the run delivers; ``baseline``: another kind tuned by the same
        tuner for comparison; ``reference``: a fixed set (the paper's gains), not tuned.
    params_doc : dict or None
        Its ``params.json`` document (``predicted``, ``robustness``, ``solver`` when tuned).
    sim : SimResult or None
        The simulation with time series (for the figures).
    loop : LoopAnalysis or None
        Linear analysis (``Ms``, margins, ``|S|``).
    error : str or None
        Why this controller has no result at all (bad option, tuner error, ...).
    rejected : str or None
        The result exists but failed its acceptance test: the reasons (shown beside it).
    file : str or None
        The parameter file written for it (name in the output directory).
    """

    label: str
    kind: str
    role: str = "tuned"
    params_doc: dict | None = None
    sim: object = None
    loop: object = None
    error: str | None = None
    rejected: str | None = None
    file: str | None = None


@dataclass(frozen=True)
class ReportData:
    """Everything a unit's report shows; every result field may be ``None``.

    Attributes
    ----------
    unit : str
        Name of the unit (the FRF log's stem).
    status : {"ok", "rejected", "error"}
        ``rejected``: a step failed its acceptance test (exit 3); ``error``: bad input (exit 2).
    reason : str or None
        Why, when not ``ok``.
    frf, fit : FRF and PlantFit, optional
    ts, hysteresis : TimeSeries and HysteresisFit, optional
    scenarios : tuple of Scenario
    runs : tuple of ControllerRun
        The delivered (``tuned``) set first, then baselines and references.
    max_sensitivity : float or None
        The tuner's ``Ms`` bound (drawn on the sensitivity plot).
    commands : tuple of str
        Shell commands that reproduce the run.
    files : tuple of str
        Files the run writes (names relative to the output directory).
    timings : dict
        Wall time of each step (s).
    inputs : dict
        ``{"frf": {"file", "sha256"}, "hysteresis_log": {...}}``.
    version : str
    figures : dict
        Name -> PNG bytes (from :func:`build_figures`).
    """

    unit: str
    status: str = "ok"
    reason: str | None = None
    frf: object = None
    fit: object = None
    ts: object = None
    hysteresis: object = None
    scenarios: tuple = ()
    runs: tuple = ()
    max_sensitivity: float | None = 2.0
    commands: tuple = ()
    files: tuple = ()
    timings: dict = field(default_factory=dict)
    inputs: dict = field(default_factory=dict)
    version: str = ""
    figures: dict = field(default_factory=dict)


# ----------------------------------------------------------------------------------- figures

def scenario_freqs_hz(scenarios) -> list:
    """The beam (ccd) or reference (tracking) frequencies of the scenarios, in Hz."""
    out = []
    for sc in scenarios:
        sines = sc.beam if sc.topology == "ccd" else sc.reference
        out += [float(s.freq_hz) for s in sines if s.freq_hz > 0]
    return sorted(set(out))


def build_figures(data: ReportData, dpi: int = 90) -> dict:
    """Draw the report's figures for ``data``; returns ``{name: PNG bytes}``.

    Names: ``bode``, ``hysteresis``, ``responses``, ``ilc``, ``sensitivity`` (each only when
    its inputs exist; docs/formats.md#run-summary).

    Parameters
    ----------
    data : ReportData
        What the report shows (the fit, the hysteresis log and fit, the runs, the scenarios).
    dpi : int
        Resolution of every PNG (dots per inch; default 90).

    Returns
    -------
    dict
        ``{name: PNG bytes}``.
    """
    from . import figures as F

    figs = {}
    unit_out = (data.fit.plant.output_unit if data.fit is not None else "") or "µrad"
    if data.frf is not None and data.fit is not None:
        figs["bode"] = F.bode_figure(data.frf, data.fit, dpi=dpi)
    if data.ts is not None and data.hysteresis is not None:
        figs["hysteresis"] = F.hysteresis_figure(data.ts, data.hysteresis, dpi=dpi)
    with_sim = [(r.label, r.sim) for r in data.runs if r.sim is not None]
    if with_sim:
        windows = {sc.name: sc.metric_start_s for sc in data.scenarios}
        figs["responses"] = F.responses_figure(with_sim, unit_out, windows, dpi=dpi)
    # ILC runs with a learning curve to show (a run diverged from its first trial has none)
    ilc = [(lab, s) for lab, s in with_sim
           if any(x.trial_rmse and sum(math.isfinite(v) for v in x.trial_rmse) >= 2
                  for x in s.scenarios)]
    if ilc:
        figs["ilc"] = F.ilc_trials_figure(ilc, unit_out, dpi=dpi)
    loops = [(r.label, r.loop) for r in data.runs if r.loop is not None]
    if loops:
        figs["sensitivity"] = F.sensitivity_figure(loops, scenario_freqs_hz(data.scenarios),
                                                   data.max_sensitivity, dpi=dpi)
    return figs


# ----------------------------------------------------------------------------------- HTML

_CSS = """
body{font-family:system-ui,-apple-system,"Segoe UI",Roboto,sans-serif;max-width:1100px;
margin:1.5em auto;padding:0 1em;color:#222;line-height:1.4}
h1{font-size:1.6em;margin-bottom:.2em}h2{font-size:1.25em;border-bottom:1px solid #ccc;
padding-bottom:.2em;margin-top:1.6em}h3{font-size:1.05em}
table{border-collapse:collapse;margin:.6em 0;font-size:.9em}
th,td{border:1px solid #ccc;padding:.25em .5em;text-align:right}
th{background:#f2f2f2}td.l,th.l{text-align:left}
tr.tuned td{background:#fff6e8;font-weight:600}
.status{padding:.6em 1em;border-radius:4px;margin:1em 0;font-weight:600}
.ok{background:#e6f4ea;border:1px solid #8bc79a}.bad{background:#fdecea;border:1px solid #e08a80}
.warn{background:#fff4e5;border:1px solid #e0a050}
img{max-width:100%;border:1px solid #eee}
pre{background:#f6f8fa;padding:.7em;overflow-x:auto;font-size:.85em}
.muted{color:#666;font-size:.9em}.div{color:#b00020;font-weight:600}
"""


def _e(x) -> str:
    return html.escape(str(x))


def _num(v, fmt="{:.3g}") -> str:
    if v is None:
        return "–"
    try:
        f = float(v)
    except (TypeError, ValueError):
        return _e(v)
    if math.isinf(f):
        return "∞"
    if math.isnan(f):
        return "–"
    return fmt.format(f)


def _img(data: ReportData, name: str, alt: str) -> str:
    png = data.figures.get(name)
    if not png:
        return f'<p class="muted">(no {_e(alt)} figure)</p>'
    b64 = base64.b64encode(png).decode("ascii")
    return f'<p><img alt="{_e(alt)}" src="data:image/png;base64,{b64}"></p>'


def _table(head, rows, left_cols=1, row_classes=None) -> str:
    out = ["<table><tr>" + "".join(f'<th class="{"l" if i < left_cols else ""}">{h}</th>'
                                   for i, h in enumerate(head)) + "</tr>"]
    for j, r in enumerate(rows):
        cls = f' class="{row_classes[j]}"' if row_classes and row_classes[j] else ""
        out.append(f"<tr{cls}>" + "".join(f'<td class="{"l" if i < left_cols else ""}">{c}</td>'
                                          for i, c in enumerate(r)) + "</tr>")
    out.append("</table>")
    return "\n".join(out)


def outperformed_by(delivered_sim, baselines) -> dict:
    """``{scenario: {kind: rmse}}``: the baselines whose RMSE is lower than the delivered set's
    on a scenario (empty when the delivered set is at least as good everywhere).

    Parameters
    ----------
    delivered_sim : SimResult or None
        The delivered set's simulation.
    baselines : iterable of (str, SimResult or None)
        Each tuned baseline's kind and simulation (``None`` for one without a result).
    """
    out = {}
    if delivered_sim is None:
        return out
    mine = {s.name: s.rmse for s in delivered_sim.scenarios}
    for kind, sim in baselines:
        for s in (sim.scenarios if sim is not None else ()):
            if s.name in mine and not s.diverged and s.rmse < mine[s.name]:
                out.setdefault(s.name, {})[kind] = float(s.rmse)
    return out


def _section_status(d: ReportData) -> str:
    if d.status == "ok":
        tuned = next((r for r in d.runs if r.role == "tuned" and r.error is None), None)
        msg = "all steps passed their acceptance tests"
        if tuned is not None:
            msg += f"; delivered controller: {tuned.kind} ({tuned.file or 'params.json'})"
        beaten = outperformed_by(tuned.sim if tuned is not None else None,
                                 [(r.kind, r.sim) for r in d.runs
                                  if r.role == "baseline" and r.error is None and not r.rejected])
        if beaten:
            worse = "; ".join(f"{sc}: {', '.join(f'{k} {v:.3g}' for k, v in ks.items())}"
                              for sc, ks in beaten.items())
            return (f'<div class="status warn">OK, but a baseline beats the delivered set on '
                    f'{len(beaten)} scenario(s) — {_e(worse)} (RMSE) — {_e(msg)}</div>')
        return f'<div class="status ok">OK — {_e(msg)}</div>'
    what = "failed its acceptance test (exit 3)" if d.status == "rejected" else "bad input (exit 2)"
    return (f'<div class="status bad">NOT OK — {_e(what)}: {_e(d.reason or "")}</div>')


def _section_inputs(d: ReportData) -> str:
    rows = []
    for key, label in (("frf", "FRF log"), ("hysteresis_log", "hysteresis log")):
        src = d.inputs.get(key)
        if src:
            rows.append([label, _e(src.get("file", "")), f"<code>{_e(src.get('sha256', ''))}</code>"])
    if not rows:
        return ""
    return "<h2>Inputs</h2>" + _table(["input", "file", "sha256"], rows, left_cols=3)


def _section_plant(d: ReportData) -> str:
    if d.fit is None:
        return ""
    fit, p = d.fit, d.fit.plant
    ci = fit.ci95

    def row(label, name, val, scale=1.0, unit=""):
        c = ci.get(name)
        cis = "not computed" if c is None else f"[{c[0] * scale:.5g}, {c[1] * scale:.5g}]"
        return [label, f"{val * scale:.5g}", cis, unit]

    rows = [row("k", "k", p.k, unit=f"{_e(p.output_unit)}/{_e(p.input_unit)}"),
            row("wn", "wn_rad_s", p.wn_rad_s, unit=f"rad/s ({p.wn_rad_s / 2 / math.pi:.4g} Hz)"),
            row("zeta", "zeta", p.zeta),
            row("tau (delay)", "delay_s", p.delay_s, 1e6, "µs")]
    m = fit.metrics
    fr = m.get("freq_range_hz") or [math.nan, math.nan]
    note = f"<p class='muted'>note: {_e(fit.ci95_note)}</p>" if fit.ci95_note else ""
    stats = (f"<p>{m.get('n_points')} points, {fr[0]:.4g}–{fr[1]:.4g} Hz; rms log error "
             f"{_num(m.get('rms_log_error'))} ({_num(m.get('rms_mag_db'))} dB, "
             f"{_num(m.get('rms_phase_deg'))}° rms) — "
             f"{'accepted' if fit.accepted else '<span class=div>not accepted</span>'} "
             f"(limit {fit.max_rms_log_error:g}). a0 = {p.a0:.4g}, a1 = {p.a1:.4g}, "
             f"b = {p.b:.4g}.</p>")
    extra = ""
    if fit.extra_modes:
        extra = "<p>extra modes: " + "; ".join(
            f"k = {md['k']:.3g}, fn = {md['wn_rad_s'] / 2 / math.pi:.4g} Hz, zeta = {md['zeta']:.3g}"
            for md in fit.extra_modes) + "</p>"
    return ("<h2>Plant identification</h2>"
            "<p>Model <code>k·wn²/(s² + 2·zeta·wn·s + wn²)·e^(−s·tau)</code> fitted to the FRF "
            "(complex log residual); the band is the model's 95 % band from the parameter "
            "intervals.</p>"
            + _img(d, "bode", "Bode plot of measurement and fit")
            + _table(["parameter", "value", "95 % interval", "unit"], rows) + stats + extra + note)


def _section_hysteresis(d: ReportData) -> str:
    h = d.hysteresis
    if h is None:
        return ("<h2>Hysteresis</h2><p class='muted'>No hysteresis log given: the loops are "
                "simulated without hysteresis (run with <code>--hysteresis-log LOG.csv</code>).</p>")
    rows = [[f"{l.amplitude:.4g}", f"{l.width_pct:.2f}", f"{l.area:.4g}", str(l.n_cycles)]
            for l in h.loops]
    bw = h.bouc_wen
    models = _table(
        ["model", "parameters", "NRMSE (%)", "RMSE"],
        [["Bouc–Wen", _e(f"d_p={bw.d_p:.4g}, alpha={bw.alpha:.3g}, beta={bw.beta:.3g}, "
                         f"gamma={bw.gamma:.3g}, n={bw.n:.3g}"),
          f"{h.bw_nrmse_pct:.2f}", f"{h.bw_rmse:.3g}"],
         ["Prandtl–Ishlinskii", _e(f"{len(h.pi.weights)} play operators (exact inverse available)"),
          f"{h.pi_nrmse_pct:.2f}", f"{h.pi_rmse:.3g}"]], left_cols=2)
    return ("<h2>Hysteresis</h2>" + _img(d, "hysteresis", "hysteresis loops and models")
            + _table([f"amplitude ({_e(h.input_unit)})", "width (% of p-p)",
                      f"area ({_e(h.input_unit)}·{_e(h.output_unit)})", "cycles"], rows,
                     left_cols=0)
            + f"<p>max width {h.max_width_pct:.2f} %; the simulator uses the "
              f"<b>{_e(h.simulator_model)}</b> model (normalised to unit mean slope).</p>"
            + models)


def _ilc_norms(run) -> list:
    if run.sim is None:
        return []
    return [s.ilc_convergence_norm for s in run.sim.scenarios if s.ilc_convergence_norm is not None]


def _section_comparison(d: ReportData) -> str:
    names = [sc.name for sc in d.scenarios]
    if not d.runs:
        return ""
    head = ["controller", "role"] + [f"{_e(n)}<br>RMSE / max" for n in names] + \
        ["Ms", "ILC norm (max)", "params"]
    rows, cls = [], []
    for r in d.runs:
        role = _e(r.role) + (f'<br><span class="div">not accepted</span>' if r.rejected else "")
        cells = [_e(r.label), role]
        if r.error is not None:
            cells += [f'<span class="div">{_e(r.error)}</span>'] + [""] * (len(names) - 1)
        else:
            for n in names:
                try:
                    s = r.sim[n] if r.sim is not None else None
                except KeyError:
                    s = None
                if s is None:
                    cells.append("–")
                elif s.diverged:
                    cells.append('<span class="div">diverged</span>')
                else:
                    cells.append(f"{s.rmse:.3g} / {s.max_abs:.3g}")
        if r.error is not None and not names:
            cells.append(f'<span class="div">{_e(r.error)}</span>')
        ms = None if r.loop is None else (r.loop.ms if r.loop.stable else math.inf)
        cells.append(_num(ms))
        norms = _ilc_norms(r)
        cells.append(_num(max(norms)) if norms else "–")
        cells.append(_e(r.file or ""))
        rows.append(cells)
        cls.append("tuned" if r.role == "tuned" else "")
    unit = (d.fit.plant.output_unit if d.fit is not None else "") or "µrad"
    notes = "".join(f"<p class='muted'><b>{_e(r.label)}</b> not accepted: {_e(r.rejected)}</p>"
                    for r in d.runs if r.rejected)
    out = ("<h2>Comparison of the controllers (Table-1 style)</h2>"
           f"<p>Simulated closed loops (exact ZOH plant, camera delay, noise"
           f"{', hysteresis' if d.hysteresis is not None else ''}); RMSE and max |error| in "
           f"{_e(unit)} over each scenario's metric window. Ms: sensitivity peak of the linear "
           "part.</p>" + _table(head, rows, left_cols=2, row_classes=cls) + notes)
    if names and all(n in PAPER_TABLE1["adrc"] for n in names):
        prow = [[_e(k), "paper, hardware"] + [f"{v[n][0]:.2f} / {v[n][1]:.2f}" for n in names]
                for k, v in PAPER_TABLE1.items()]
        out += ("<h3>For reference: the paper's Table 1 (hardware, µrad)</h3>"
                + _table(["controller", "source"] + [_e(n) for n in names], prow, left_cols=2))
    return out


def _section_responses(d: ReportData) -> str:
    if "responses" not in d.figures:
        return ""
    return ("<h2>Time responses per scenario</h2><p>Residual error over the metric window: the "
            "delivered (tuned) controller against the baselines.</p>"
            + _img(d, "responses", "time responses per scenario"))


def _section_ilc(d: ReportData) -> str:
    runs = [r for r in d.runs if _ilc_norms(r)]
    if not runs:
        return ""
    names = [sc.name for sc in d.scenarios]
    rows = []
    for r in runs:
        cells = [_e(r.label)]
        for n in names:
            try:
                s = r.sim[n]
            except KeyError:
                cells.append("–")
                continue
            conv = "" if s.ilc_convergence_norm is None else (
                " ✓" if s.ilc_convergence_norm < 1 else " ✗")
            first = s.trial_rmse[0] if s.trial_rmse else None
            last = s.trial_rmse[-1] if s.trial_rmse else None
            cells.append(f"{_num(s.ilc_convergence_norm)}{conv}<br>"
                         f"<span class='muted'>trial 1 → {len(s.trial_rmse or ())}: "
                         f"{_num(first)} → {_num(last)}</span>")
        rows.append(cells)
    return ("<h2>Iterative learning control</h2>"
            + _img(d, "ilc", "ILC error per trial")
            + "<p>Lifted convergence norm ‖Q·(I − L·G)‖₂ per scenario (below 1: the trials "
              "converge monotonically, eq. 30 in lifted form; docs/controllers.md#convergence-norm), and the RMS error of "
              "the first and last trial.</p>"
            + _table(["controller"] + [_e(n) for n in names], rows))


def _section_sensitivity(d: ReportData) -> str:
    runs = [r for r in d.runs if r.loop is not None]
    if not runs:
        return ""
    freqs = scenario_freqs_hz(d.scenarios)
    head = ["controller", "stable", "Ms", "Mt", "gain margin", "phase margin (deg)"] + \
        [f"|S| at {f:g} Hz" for f in freqs]
    rows = []
    for r in runs:
        la = r.loop
        rows.append([_e(r.label), "yes" if la.stable else '<span class="div">no</span>',
                     _num(la.ms if la.stable else math.inf), _num(la.mt if la.stable else math.inf),
                     _num(la.gain_margin), _num(la.phase_margin_deg)]
                    + [_num(la.rejection.get(f)) for f in freqs])
    return ("<h2>Sensitivity</h2>" + _img(d, "sensitivity", "sensitivity plot")
            + "<p>Linear part of each loop (switching and fractional terms of the sliding-mode "
              "law left out); |S| at a scenario frequency is the predicted rejection.</p>"
            + _table(head, rows))


def _variant_rmse(v) -> str:
    r = v.get("rmse")
    if isinstance(r, dict):
        return ", ".join(f"{_e(k)}: {_num(x)}" for k, x in r.items())
    if isinstance(r, (list, tuple)):
        return ", ".join(_num(x) for x in r)
    return _num(r)


def _section_robustness(d: ReportData) -> str:
    blocks = []
    for r in d.runs:
        rob = (r.params_doc or {}).get("robustness")
        if not rob:
            continue
        variants = rob.get("variants") or []
        rows = [[_e(v.get("name", "")),
                 '<span class="div">yes</span>' if v.get("diverged") else "no",
                 _variant_rmse(v)] for v in variants if isinstance(v, dict)]
        extra = {k: v for k, v in rob.items() if k not in ("variants",) and not isinstance(v, (dict, list))}
        head = "; ".join(f"{_e(k)} = {_num(v) if isinstance(v, (int, float)) else _e(v)}"
                         for k, v in extra.items())
        blocks.append(f"<h3>{_e(r.label)}</h3><p>{head}</p>"
                      + (_table(["variant", "diverged", "RMSE per scenario"], rows, left_cols=1)
                         if rows else ""))
    if not blocks:
        return ""
    return ("<h2>Robustness</h2><p>Each tuned set re-simulated on the plant variants of "
            "docs/model.md#robustness-variants (k ×0.7/×1.3, wn ×0.8/×1.2, one extra frame of delay).</p>"
            + "".join(blocks))


def _section_solver(d: ReportData) -> str:
    rows_src = [(r, (r.params_doc or {}).get("solver")) for r in d.runs]
    rows_src = [(r, s) for r, s in rows_src if isinstance(s, dict)]
    if not rows_src:
        return ""
    keys = []
    for _, s in rows_src:
        for k, v in s.items():
            if k not in keys and not isinstance(v, (dict, list)):
                keys.append(k)
    rows = [[_e(r.label)] + [_num(s.get(k), "{:.4g}") if isinstance(s.get(k), (int, float))
                             and not isinstance(s.get(k), bool) else _e(s.get(k, "–"))
                             for k in keys] for r, s in rows_src]
    return ("<h2>Solver statistics</h2>" + _table(["controller"] + [_e(k) for k in keys], rows))


def _section_files(d: ReportData) -> str:
    out = ""
    if d.files:
        out += "<h2>Files</h2><ul>" + "".join(f"<li><code>{_e(f)}</code></li>" for f in d.files) + "</ul>"
    if d.timings:
        out += ("<p class='muted'>wall time: " + ", ".join(f"{_e(k)} {v:.1f} s"
                                                         for k, v in d.timings.items()) + "</p>")
    if d.commands:
        out += ("<h2>Reproduce</h2><p>The whole run, then the same steps one command at a time "
                "(the files they write are the ones above):</p><pre>"
                + "\n".join(_e(c) for c in d.commands) + "</pre>")
    return out


def render_report(data: ReportData) -> str:
    """The HTML page for ``data`` (figures taken from ``data.figures``)."""
    title = f"fsmtune report — {data.unit}"
    body = [f"<h1>{_e(title)}</h1>",
            f"<p class='muted'>fsmtune {_e(data.version)}</p>",
            _section_status(data), _section_inputs(data), _section_plant(data),
            _section_hysteresis(data) if data.fit is not None else "",
            _section_comparison(data), _section_responses(data), _section_ilc(data),
            _section_sensitivity(data), _section_robustness(data), _section_solver(data),
            _section_files(data)]
    return ("<!DOCTYPE html>\n<html lang='en'><head><meta charset='utf-8'>"
            f"<title>{_e(title)}</title><style>{_CSS}</style></head><body>\n"
            + "\n".join(b for b in body if b) + "\n</body></html>\n")
