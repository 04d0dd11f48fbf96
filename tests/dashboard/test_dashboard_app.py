"""The dashboard's routes over a store whose sweep progresses (Starlette's TestClient)."""

from __future__ import annotations

import json
import os
from pathlib import Path
from urllib.parse import quote

import pytest
from PIL import Image
from sqlalchemy import text
from starlette.testclient import TestClient

from cotrainctl.analysis.stats import smoothed_rate, weighting_se
from cotrainctl.dashboard import create_app
from cotrainctl.errors import StoreError
from cotrainctl.store.dashboard_queries import combined_state, estimate_eta
from cotrainctl.store.db import Store
from cotrainctl.store.events import upsert_metrics, upsert_trials
from cotrainctl.tasks.execute import write_manifest
from tests.dashboard.conftest import (
    DESCRIPTION,
    SWEEP,
    FakeSweep,
    db_files,
    row_counts,
    run_tasks,
)

Q = quote(SWEEP, safe="")


@pytest.fixture
def client(store: Store, recorded: FakeSweep) -> TestClient:
    return TestClient(create_app(Store.open(store.layout.root, migrate=False), poll_s=0.5))


def tiles(client: TestClient) -> dict[int, dict]:
    response = client.get(f"/api/sweeps/{Q}")
    assert response.status_code == 200
    return {t["cell"]: t for t in response.json()["grid"]["tiles"]}


def add_video(store: Store, eval_id: str) -> bytes:
    """Put a trial GIF into a published eval's outputs, listed in its manifest as eval does."""
    folder = store.layout.artifact_dir("steps", eval_id)
    gif = folder / "videos" / "latest" / "trial_0000.gif"
    gif.parent.mkdir(parents=True)
    frames = [Image.new("RGB", (64, 48), (40 * i, 120, 200)) for i in range(4)]
    frames[0].save(gif, save_all=True, append_images=frames[1:], duration=100, loop=0)
    summary = json.loads((folder / "MANIFEST.json").read_text())["summary"]
    write_manifest(folder, summary)
    return gif.read_bytes()


def test_pages_load_and_escape_markup(client: TestClient, recorded: FakeSweep) -> None:
    index = client.get("/")
    assert index.status_code == 200
    assert "grid &lt;b&gt;sweep&lt;/b&gt;" in index.text and "<b>sweep</b>" not in index.text
    assert "&lt;script&gt;alert(1)&lt;/script&gt; &amp; friends" in index.text
    assert "<script>alert" not in index.text
    sweep = client.get(f"/sweeps/{Q}")
    assert sweep.status_code == 200
    assert sweep.text.count('class="tile ') == 4
    assert "α=0.5" in sweep.text and "|D_T|=4 |D_S|=10" in sweep.text
    policy = client.get(f"/policies/{recorded.train[0]}")
    assert policy.status_code == 200
    assert "&lt;i&gt;seed 0&lt;/i&gt;" in policy.text and "<i>seed 0</i>" not in policy.text
    assert "<svg" in policy.text and 'id="chart-loss"' in policy.text
    # a unique prefix works too; unknown ids and sweeps are 404 pages
    assert client.get(f"/policies/{recorded.train[0][:12]}").status_code == 200
    assert client.get("/policies/ffffffffffff").status_code == 404
    assert client.get("/policies/<script>").status_code == 404
    missing = client.get(f"/sweeps/{quote('<nope>', safe='')}")
    assert missing.status_code == 404 and "&lt;nope&gt;" in missing.text
    assert client.get("/static/dashboard.js").headers["content-type"].startswith("text/javascript")
    assert DESCRIPTION  # the description is stored raw; only the page escapes it


def test_grid_and_counts_follow_the_sweep(client: TestClient, store: Store,
                                          recorded: FakeSweep) -> None:
    before = tiles(client)
    assert [before[i]["state"] for i in range(4)] == ["pending"] * 4
    assert all(t["success_rate"] is None for t in before.values())

    assert run_tasks(store, [recorded.train[0], recorded.eval[0]]) == 0
    after = tiles(client)
    assert after[0]["state"] == "succeeded"
    assert (after[0]["n_trials"], after[0]["successes"], after[0]["success_rate"]) == (1, 1, 1.0)
    assert [after[i]["state"] for i in (1, 2, 3)] == ["pending"] * 3

    assert run_tasks(store, recorded.train[1:]) == 0
    middle = tiles(client)
    assert [middle[i]["state"] for i in (1, 2, 3)] == ["ready"] * 3  # trained, eval waiting

    assert run_tasks(store, recorded.eval[1:]) == 1  # cell 3's eval fails on purpose
    done = client.get(f"/api/sweeps/{Q}").json()
    states = {t["cell"]: t["state"] for t in done["grid"]["tiles"]}
    assert states == {0: "succeeded", 1: "succeeded", 2: "succeeded", 3: "failed"}
    assert done["poll_s"] >= 0.5  # the configured interval, or longer for costly answers
    assert done["sweep"]["totals"] == {"succeeded": 7, "failed": 1}
    assert done["sweep"]["counts"] == {"steps": {"succeeded": 7, "failed": 1}}
    assert "planned failure on attempt 1" in done["fragments"]["failures"]
    overview = client.get("/api/overview").json()
    (line,) = overview["sweeps"]
    assert line["name"] == SWEEP and line["progress"] == 1.0
    assert line["eta"]["seconds"] == 0.0 and line["eta"]["mean_s"]["steps"] > 0
    (failure,) = line["failures"]
    assert failure["id"] == recorded.eval[3]
    assert "planned failure on attempt 1" in failure["log_tail"]


def test_policy_curves_and_checkpoints_follow_metrics(client: TestClient, store: Store,
                                                      recorded: FakeSweep) -> None:
    train, evaluation = recorded.train[1], recorded.eval[1]
    empty = client.get(f"/api/policies/{train}").json()
    assert empty["policy"]["series"] == {} and empty["policy"]["checkpoints"] == []
    assert "no data yet" in empty["fragments"]["policy-live"]

    with store.session() as session:  # what ingesting a training's metric events writes
        upsert_metrics(session, train, {("train_loss", 10): 0.9, ("train_loss", 20): 0.5,
                                        ("test_loss", 20): 0.7})
    first = client.get(f"/api/policies/{train}").json()["policy"]["series"]
    assert first["train_loss"] == [[10, 0.9], [20, 0.5]] and first["test_loss"] == [[20, 0.7]]

    with store.session() as session:
        upsert_metrics(session, train, {("train_loss", 30): 0.3, ("action_mse", 30): 0.02,
                                        ("action_mse_se", 30): 0.004})
        upsert_trials(session, evaluation, [
            {"checkpoint": "30", "trial": i, "success": i < 3, "failure_reason":
             None if i < 3 else "timeout"} for i in range(8)])
    data = client.get(f"/api/policies/{train}").json()
    series = data["policy"]["series"]
    assert [s for s, _ in series["train_loss"]] == [10, 20, 30]
    (row,) = data["policy"]["checkpoints"]
    assert row["eval_id"] == evaluation and row["step"] == 30 and row["n_trials"] == 8
    assert row["success_rate"] == pytest.approx(3 / 8)
    # the report's smoothed SE, not Wald's sqrt(p(1-p)/n)
    assert row["success_se"] == pytest.approx(weighting_se(3, 8))
    assert row["smoothed_rate"] == pytest.approx(smoothed_rate(3, 8)) and row["low_n"]
    assert row["action_mse"] == pytest.approx(0.02) and row["action_mse_se"] == 0.004
    live = data["fragments"]["policy-live"]
    assert 'data-series="train_loss"' in live and 'id="chart-success"' in live
    assert "37.5%" in live
    page = client.get(f"/policies/{train}")
    assert "timeout" in page.text  # the evaluation's trials are listed

    with store.session() as session:  # a diverged training's loss: still valid JSON
        upsert_metrics(session, train, {("train_loss", 40): float("inf")})
    diverged = client.get(f"/api/policies/{train}")
    assert diverged.status_code == 200
    assert diverged.json()["policy"]["series"]["train_loss"][-1] == [40, None]


def test_artifacts_only_by_manifest_entry(client: TestClient, store: Store,
                                          recorded: FakeSweep) -> None:
    assert run_tasks(store, [recorded.train[0], recorded.eval[0]]) == 0
    eval_id = recorded.eval[0]
    gif = add_video(store, eval_id)
    folder = store.layout.artifact_dir("steps", eval_id)
    (folder / "unlisted.txt").write_text("not in the manifest")
    os.symlink(store.layout.root / "cotrain.db", folder / "link.db")

    video = client.get(f"/artifacts/{eval_id}/videos/latest/trial_0000.gif")
    assert video.status_code == 200 and video.content == gif
    assert video.headers["content-type"] == "image/gif"
    assert client.get(f"/artifacts/{eval_id}/out.json").status_code == 200
    page = client.get(f"/policies/{recorded.train[0]}")
    assert f'src="/artifacts/{eval_id}/videos/latest/trial_0000.gif"' in page.text

    refused = [
        f"/artifacts/{eval_id}/unlisted.txt",  # on disk, not in the manifest
        f"/artifacts/{eval_id}/MANIFEST.json",
        f"/artifacts/{eval_id}/link.db",
        f"/artifacts/{eval_id}/../../../cotrain.db",
        f"/artifacts/{eval_id}/..%2F..%2F..%2Fcotrain.db",
        f"/artifacts/{eval_id}/%2E%2E/%2E%2E/%2E%2E/cotrain.db",
        f"/artifacts/{eval_id}//etc/passwd",
        f"/artifacts/{eval_id[:12]}/out.json",  # the full id only
        f"/artifacts/{'0' * 64}/out.json",
        f"/artifacts/{recorded.eval[1]}/out.json",  # not published yet
        "/artifacts/..%2F..%2Fetc/passwd",
    ]
    for url in refused:
        assert client.get(url).status_code == 404, url
    # a listed file whose size no longer matches is refused too
    (folder / "out.json").write_text("{}")
    assert client.get(f"/artifacts/{eval_id}/out.json").status_code == 404


def test_token_rules(store: Store, recorded: FakeSweep) -> None:
    app = create_app(Store.open(store.layout.root, migrate=False), token="s3cret-token")
    anonymous = TestClient(app)
    for url in ("/", f"/sweeps/{Q}", "/api/overview", f"/policies/{recorded.train[0]}",
                f"/artifacts/{recorded.eval[0]}/out.json", "/static/dashboard.css"):
        assert anonymous.get(url).status_code == 401, url
    assert anonymous.get("/?token=wrong-token").status_code == 401
    assert anonymous.get("/", headers={"Authorization": "Bearer wrong-token"}).status_code == 401

    browser = TestClient(app)
    first = browser.get(f"/sweeps/{Q}?token=s3cret-token", follow_redirects=False)
    assert first.status_code == 303 and "token" not in first.headers["location"]
    assert "httponly" in first.headers["set-cookie"].lower()
    assert browser.get(first.headers["location"]).status_code == 200  # the cookie carries it
    assert browser.get("/api/overview").status_code == 200

    elsewhere = browser.get("http://testserver//example.org/?token=s3cret-token",
                            follow_redirects=False)
    assert elsewhere.headers["location"] == "/example.org/"  # never off-site

    api = TestClient(app)
    assert api.get("/api/overview",
                   headers={"Authorization": "Bearer s3cret-token"}).status_code == 200


def test_no_endpoint_writes(store: Store, recorded: FakeSweep, store_dir: Path) -> None:
    assert run_tasks(store, recorded.train + recorded.eval) == 1
    add_video(store, recorded.eval[0])
    store.dispose()
    counts, files = row_counts(store_dir), db_files(store_dir)
    db = Store.open(store_dir, migrate=False)
    with TestClient(create_app(db)) as client:
        urls = ["/", "/api/overview", f"/sweeps/{Q}", f"/api/sweeps/{Q}", f"/sweeps/{Q}/report",
                "/static/dashboard.css", "/static/dashboard.js",
                f"/artifacts/{recorded.eval[0]}/videos/latest/trial_0000.gif",
                f"/artifacts/{recorded.eval[0]}/missing", "/sweeps/unknown"]
        for task_id in recorded.train + recorded.eval:
            urls += [f"/policies/{task_id}", f"/api/policies/{task_id}"]
        for url in urls:
            assert client.get(url).status_code in (200, 404), url
        for method in ("post", "put", "delete", "patch"):
            assert getattr(client, method)("/api/overview").status_code == 405
        # the dashboard's connections refuse writes outright
        with pytest.raises(StoreError, match="readonly|read-only|query_only|attempt to write"):
            with db.session(readonly=True) as session:
                session.execute(text("DELETE FROM trials"))
    db.dispose()
    assert db_files(store_dir) == files
    assert row_counts(store_dir) == counts


def test_report_built_on_demand_and_cached(client: TestClient, store: Store,
                                           recorded: FakeSweep) -> None:
    assert run_tasks(store, recorded.train[:2] + recorded.eval[:2]) == 0
    with client:
        first = client.get(f"/sweeps/{Q}/report")
        assert first.status_code == 200
        assert "Report: grid &lt;b&gt;sweep&lt;/b&gt;" in first.text
        dashboard = client.app.state.dashboard  # type: ignore[attr-defined]
        (built,) = dashboard.reports._built.values()
        assert built[1].is_file()
        again = client.get(f"/sweeps/{Q}/report")
        assert again.text == first.text
        # the page's rollout videos are its siblings (videos/…); only those files are served
        videos = built[1].parent / "videos"
        videos.mkdir(exist_ok=True)
        (videos / "best.gif").write_bytes(b"GIF89a")
        (built[1].parent / "secret.txt").write_text("not a video")
        served = client.get(f"/sweeps/{Q}/videos/best.gif")
        assert served.status_code == 200 and served.content == b"GIF89a"
        assert served.headers["content-type"] == "image/gif"
        for bad in ("..%2Fsecret.txt", "missing.gif", "%2E%2E%2Freport.html"):
            assert client.get(f"/sweeps/{Q}/videos/{bad}").status_code == 404
        assert client.get("/sweeps/nope/videos/best.gif").status_code == 404
        assert dashboard.reports._built[SWEEP] == built  # unchanged store: not rebuilt
        assert run_tasks(store, recorded.train[2:3] + recorded.eval[2:3]) == 0
        client.get(f"/sweeps/{Q}/report")
        assert dashboard.reports._built[SWEEP] != built  # the sweep changed: rebuilt
        root = dashboard.reports.root
    assert root is not None and not root.exists()  # shutdown removed the temporary reports


def test_eta_from_measured_times() -> None:
    counts = {"train": {"succeeded": 2, "pending": 4, "running": 2},
              "eval": {"succeeded": 1, "ready": 3}, "probe": {"pending": 5}}
    timing = {"mean": {"train": 100.0, "eval": 10.0}, "busy": 210.0, "start": 0.0,
              "end": 105.0}
    eta = estimate_eta(counts, timing)
    # 6 train × 100 s + 3 eval × 10 s over max(running 2, observed 210/105 = 2) = 315 s
    assert eta.parallelism == pytest.approx(2.0)
    assert eta.seconds == pytest.approx((6 * 100 + 3 * 10) / 2)
    assert eta.unknown == ["probe"]
    assert eta.remaining == 6 + 3 + 5
    assert estimate_eta({"train": {"pending": 3}}, None).seconds is None
    done = estimate_eta({"train": {"succeeded": 3, "failed": 1}}, None)
    assert (done.seconds, done.remaining) == (0.0, 0)
    # kinds measured at 0 s still have work left: not "finished"
    quick = estimate_eta({"dataset": {"pending": 2}}, {"mean": {"dataset": 0.0}, "busy": 0.0,
                                                       "start": 0.0, "end": 0.0})
    assert (quick.seconds, quick.remaining) == (0.0, 2)


def test_combined_state() -> None:
    assert combined_state(["succeeded", "succeeded"]) == "succeeded"
    assert combined_state(["succeeded", "pending"]) == "ready"
    assert combined_state(["running", "pending"]) == "running"
    assert combined_state(["succeeded", "failed"]) == "failed"
    assert combined_state(["pending", "pending"]) == "pending"


def test_statements_per_page_do_not_grow_with_the_sweep(store: Store) -> None:
    """Aggregate queries, not per-task ones: a 6× larger sweep takes the same statements."""
    from sqlalchemy import event

    from tests.dashboard.conftest import make_sweep, record

    small = make_sweep("small", sim_demos=(10, 20), alphas=(0.5, 1.0))
    large = make_sweep("large", sim_demos=(10, 20, 40, 80, 160, 320), alphas=(0, 0.5, 1.0, 0.25))
    record(store, small)
    record(store, large)
    assert run_tasks(store, small.train + large.train[:8] + small.eval + large.eval[:8]) == 0
    db = Store.open(store.layout.root, migrate=False)
    client = TestClient(create_app(db))
    statements: list[str] = []
    event.listen(db.read_engine, "before_cursor_execute",
                 lambda *args: statements.append(args[2]))

    def count(url: str) -> int:
        statements.clear()
        assert client.get(url).status_code == 200
        return len(statements)

    for page in ("/sweeps/{}", "/api/sweeps/{}", "/sweeps/{}/compare?metric=success",
                 "/api/sweeps/{}/overlay.svg?metric=train_loss&cell=0&cell=1",
                 "/sweeps/{}/parallel", "/api/sweeps/{}/parallel.svg"):
        assert count(page.format("small")) == count(page.format("large")), page
    assert count(f"/api/policies/{small.train[0]}") == count(f"/api/policies/{large.train[0]}")
    assert len(large.plan.cells) == 6 * len(small.plan.cells)


def test_host_header_checked_on_loopback(store: Store, recorded: FakeSweep) -> None:
    """A page elsewhere that re-points its own host name at 127.0.0.1 gets nothing."""
    from cotrainctl.dashboard.app import host_name
    from cotrainctl.dashboard.server import LOOPBACK_NAMES

    app = create_app(Store.open(store.layout.root, migrate=False), allowed_hosts=LOOPBACK_NAMES)
    client = TestClient(app, base_url="http://127.0.0.1:8265")
    assert client.get("/api/overview").status_code == 200
    for host in ("localhost:8265", "[::1]:8265", "LOCALHOST"):
        assert client.get("/", headers={"host": host}).status_code == 200, host
    for host in ("evil.example:8265", "evil.example", "127.0.0.1.evil.example", ""):
        assert client.get("/api/overview", headers={"host": host}).status_code == 400, host
    assert host_name("[::1]:80") == "[::1]" and host_name("a.b:1") == "a.b"
