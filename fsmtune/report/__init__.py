"""The per-unit HTML report (``report.html``): :class:`ReportData` in, self-contained HTML out.

matplotlib is imported only when figures are drawn (:func:`build_figures`).
"""
from .html import PAPER_TABLE1, ControllerRun, ReportData, build_figures, render_report

__all__ = ["ControllerRun", "ReportData", "build_figures", "render_report", "PAPER_TABLE1"]
