"""PDF through headless Chromium (`fortezza report --out report.pdf`)."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import tempfile
from pathlib import Path

from fortezza.errors import UserError
from fortezza.io import atomic_write_bytes

#: Where `--out report.pdf` looks for Chromium (first found), after $FORTEZZA_CHROMIUM.
CHROMIUM_NAMES = ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable")
CHROMIUM_ENV = "FORTEZZA_CHROMIUM"


def find_chromium() -> Path:
    """Chromium for the PDF: $FORTEZZA_CHROMIUM, else the first of `CHROMIUM_NAMES` on
    PATH; raises `UserError` when there is none."""
    env = os.environ.get(CHROMIUM_ENV)
    if env:
        if not Path(env).is_file():
            raise UserError(f"${CHROMIUM_ENV}={env}: no such file (the Chromium to print with)")
        return Path(env)
    for name in CHROMIUM_NAMES:
        if found := shutil.which(name):
            return Path(found)
    raise UserError(
        "a PDF report is printed by headless Chromium, and none was found "
        f"(install Debian's chromium, or set ${CHROMIUM_ENV}); "
        "or write the report as .html"
    )


def print_pdf(
    html_path: Path, out: Path, *, chromium: Path | None = None, timeout_s: float = 120.0
) -> int:
    """Print an HTML file to PDF with headless Chromium (default: `find_chromium`);
    returns the page count."""
    chromium = chromium or find_chromium()
    with tempfile.TemporaryDirectory(prefix="fortezza-pdf-") as tmp:
        pdf = Path(tmp) / "report.pdf"
        cmd = [
            str(chromium), "--headless", "--no-sandbox", "--disable-gpu",
            "--disable-background-networking", "--disable-component-update", "--no-first-run",
            f"--user-data-dir={tmp}/profile", "--no-pdf-header-footer",
            "--virtual-time-budget=20000", f"--print-to-pdf={pdf}", html_path.resolve().as_uri(),
        ]  # fmt: skip
        try:
            run = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s)
        except subprocess.TimeoutExpired:
            raise UserError(f"{chromium}: printing the PDF took over {timeout_s:.0f} s") from None
        data = pdf.read_bytes() if pdf.is_file() else b""
        if run.returncode != 0 or not data.startswith(b"%PDF"):
            tail = (run.stderr or "").strip().splitlines()[-1:] or ["no output"]
            raise UserError(
                f"{chromium} did not print the PDF (status {run.returncode}): {tail[0]}"
            )
        atomic_write_bytes(out, data)
    return pdf_page_count(data)


def pdf_page_count(data: bytes) -> int:
    """Pages of a PDF (its /Type /Page objects; Chromium writes them uncompressed)."""
    return len(re.findall(rb"/Type\s*/Page(?![s\w])", data))
