#!/usr/bin/env python3
"""Render a ``report.html`` in headless Chromium and save a screenshot (a rendering check).

Usage::

    python scripts/check_report.py demo/report.html [--out report.png] [--height 4000]

Besides the screenshot, the script checks what a browser needs from the file: it exists, every
``<img>`` is embedded (``data:image/png;base64``) and decodes to a PNG, and no resource is
fetched from elsewhere (the page is self-contained). Chromium runs with a fresh profile in a
temporary directory and with networking features off. Exit 0 when the screenshot was written
and the checks passed, 1 otherwise (with the reason on stderr).
"""
from __future__ import annotations

import argparse
import base64
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

CHROMIUM = ("/usr/bin/chromium", "chromium", "chromium-browser", "google-chrome")
FLAGS = ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync",
         "--hide-scrollbars")
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def find_chromium() -> str | None:
    for c in CHROMIUM:
        p = shutil.which(c) or (c if Path(c).exists() else None)
        if p:
            return p
    return None


def check_html(path: Path) -> list:
    """Problems of the page as a self-contained report (empty list: none)."""
    text = path.read_text(encoding="utf-8")
    problems = []
    imgs = re.findall(r"<img[^>]*src=\"([^\"]+)\"", text)
    if not imgs:
        problems.append("no <img> in the page")
    for src in imgs:
        m = re.match(r"data:image/png;base64,(.*)$", src, re.S)
        if not m:
            problems.append(f"image not embedded: {src[:60]}")
            continue
        if not base64.b64decode(m.group(1))[:8] == PNG_MAGIC:
            problems.append("embedded image is not a PNG")
    for attr in re.findall(r"(?:src|href)=\"(https?:[^\"]+)\"", text):
        problems.append(f"external resource: {attr}")
    return problems


def screenshot(html: Path, png: Path, width: int = 1280, height: int = 4000,
               timeout_s: float = 60.0) -> None:
    """Render ``html`` with headless Chromium into ``png`` (raises RuntimeError on failure)."""
    exe = find_chromium()
    if exe is None:
        raise RuntimeError("chromium not found")
    png = png.resolve()
    with tempfile.TemporaryDirectory(prefix="fsmtune-chromium-") as prof:
        cmd = [exe, *FLAGS, f"--user-data-dir={prof}", f"--screenshot={png}",
               f"--window-size={width},{height}", html.resolve().as_uri()]
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s)
    if not png.exists() or png.stat().st_size == 0:
        raise RuntimeError(f"chromium wrote no screenshot (exit {r.returncode}): "
                           f"{r.stderr.strip()[-400:]}")
    if png.read_bytes()[:8] != PNG_MAGIC:
        raise RuntimeError("screenshot is not a PNG")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("report", type=Path, help="report.html")
    ap.add_argument("--out", type=Path, default=None, help="screenshot (default: beside the report)")
    ap.add_argument("--width", type=int, default=1280)
    ap.add_argument("--height", type=int, default=4000)
    a = ap.parse_args(argv)
    if not a.report.is_file():
        print(f"check_report: {a.report}: file not found", file=sys.stderr)
        return 1
    problems = check_html(a.report)
    out = a.out or a.report.with_name("report-screenshot.png")
    if out.exists():
        out.unlink()
    try:
        screenshot(a.report, out, a.width, a.height)
    except (RuntimeError, subprocess.TimeoutExpired) as exc:
        problems.append(str(exc))
    for p in problems:
        print(f"check_report: {a.report}: {p}", file=sys.stderr)
    if not problems:
        print(f"check_report: {a.report}: ok, screenshot {out} ({out.stat().st_size} bytes)",
              file=sys.stderr)
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
