"""The HTML report, opened in headless Chromium, shows its figures (the screenshot is not blank).

Needs the Debian package ``chromium``; skipped with the reason when it is not installed.
"""

from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
pytestmark = pytest.mark.skipif(
    CHROMIUM is None, reason="headless Chromium not installed (apt-get install chromium)"
)
WINDOW = (1280, 10000)  # tall enough to reach the first figures below the tables


def screenshot(page: Path, out: Path, profile: Path) -> np.ndarray:
    """Render ``page`` in headless Chromium and return the screenshot as an RGB array."""
    command = [
        str(CHROMIUM),
        "--headless",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-quic",
        "--no-first-run",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
        "--hide-scrollbars",
        f"--user-data-dir={profile}",
        f"--window-size={WINDOW[0]},{WINDOW[1]}",
        f"--screenshot={out}",
        page.as_uri(),
    ]
    # Chromium's log goes to a file next to the screenshot, for diagnosing a failed run
    with (out.parent / f"{out.stem}.log").open("w") as log:
        subprocess.run(command, check=True, stdout=log, stderr=subprocess.STDOUT, timeout=120)
    with Image.open(out) as image:
        return np.asarray(image.convert("RGB")).astype(int)


def colourful_fraction(pixels: np.ndarray) -> float:
    """Share of saturated pixels: plot lines, markers and bars (text and tables are grey)."""
    return float(((pixels.max(axis=2) - pixels.min(axis=2)) > 60).mean())


def test_html_report_shows_figures_in_chromium(full_report, tmp_path):
    with_figures = screenshot(full_report.html, tmp_path / "with.png", tmp_path / "profile-a")
    assert with_figures.shape[:2] == (WINDOW[1], WINDOW[0])
    non_white = float((with_figures.min(axis=2) < 240).mean())
    quantized = with_figures // 16
    colours = len(np.unique(quantized[..., 0] * 256 + quantized[..., 1] * 16 + quantized[..., 2]))
    assert non_white > 0.05, f"page looks blank: {non_white:.3f} non-white"
    assert colours > 50, f"only {colours} distinct colours"

    # the same page without its images: the colour must come from the figures
    stripped = tmp_path / "stripped.html"
    html = full_report.html.read_text()
    stripped.write_text(re.sub(r'src="data:image/png;base64,[^"]+"', 'src=""', html))
    without = screenshot(stripped, tmp_path / "without.png", tmp_path / "profile-b")
    assert colourful_fraction(with_figures) > 0.005
    assert colourful_fraction(with_figures) > 3 * colourful_fraction(without)
