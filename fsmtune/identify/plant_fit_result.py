"""The result of :func:`~fsmtune.identify.plant_fit.fit_plant`: :class:`PlantFit`, its
acceptance test, the ``plant.json`` document (docs/formats.md#plant-file) and the readable
report."""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .. import __version__
from ..plant import PlantModel
from .plant_fit_model import _model

__all__ = ["PlantFit", "DEFAULT_MAX_RMS_LOG_ERROR"]

#: acceptance test of a fit (``PlantFit.accepted``): rms complex log error (≈ 0.3 → ±2.6 dB / 17°).
DEFAULT_MAX_RMS_LOG_ERROR = 0.3


@dataclass(frozen=True)
class PlantFit:
    """Result of :func:`fit_plant`.

    Attributes
    ----------
    plant : PlantModel
        The fitted plant (``k``, ``wn_rad_s`` in rad/s, ``zeta``, ``delay_s`` in s): with
        several modes the whole modal model (``plant.modes``, ``plant.feedthrough``; ``k`` the
        low-frequency gain, ``wn_rad_s``/``zeta`` the dominant mode's).
    ci95 : dict
        ``{name: (lo, hi)}`` for ``k``, ``wn_rad_s``, ``zeta``, ``delay_s``; an entry is
        ``None`` when it could not be computed (see ``ci95_note``).
    ci95_note : str or None
        Why (some) intervals are missing or special, e.g. a parameter fixed or at its bound.
    metrics : dict
        ``rms_log_error`` (rms of the complex log residual, both parts), ``rms_mag_db``,
        ``rms_phase_deg``, ``max_abs_log_error``, ``n_points``, ``freq_range_hz``, ``n_params``,
        ``weighting``, ``delay_search`` (grid and chosen start), ``nfev``, ``status``,
        ``fit_time_s``.
    extra_modes : tuple of dict
        ``{"k", "wn_rad_s", "zeta"}`` of each mode but the dominant one (empty for a single
        mode); with a modal ``plant`` these are also in ``plant.modes``.
    source : dict or None
        ``{"file", "sha256"}`` of the FRF log.
    options : dict
        The options the fit ran with (``fmin_hz``, ``fmax_hz``, ``fit_delay``, ``weighting``,
        ``n_modes``).
    max_rms_log_error : float
        Acceptance threshold on ``metrics["rms_log_error"]``.
    covariance : dict or None
        ``{"names": [...], "matrix": ndarray}``: the covariance of every fitted parameter
        (``delay_s``, then ``k[i]``, ``wn_rad_s[i]``, ``zeta[i]`` of each mode i = 1.. in the
        order of ``plant.all_modes``, then ``feedthrough``), in their physical units; ``None``
        when it could not be computed.
    """

    plant: PlantModel
    ci95: dict
    metrics: dict
    ci95_note: str | None = None
    extra_modes: tuple = ()
    source: dict | None = None
    options: dict = field(default_factory=dict)
    max_rms_log_error: float = DEFAULT_MAX_RMS_LOG_ERROR
    covariance: dict | None = None

    # ------------------------------------------------------------------ model
    def freqresp(self, w_rad_s) -> np.ndarray:
        """Complex response of the whole fitted model (all modes) at ``w_rad_s`` (rad/s)."""
        if self.plant.is_modal or not self.extra_modes:
            return self.plant.freqresp(np.asarray(w_rad_s, dtype=float))
        # a document written before the plant carried its modes: mode 1 + extra_modes
        modes = [(self.plant.k, self.plant.wn_rad_s, self.plant.zeta)]
        modes += [(m["k"], m["wn_rad_s"], m["zeta"]) for m in self.extra_modes]
        return _model(np.asarray(w_rad_s, dtype=float), self.plant.delay_s, modes)

    @property
    def standard_errors(self) -> dict:
        """``{name: standard error}`` of every fitted parameter (names of ``covariance``);
        empty without a covariance."""
        if not self.covariance:
            return {}
        sd = np.sqrt(np.abs(np.diag(np.asarray(self.covariance["matrix"], dtype=float))))
        return dict(zip(self.covariance["names"], (float(v) for v in sd)))

    @property
    def correlation(self):
        """The correlation matrix of the fitted parameters (rows/columns in the order of
        ``covariance["names"]``), or ``None`` without a covariance."""
        if not self.covariance:
            return None
        c = np.asarray(self.covariance["matrix"], dtype=float)
        sd = np.sqrt(np.abs(np.diag(c)))
        sd[sd == 0] = 1.0
        return c / np.outer(sd, sd)

    @property
    def acceptance_issues(self) -> list:
        """Why the fit fails its own acceptance test (empty when accepted): not converged,
        ``rms_log_error > max_rms_log_error``, or ``k``/``wn``/``zeta`` not determined by the
        data (interval not computable or parameter on a bound of its search range)."""
        issues = []
        if not self.metrics.get("converged", False):
            issues.append(f"not converged ({self.metrics.get('status')})")
        e = self.metrics.get("rms_log_error")
        if e is None or not math.isfinite(e) or e > self.max_rms_log_error:
            issues.append(f"rms log error {e:.3g} > {self.max_rms_log_error:g}" if e is not None
                          else "no rms log error")
        undetermined = list(self.metrics.get("undetermined", []))
        undetermined += [n for n in ("k", "wn_rad_s", "zeta")
                         if n in self.ci95 and self.ci95[n] is None and n not in undetermined]
        if undetermined:
            issues.append(", ".join(undetermined) + " not determined by the data in this band")
        return issues

    @property
    def accepted(self) -> bool:
        """The fit's own acceptance test: :attr:`acceptance_issues` is empty."""
        return not self.acceptance_issues

    # ------------------------------------------------------------------ I/O
    def to_dict(self) -> dict:
        """The ``plant.json`` document (schema ``fsmtune.plant/1``, docs/formats.md#plant-file)."""
        p = self.plant
        fit = {"rms_log_error": self.metrics.get("rms_log_error"),
               "n_points": self.metrics.get("n_points"),
               "freq_range_hz": self.metrics.get("freq_range_hz")}
        fit.update({k: v for k, v in self.metrics.items() if k not in fit})
        fit["accepted"] = self.accepted
        fit["acceptance_issues"] = self.acceptance_issues
        fit["max_rms_log_error"] = self.max_rms_log_error
        if self.covariance:
            fit["covariance"] = {"names": list(self.covariance["names"]),
                                 "matrix": np.asarray(self.covariance["matrix"], dtype=float).tolist()}
        doc = {
            "schema": "fsmtune.plant/1", "version": __version__,
            "k": p.k, "wn_rad_s": p.wn_rad_s, "zeta": p.zeta, "delay_s": p.delay_s,
            "a0": p.a0, "a1": p.a1, "b": p.b,
            "ci95": {n: (None if v is None else [float(v[0]), float(v[1])])
                     for n, v in self.ci95.items()},
            "ci95_note": self.ci95_note,
            "fit": fit,
            "extra_modes": [dict(m) for m in self.extra_modes],
            "units": {"input": p.input_unit, "output": p.output_unit},
            "source": self.source,
            "options": dict(self.options),
        }
        if p.is_modal:
            pd = p.to_dict()
            doc["modes"], doc["feedthrough"] = pd["modes"], pd["feedthrough"]
        return doc

    @classmethod
    def from_dict(cls, d: dict) -> "PlantFit":
        """Inverse of :meth:`to_dict` (reads a ``plant.json`` document)."""
        if d.get("schema") != "fsmtune.plant/1":
            raise ValueError(f"not a plant document (schema {d.get('schema')!r})")
        plant = PlantModel.from_dict(d)
        fit = dict(d.get("fit") or {})
        fit.pop("accepted", None)
        fit.pop("acceptance_issues", None)
        thr = float(fit.pop("max_rms_log_error", DEFAULT_MAX_RMS_LOG_ERROR))
        if isinstance(fit.get("freq_range_hz"), list):
            fit["freq_range_hz"] = list(fit["freq_range_hz"])
        ci = {n: (None if v is None else (float(v[0]), float(v[1])))
              for n, v in (d.get("ci95") or {}).items()}
        cov = fit.pop("covariance", None)
        if cov is not None:
            names = [str(n) for n in cov["names"]]
            mat = np.asarray(cov["matrix"], dtype=float)
            if mat.shape != (len(names), len(names)):
                raise ValueError(f"fit.covariance: matrix of shape {mat.shape} for {len(names)} names")
            cov = {"names": names, "matrix": mat}
        return cls(plant=plant, ci95=ci, metrics=fit, ci95_note=d.get("ci95_note"),
                   extra_modes=tuple(dict(m) for m in d.get("extra_modes") or ()),
                   source=d.get("source"), options=dict(d.get("options") or {}),
                   max_rms_log_error=thr, covariance=cov)

    def fit_report(self) -> str:
        """A readable multi-line report: values, 95 % intervals, fit statistics."""
        p = self.plant
        m = self.metrics
        lines = ["[[Plant fit]]  k·wn²/(s² + 2·zeta·wn·s + wn²)·exp(−s·tau)"]
        src = (self.source or {}).get("file")
        if src:
            lines.append(f"    source           = {src}")
        fr = m.get("freq_range_hz") or [float("nan")] * 2
        lines.append(f"    points           = {m.get('n_points')} ({fr[0]:.4g} .. {fr[1]:.4g} Hz), "
                     f"weighting {m.get('weighting')}")
        lines.append(f"    rms log error    = {m.get('rms_log_error'):.4g}  "
                     f"({m.get('rms_mag_db'):.3g} dB, {m.get('rms_phase_deg'):.3g} deg rms)"
                     f"  -> {'accepted' if self.accepted else 'NOT accepted'} "
                     f"(limit {self.max_rms_log_error:g})")
        for issue in self.acceptance_issues:
            lines.append(f"    not accepted: {issue}")
        lines.append("[[Variables]]")
        fmt = {"k": ("k", p.k, "{:.6g}", ""),
               "wn_rad_s": ("wn", p.wn_rad_s, "{:.6g}", f" rad/s  ({p.wn_rad_s / 2 / math.pi:.5g} Hz)"),
               "zeta": ("zeta", p.zeta, "{:.5g}", ""),
               "delay_s": ("tau", p.delay_s * 1e6, "{:.5g}", " us")}
        for name, (label, val, f, unit) in fmt.items():
            ci = self.ci95.get(name)
            scale = 1e6 if name == "delay_s" else 1.0
            cis = ("[" + f.format(ci[0] * scale) + ", " + f.format(ci[1] * scale) + "]"
                   if ci is not None else "(not computed)")
            lines.append(f"    {label:<5}= {f.format(val):>12}  95% {cis}{unit}")
        lines.append(f"    a0 = {p.a0:.6g}  a1 = {p.a1:.6g}  b = {p.b:.6g}")
        if p.is_modal:
            se = self.standard_errors
            lines.append(f"[[Modes]]  {len(p.all_modes)} modes, feedthrough d = {p.feedthrough:.4g}"
                         + (f" ± {se['feedthrough']:.2g}" if "feedthrough" in se else "")
                         + "  (± one standard error)")
            for i, (k, wn, z) in enumerate(p.all_modes, start=1):
                def pm(name, scale=1.0):
                    v = se.get(f"{name}[{i}]")
                    return f" ± {v * scale:.2g}" if v is not None else ""
                dom = "  (dominant)" if (wn, z) == (p.wn_rad_s, p.zeta) else ""
                lines.append(f"    mode {i}: k = {k:.4g}{pm('k')}, f = {wn / 2 / math.pi:.5g}"
                             f"{pm('wn_rad_s', 1 / 2 / math.pi)} Hz, zeta = {z:.4g}{pm('zeta')}{dom}")
            corr = self.correlation
            if corr is not None and corr.shape[0] > 1:
                names = self.covariance["names"]
                iu = np.triu_indices(corr.shape[0], 1)
                j = int(np.argmax(np.abs(corr[iu])))
                lines.append(f"    largest correlation: {names[iu[0][j]]} / {names[iu[1][j]]} "
                             f"= {corr[iu][j]:+.3f}")
        else:
            for i, md in enumerate(self.extra_modes, start=2):
                lines.append(f"    mode {i}: k = {md['k']:.4g}, wn = {md['wn_rad_s']:.5g} rad/s "
                             f"({md['wn_rad_s'] / 2 / math.pi:.5g} Hz), zeta = {md['zeta']:.4g}")
        if self.ci95_note:
            lines.append(f"    note: {self.ci95_note}")
        return "\n".join(lines)
