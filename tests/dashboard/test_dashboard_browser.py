"""The dashboard in headless Chromium against a real server: live grid updates, videos, the
compare (overlay) and parallel-coordinates charts drawn.

Chromium is driven over the DevTools protocol (its remote-debugging websocket): the sweep page
stays open while a task finishes in the store, and the test reads the page's DOM until the
cell's tile shows it; the chart pages are screenshotted. Needs the Debian package
``chromium``; skipped when it is not installed.
"""

from __future__ import annotations

import base64
import io
import itertools
import json
import shutil
import subprocess
import time
import urllib.request
from pathlib import Path
from typing import Any
from urllib.parse import quote

import numpy as np
import pytest
from PIL import Image

from cotrainctl.analysis.stats import weighting_se
from cotrainctl.store.db import Store
from tests.dashboard.conftest import FakeSweep, run_tasks
from tests.dashboard.test_dashboard_app import add_video
from tests.dashboard.test_dashboard_cli import start
from tests.report.fabricate import fabricate
from tests.report.test_report_browser import colourful_fraction

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
pytestmark = pytest.mark.skipif(
    CHROMIUM is None, reason="headless Chromium not installed (apt-get install chromium)")
websocket = pytest.importorskip("websocket", reason="websocket-client (the dev extra) missing")


class DevTools:
    """A minimal DevTools-protocol client for one page of a headless Chromium."""

    def __init__(self, profile: Path, url: str) -> None:
        self.proc = subprocess.Popen([
            str(CHROMIUM), "--headless", "--no-sandbox", "--disable-gpu", "--no-first-run",
            "--disable-background-networking", "--disable-component-update", "--disable-sync",
            "--remote-debugging-port=0", f"--user-data-dir={profile}",
            "--window-size=1280,900", url], stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL)
        port_file = profile / "DevToolsActivePort"
        deadline = time.time() + 60
        while not (port_file.exists() and port_file.read_text().strip()):
            if time.time() > deadline or self.proc.poll() is not None:
                self.close()
                pytest.fail("Chromium did not open its DevTools port")
            time.sleep(0.1)
        port = port_file.read_text().split()[0]
        pages: list[dict[str, Any]] = []
        while not pages and time.time() < deadline:
            with urllib.request.urlopen(f"http://127.0.0.1:{port}/json/list", timeout=10) as r:
                pages = [p for p in json.load(r) if p.get("type") == "page"]
            time.sleep(0.1)
        self.ws = websocket.create_connection(pages[0]["webSocketDebuggerUrl"], timeout=30,
                                              suppress_origin=True)
        self.ids = itertools.count(1)

    def call(self, method: str, params: dict[str, Any]) -> dict[str, Any]:
        """The result of one DevTools-protocol method."""
        call_id = next(self.ids)
        self.ws.send(json.dumps({"id": call_id, "method": method, "params": params}))
        while True:
            message = json.loads(self.ws.recv())
            if message.get("id") == call_id:
                return dict(message.get("result", {}))

    def evaluate(self, expression: str) -> Any:
        """The value of a JavaScript expression in the page."""
        result = self.call("Runtime.evaluate", {"expression": expression,
                                                "returnByValue": True, "awaitPromise": True})
        return result.get("result", {}).get("value")

    def screenshot(self, selector: str) -> np.ndarray:
        """The element ``selector`` as drawn, as an RGB array (a screenshot of its box)."""
        box = self.evaluate(
            f"(function () {{ var r = document.querySelector({json.dumps(selector)})"
            ".getBoundingClientRect(); return [r.left + window.scrollX, r.top + window.scrollY,"
            " r.width, r.height]; })()")
        x, y, width, height = box
        assert width > 100 and height > 100, f"{selector} is drawn {width}×{height}"
        shot = self.call("Page.captureScreenshot", {
            "format": "png", "captureBeyondViewport": True,
            "clip": {"x": x, "y": y, "width": width, "height": height, "scale": 1}})
        with Image.open(io.BytesIO(base64.b64decode(shot["data"]))) as image:
            return np.asarray(image.convert("RGB")).astype(int)

    def wait_for(self, expression: str, timeout: float = 40.0) -> Any:
        """Evaluate until the expression is truthy; its last value otherwise (a failure)."""
        deadline = time.time() + timeout
        value = None
        while time.time() < deadline:
            value = self.evaluate(expression)
            if value:
                return value
            time.sleep(0.2)
        pytest.fail(f"page never satisfied {expression!r} (last value {value!r})")

    def navigate(self, url: str) -> None:
        """Load ``url`` and return once the new document has replaced the old one and loaded:
        until then the old page's DOM still answers queries."""
        before = self.evaluate("performance.timeOrigin")
        assert before is not None, "the page has no document to leave"
        self.evaluate(f"window.location.href = {json.dumps(url)}; true")
        self.wait_for(f"performance.timeOrigin !== {json.dumps(before)} && "
                      "document.readyState === 'complete'")

    def close(self) -> None:
        if getattr(self, "ws", None) is not None:
            self.ws.close()
        self.proc.terminate()
        try:
            self.proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.proc.kill()


def tile_state(cell: int) -> str:
    return (f"(document.querySelector('.tile[data-cell=\"{cell}\"]') || "
            "{dataset: {}}).dataset.state")


def test_sweep_page_updates_live_and_shows_videos(store: Store, recorded: FakeSweep,
                                                  tmp_path: Path) -> None:
    assert run_tasks(store, [recorded.train[0], recorded.eval[0]]) == 0
    add_video(store, recorded.eval[0])
    server, url = start("--store", str(store.layout.root), "--port", "0", "--poll", "0.5")
    browser = None
    try:
        browser = DevTools(tmp_path / "profile", f"{url}sweeps/{quote(recorded.name, safe='')}")
        assert browser.wait_for(tile_state(0)) == "succeeded"
        assert browser.evaluate(tile_state(1)) == "pending"
        assert browser.wait_for("parseInt(document.body.dataset.updates, 10) > 0")
        loaded_at = browser.evaluate("performance.timeOrigin")

        # a task finishes in the store while the page is open: the tile follows
        assert run_tasks(store, [recorded.train[1]]) == 0
        assert browser.wait_for(f"{tile_state(1)} === 'ready' && {tile_state(1)}") == "ready"
        assert run_tasks(store, [recorded.eval[1]]) == 0
        assert browser.wait_for(f"{tile_state(1)} === 'succeeded'")
        tile = "document.querySelector('.tile[data-cell=\"1\"]')"
        assert browser.evaluate(f"{tile}.querySelector('.t1').textContent") == "100%"
        # s/n and the report's smoothed SE, in percentage points; 1 trial is low n
        assert browser.evaluate(f"{tile}.querySelector('.t2').textContent") == \
            f"1/1 ±{100 * weighting_se(1, 1):.0f}"
        assert browser.evaluate(f"{tile}.classList.contains('low-n')") is True
        assert "1/1 = 100.0%" in browser.evaluate(f"{tile}.title")
        assert browser.evaluate("performance.timeOrigin") == loaded_at  # no reload

        # the policy page plays the evaluation's trial video
        browser.navigate(f"{url}policies/{recorded.train[0]}")
        size = browser.wait_for("(function () { var v = document.querySelector('img.video');"
                                " return v && v.complete && v.naturalWidth ?"
                                " [v.naturalWidth, v.naturalHeight] : null; })()")
        assert size == [64, 48]
        assert browser.evaluate("document.querySelectorAll('svg.chart').length") == 3
    finally:
        if browser is not None:
            browser.close()
        server.terminate()
        server.wait(timeout=20)


def chart_drawn(browser: DevTools, lines: str, expected: int) -> None:
    """The page's chart has ``expected`` polylines (``lines``, a CSS selector) and they are
    what colours it: the screenshot of the chart is not blank, and hiding them removes most
    of its colour."""
    count = f"document.querySelectorAll({json.dumps(lines)}).length"
    browser.wait_for(f"{count} >= {expected}")
    assert browser.evaluate(count) == expected
    assert browser.evaluate("document.querySelectorAll('svg.chart').length") == 1
    drawn = browser.screenshot("svg.chart")
    non_white = float((drawn.min(axis=2) < 240).mean())
    assert non_white > 0.02, f"chart looks blank: {non_white:.3f} non-white"
    assert colourful_fraction(drawn) > 0.005, colourful_fraction(drawn)
    browser.evaluate(f"document.querySelectorAll({json.dumps(lines)})"
                     ".forEach(function (e) { e.style.display = 'none'; }); true")
    without = browser.screenshot("svg.chart")
    assert colourful_fraction(drawn) > 2 * colourful_fraction(without), (
        colourful_fraction(drawn), colourful_fraction(without))


def test_compare_and_parallel_charts_are_drawn(store: Store, tmp_path: Path) -> None:
    fabricate(store, videos=False)  # sweep fab: 6 cells with curves and trials
    server, url = start("--store", str(store.layout.root), "--port", "0")
    browser = None
    try:
        # the overlay: by default the first grid row (|D_S|=100), its three α side by side
        browser = DevTools(tmp_path / "profile", f"{url}sweeps/fab/compare")
        chart_drawn(browser, "svg.chart polyline.series", 3)
        every = "&".join(f"cell={i}" for i in range(6))
        browser.navigate(f"{url}sweeps/fab/compare?metric=train_loss&{every}")
        chart_drawn(browser, "svg.chart polyline.series", 6)
        # parallel coordinates: one line per cell
        browser.navigate(f"{url}sweeps/fab/parallel")
        chart_drawn(browser, "svg.chart polyline.pc-line", 6)
    finally:
        if browser is not None:
            browser.close()
        server.terminate()
        server.wait(timeout=20)
