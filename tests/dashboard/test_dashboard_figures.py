"""Success figures with n and the report's SE, the overlay of curves and parallel coordinates.

Against real stores: the fabricated ``fab`` sweep of the report tests (6 cells, 4 trials per
checkpoint, training curves; :mod:`tests.report.fabricate`) and the dashboard's own grid sweep
(:mod:`tests.dashboard.conftest`) with trials written as an evaluation writes them.
"""

from __future__ import annotations

import re
import xml.etree.ElementTree as ET
from html import unescape
from pathlib import Path
from urllib.parse import quote

import pytest
from starlette.testclient import TestClient

from cotrainctl.analysis.stats import smoothed_rate, weighting_se
from cotrainctl.dashboard import create_app
from cotrainctl.store.dashboard_queries import LOW_N_TRIALS
from cotrainctl.store.db import Store
from cotrainctl.store.events import upsert_metrics, upsert_trials
from tests.dashboard.conftest import SWEEP, FakeSweep
from tests.report.fabricate import EARLY_SUCCESSES, SUCCESSES, Fabricated, fabricate, train_loss

NS = "{http://www.w3.org/2000/svg}"
Q = quote(SWEEP, safe="")
TILE = re.compile(r'<a class="tile ([^"]*)" data-cell="(\d+)" data-role="(\w+)"[^>]*'
                  r'title="([^"]*)"[^>]*><span class="t1">([^<]*)</span>'
                  r'<span class="t2">([^<]*)</span></a>')


def pct(value: float) -> str:
    return f"{100 * value:.1f}%"


@pytest.fixture
def fab(store: Store) -> Fabricated:
    return fabricate(store, videos=False)


@pytest.fixture
def client(store: Store) -> TestClient:
    return TestClient(create_app(Store.open(store.layout.root, migrate=False)))


def page_tiles(html: str) -> dict[int, tuple[str, str, str, str]]:
    """cell → (classes, title, first line, second line) of each train tile on a sweep page."""
    return {int(cell): (classes, unescape(title), unescape(first), unescape(second))
            for classes, cell, role, title, first, second in TILE.findall(html)
            if role == "train"}


def svg_of(response) -> ET.Element:  # type: ignore[no-untyped-def]
    assert response.status_code == 200, response.text
    assert response.headers["content-type"].startswith("image/svg+xml")
    return ET.fromstring(response.text)


# -- tiles and checkpoint rows: s/n and the stats module's SE -----------------------------------
def test_tiles_show_n_and_the_reports_se(client: TestClient, fab: Fabricated) -> None:
    html = client.get("/sweeps/fab").text
    shown = page_tiles(html)
    api = {t["cell"]: t for t in client.get("/api/sweeps/fab").json()["grid"]["tiles"]}
    assert len(shown) == 6
    key_of = {policy: key for key, policy in fab.trains.items()}
    for cell, (classes, title, first, second) in shown.items():
        alpha = key_of[api[cell]["policy_id"]][1]
        wins, n = SUCCESSES[alpha], 4  # at the best checkpoint, "200"
        se = weighting_se(wins, n)
        assert first == f"{100 * wins / n:.0f}%"
        assert second == f"{wins}/{n} ±{100 * se:.0f}"
        assert f"{wins}/{n} = {pct(wins / n)} ± {pct(se)} (p̃ = {pct(smoothed_rate(wins, n))}, " \
               "low n)" in title
        assert "low-n" in classes.split()  # 4 < LOW_N_TRIALS trials
        tile = api[cell]
        assert (tile["successes"], tile["n_trials"]) == (wins, n)
        assert tile["success_se"] == pytest.approx(se)
        assert tile["smoothed_rate"] == pytest.approx(smoothed_rate(wins, n))
        assert tile["low_n"] is True and tile["detail"] == second
    assert f"fewer than {LOW_N_TRIALS} trials" in html


def test_zero_of_two_is_not_an_exact_zero(client: TestClient, store: Store,
                                          recorded: FakeSweep) -> None:
    """0/2 shows p̃ = 25 % and SE 30.6 %, low n; 20/24 is not marked low n."""
    with store.session() as session:
        upsert_trials(session, recorded.eval[0], [
            {"checkpoint": "10", "trial": i, "success": False, "failure_reason": "timeout"}
            for i in range(2)])
        upsert_trials(session, recorded.eval[1], [
            {"checkpoint": "10", "trial": i, "success": i < 20} for i in range(24)])
        upsert_metrics(session, recorded.train[0], {("train_loss", 10): 0.5})
    se = weighting_se(0, 2)
    assert se == pytest.approx(0.306, abs=1e-3)

    tiles = page_tiles(client.get(f"/sweeps/{Q}").text)
    classes, title, first, second = tiles[0]
    assert (first, second) == ("0%", f"0/2 ±{100 * se:.0f}")
    assert "low-n" in classes.split() and "0/2 = 0.0% ± 30.6% (p̃ = 25.0%, low n)" in title
    classes, title, first, second = tiles[1]
    assert "low-n" not in classes.split()
    assert second == f"20/24 ±{100 * weighting_se(20, 24):.0f}" and "low n" not in title

    live = client.get(f"/api/policies/{recorded.train[0]}").json()
    (row,) = live["policy"]["checkpoints"]
    assert (row["successes"], row["n_trials"], row["success_rate"]) == (0, 2, 0.0)
    assert row["smoothed_rate"] == pytest.approx(smoothed_rate(0, 2)) == 0.25
    assert row["success_se"] == pytest.approx(se) and row["low_n"] is True
    (html_row,) = re.findall(r'<tr class="checkpoint low-n">(.*?)</tr>',
                             live["fragments"]["policy-live"], re.S)
    cells = [unescape(re.sub(r"<[^>]+>", "", c)).strip()
             for c in re.findall(r"<td[^>]*>(.*?)</td>", html_row, re.S)]
    # evaluation, checkpoint, step, s/n, success, p̃, ± SE, …
    assert cells[3:7] == ["0/2 low n", "0.0%", "25.0%", "30.6%"]
    assert "0.0% ± 0.0%" not in live["fragments"]["policy-live"]
    # the success chart's error bar is the smoothed SE: a bar, not a dot
    chart = re.search(r'<svg[^>]*id="chart-success".*?</svg>', live["fragments"]["policy-live"],
                      re.S)
    assert chart is not None and chart.group(0).count('class="errorbar"') == 1
    assert "0/2 = 0.0% ± 30.6%" in unescape(chart.group(0))


# -- the overlay of several policies' curves ----------------------------------------------------
def test_overlay_draws_one_polyline_per_selected_policy(client: TestClient,
                                                        fab: Fabricated) -> None:
    every = "&".join(f"cell={i}" for i in range(6))
    root = svg_of(client.get(f"/api/sweeps/fab/overlay.svg?metric=train_loss&{every}"))
    lines = root.findall(f".//{NS}polyline")
    assert len(lines) == 6
    names = [line.get("data-series", "") for line in lines]
    for policy in fab.trains.values():
        assert sum(policy[:6] in name for name in names) == 1
    assert all(len(line.get("points", "").split()) == 4 for line in lines)  # steps 50 … 200
    # each line's shape is its policy's curve: the lower loss is drawn lower (larger y)
    by_alpha = {key[1]: next(line for line, name in zip(lines, names, strict=True)
                             if fab.trains[key][:6] in name) for key in fab.trains
                if key[0] == 100}
    last_y = {a: float(line.get("points", "").split()[-1].split(",")[1])
              for a, line in by_alpha.items()}
    assert train_loss("natural", 200) < train_loss("1", 200)
    assert last_y["natural"] > last_y["1"]

    two = [fab.trains[(100, "0.5")], fab.trains[(400, "1")]]
    chosen = svg_of(client.get("/api/sweeps/fab/overlay.svg?metric=test_loss&"
                               + "&".join(f"policy={p[:10]}" for p in two)))
    assert len(chosen.findall(f".//{NS}polyline")) == 2

    success = svg_of(client.get(f"/api/sweeps/fab/overlay.svg?metric=success&{every}"))
    assert len(success.findall(f".//{NS}polyline")) == 6
    bars = [e for e in success.iter(f"{NS}line") if e.get("class") == "errorbar"]
    assert len(bars) == 6 * 2  # checkpoints 100 and 200, never a zero SE
    notes = [t.text or "" for t in success.iter(f"{NS}title")]
    wins = EARLY_SUCCESSES["1"]
    assert any(f"step 100: {wins}/4 = {pct(wins / 4)} ± {pct(weighting_se(wins, 4))}" in n
               for n in notes)


def test_compare_page_selects_by_checkbox_and_by_row(client: TestClient,
                                                     fab: Fabricated) -> None:
    page = client.get("/sweeps/fab/compare")
    assert page.status_code == 200
    checked = re.findall(r'name="policy" value="([0-9a-f]{64})" checked', page.text)
    boxes = re.findall(r'name="policy" value="([0-9a-f]{64})"', page.text)
    assert sorted(boxes) == sorted(fab.trains.values())
    # nothing asked: the first grid row (|D_S|=100), all its α
    assert sorted(checked) == sorted(p for k, p in fab.trains.items() if k[0] == 100)
    assert page.text.count('class="series"') == 3
    picked = client.get(f"/sweeps/fab/compare?metric=action_mse&policy={fab.trains[(400, '1')]}")
    assert re.findall(r'value="([0-9a-f]{64})" checked', picked.text) == [fab.trains[(400, "1")]]
    assert picked.text.count('class="series"') == 1
    sweep_page = client.get("/sweeps/fab").text
    assert "/sweeps/fab/compare?cell=0&amp;cell=1&amp;cell=2&amp;metric=train_loss" in sweep_page
    assert client.get("/sweeps/fab/compare?metric=nope").status_code == 400
    assert client.get("/api/sweeps/fab/overlay.svg?metric=nope").status_code == 400
    assert client.get("/sweeps/nope/compare").status_code == 404
    assert client.get("/api/sweeps/nope/overlay.svg").status_code == 404


# -- parallel coordinates of cells --------------------------------------------------------------
def test_parallel_coordinates_one_polyline_per_cell(client: TestClient, fab: Fabricated) -> None:
    root = svg_of(client.get("/api/sweeps/fab/parallel.svg"))
    lines = [e for e in root.iter(f"{NS}polyline") if e.get("class") == "pc-line"]
    assert len(lines) == 6
    assert sorted(line.get("data-item") for line in lines) == [f"cell {i}" for i in range(6)]
    labels = [t.text for t in root.iter(f"{NS}text") if t.get("class") == "label"]
    assert labels == ["|D_T|", "|D_S|", "α", "seed", "strategy", "success", "action MSE",
                      "test loss"]
    # the success axis (6th) places each cell by its rate: a higher rate is drawn higher
    ys = {line.get("data-item"): float(line.get("points", "").split()[5].split(",")[1])
          for line in lines}
    data = client.get("/api/sweeps/fab/parallel.json").json()["cells"]
    by_cell = {f"cell {c['cell']}": c for c in data}
    order = sorted(ys, key=lambda k: ys[k])
    rates = [by_cell[k]["rate"] for k in order]
    assert rates == sorted(rates, reverse=True)
    for cell in data:
        label = cell["alpha_label"]
        assert (cell["successes"], cell["n_trials"]) == (SUCCESSES[label], 4)
        assert cell["se"] == pytest.approx(weighting_se(SUCCESSES[label], 4))
        assert (cell["step"], cell["action_mse"], cell["test_loss"]) == (200, 0.01, 0.25)
        assert cell["target_demos"] == 10 and cell["sim_demos"] in (100, 400)
    page = client.get("/sweeps/fab/parallel")
    assert page.status_code == 200 and page.text.count('class="pc-line"') == 6
    assert page.text.count('<span class="lown">low n</span>') == 6
    assert client.get("/api/sweeps/fab/parallel.svg?role=nope").status_code == 400
    assert client.get("/sweeps/nope/parallel").status_code == 404


def test_parallel_coordinates_of_a_sweep_not_evaluated_yet(client: TestClient,
                                                           recorded: FakeSweep) -> None:
    root = svg_of(client.get(f"/api/sweeps/{Q}/parallel.svg"))
    lines = [e for e in root.iter(f"{NS}polyline") if e.get("class") == "pc-line"]
    assert len(lines) == len(recorded.train)
    assert all(line.get("stroke") == "#9aa3ad" for line in lines)  # grey: no trials yet
    assert "n/a" in [t.text for t in root.iter(f"{NS}text")]
    assert "&lt;b&gt;" in client.get(f"/sweeps/{Q}/parallel").text  # the name is escaped


def test_new_views_write_nothing(store: Store, fab: Fabricated, store_dir: Path) -> None:
    from tests.dashboard.conftest import db_files, row_counts

    store.dispose()
    counts, files = row_counts(store_dir), db_files(store_dir)
    db = Store.open(store_dir, migrate=False)
    with TestClient(create_app(db)) as client:
        for url in ("/sweeps/fab/compare?metric=success", "/api/sweeps/fab/overlay.svg",
                    "/sweeps/fab/parallel", "/api/sweeps/fab/parallel.svg",
                    "/api/sweeps/fab/parallel.json"):
            assert client.get(url).status_code == 200, url
    db.dispose()
    assert db_files(store_dir) == files and row_counts(store_dir) == counts
