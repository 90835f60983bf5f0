"""The sections of ``report.html``: one function per section, each ``ReportData -> HTML``
(an empty string when it has nothing to show), with the small HTML helpers they share.

Internal to :func:`fsmtune.report.html.render_report`, which joins them in page order: status,
inputs, plant identification, hysteresis, comparison (Table-1 style), time responses, ILC,
sensitivity, robustness, solver statistics, files and the reproduce commands.
"""
from __future__ import annotations

import base64
import html
import math

from .html_data import PAPER_TABLE1, ReportData, outperformed_by, scenario_freqs_hz

__all__: list = []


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
    on_data = False
    for r in runs:
        la = r.loop
        rows.append([_e(r.label), "yes" if la.stable else '<span class="div">no</span>',
                     _num(la.ms if la.stable else math.inf), _num(la.mt if la.stable else math.inf),
                     _num(la.gain_margin), _num(la.phase_margin_deg)]
                    + [_num(la.rejection.get(f)) for f in freqs])
        dd = getattr(la, "data", None)
        if dd is not None:
            on_data = True
            rows.append([_e(r.label) + " — on the measured FRF", "", _num(dd.ms), "–",
                         _num(dd.gain_margin), _num(dd.phase_margin_deg)]
                        + [_num(dd.rejection.get(f)) for f in freqs])
    note = (" Rows “on the measured FRF” close the same loop on the measurement itself (the "
            "sampled, aliased data completed by the model outside the measured band); the tuner "
            "and the acceptance test hold the worse of the two Ms to the limit."
            if on_data else "")
    return ("<h2>Sensitivity</h2>" + _img(d, "sensitivity", "sensitivity plot")
            + "<p>Linear part of each loop (switching and fractional terms of the sliding-mode "
              "law left out); |S| at a scenario frequency is the predicted rejection." + note
            + "</p>" + _table(head, rows))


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


def _section_firmware(d: ReportData) -> str:
    fc = d.firmware_check
    if not fc:
        return ""
    if "skipped" in fc:
        return f"<h2>Firmware check</h2><p class='muted'>not run: {_e(fc['skipped'])}</p>"
    rows = [[_e(name), _num(v.get("predicted_rmse")), _num(v.get("c_rmse")),
             "–" if v.get("rel_diff") is None else f"{100 * v['rel_diff']:+.2f} %"]
            for name, v in fc.get("scenarios", {}).items()]
    return ("<h2>Firmware check</h2><p>The exported C (compiled with "
            f"<code>{_e(fc.get('compiler', ''))}</code>) run as the controller of the unit's own "
            "sampled loop — the whole identified plant, its delay and camera frames, the scenarios' "
            "noise and seed — against the prediction of <code>params.json</code>.</p>"
            + _table(["scenario", "predicted RMSE", "C RMSE", "difference"], rows))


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
