"""Store lifecycle on a real store: du, gc, sweep delete / archive / restore.

One tiny state-policy sweep (datagen → dataset → train with 2 checkpoints → eval) is run
once for the module; a second sweep shares its datasets (recorded, not run). Every test works
on its own copy of that store.
"""

from __future__ import annotations

import fcntl
import json
import os
import shutil
import sqlite3
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest
from sqlalchemy import select, update

from cotrainctl.cli import app as app_module
from cotrainctl.store.db import Store
from cotrainctl.store.lifecycle import folder_bytes
from cotrainctl.store.models import SweepTaskModel, TaskModel, TaskState
from cotrainctl.testing.cli import run_cli as cli

RECIPE = """\
name: {name}
policy: {{preset: tiny, observations: state}}
train: {{steps: 4, batch_size: 8, warmup_steps: 1, checkpoints: 2}}
datasets:
  target: {{demos: 2, shard_size: 2}}
  sim: {{env: sim, demos: 2, shard_size: 2}}
  test: {{demos: 2}}
sweep:
  alpha: [{alpha}]
eval: {{trials: 2, prune: none, time_limit_s: 5}}
"""


def _cli(*args: str) -> int:
    old = sys.argv
    sys.argv = ["cotrainctl", *args]
    try:
        return app_module.handle_errors(app_module.build_app())
    finally:
        sys.argv = old


@pytest.fixture(scope="module")
def built(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A store with sweep ``tiny`` run to the end and sweep ``other`` sharing its datasets."""
    from cotrainctl.cli.run import plan_recipe
    from cotrainctl.recipe.loader import load_recipe
    from cotrainctl.store.writes import record_plan

    root = tmp_path_factory.mktemp("lifecycle")
    store = root / "store"
    recipe = root / "tiny.yaml"
    recipe.write_text(RECIPE.format(name="tiny", alpha="0.5"))
    before = os.environ.get("COTRAINCTL_FSYNC")
    os.environ["COTRAINCTL_FSYNC"] = "0"  # a scratch store: no fsync
    try:
        assert _cli("run", str(recipe), "--store", str(store)) == 0
    finally:
        if before is None:
            os.environ.pop("COTRAINCTL_FSYNC", None)
        else:
            os.environ["COTRAINCTL_FSYNC"] = before
    other = root / "other.yaml"
    other.write_text(RECIPE.format(name="other", alpha="1"))
    db = Store.open(store)
    record_plan(db, plan_recipe(load_recipe(other)))
    db.dispose()
    return store


@pytest.fixture
def store(built: Path, tmp_path: Path) -> Iterator[Path]:
    copy = tmp_path / "store"
    shutil.copytree(built, copy)
    yield copy


def snapshot(store: Path) -> dict[str, int]:
    """Every file under the store but the database, with its size."""
    return {str(p.relative_to(store)): p.stat().st_size for p in sorted(store.rglob("*"))
            if p.is_file() and not p.name.startswith("cotrain.db")}


def rows(store: Path, sql: str) -> list[tuple]:  # type: ignore[type-arg]
    with sqlite3.connect(store / "cotrain.db") as conn:
        return conn.execute(sql).fetchall()


def report_md(monkeypatch, capsys, store: Path, folder: Path) -> str:  # type: ignore[no-untyped-def]
    code, _, err = cli(monkeypatch, capsys, "report", "tiny", "-o", str(folder), "--format",
                       "md", "--store", str(store))
    assert code == 0, err
    return (folder / "report.md").read_text()


def _ids(store: Path, sweep: str) -> dict[str, str]:
    """task id → kind of a sweep's tasks."""
    return dict(rows(store, "SELECT t.id, t.kind FROM tasks t JOIN sweep_tasks st ON "
                            "st.task_id = t.id JOIN sweeps s ON s.id = st.sweep_id WHERE "
                            f"s.name = '{sweep}'"))


def test_du_measures_by_kind_and_by_sweep(monkeypatch, capsys, store: Path) -> None:  # type: ignore[no-untyped-def]
    code, out, _ = cli(monkeypatch, capsys, "store", "du", "--json", "--store", str(store))
    assert code == 0
    usage = json.loads(out)
    assert usage["totals"]["artifacts"] == folder_bytes(store / "artifacts")
    assert usage["totals"]["work"] == folder_bytes(store / "work") > 0
    assert usage["totals"]["logs"] == folder_bytes(store / "logs") > 0
    by_kind = usage["by_kind"]
    assert by_kind["train"]["tasks"] == 2  # tiny's (run) and other's (recorded)
    train_id = next(i for i, k in _ids(store, "tiny").items() if k == "train")
    assert by_kind["train"]["artifacts"] == folder_bytes(store / "artifacts" / "train" /
                                                         train_id)
    sweeps = {s["name"]: s for s in usage["sweeps"]}
    assert sweeps["tiny"]["tasks"] == 8
    shared = [i for i in _ids(store, "tiny") if i in _ids(store, "other")]
    assert len(shared) == 6  # the datasets
    assert sweeps["tiny"]["shared"] == sum(
        folder_bytes(p) for i in shared
        for p in [*store.glob(f"artifacts/*/{i}"), store / "work" / i,
                  *store.glob(f"logs/{i[:2]}/{i}.*")])
    code, out, _ = cli(monkeypatch, capsys, "store", "du", "tiny", "--store", str(store))
    assert code == 0 and "by sweep" in out and "other" not in out


def test_gc_frees_what_it_measured_and_changes_no_result(monkeypatch, capsys,  # type: ignore[no-untyped-def]
                                                         store: Path, tmp_path: Path) -> None:
    tiny = _ids(store, "tiny")
    train_id = next(i for i, k in tiny.items() if k == "train")
    pending = next(i for i, k in _ids(store, "other").items() if k == "train")
    running = next(i for i, k in _ids(store, "other").items() if k == "eval")
    # resumable state of a pending task, a running task's folder, an orphan, a leftover
    for task_id in (pending, running):
        (store / "work" / task_id / "checkpoints").mkdir(parents=True)
        (store / "work" / task_id / "checkpoints" / "state").write_bytes(b"x" * 1000)
    db = Store.open(store)
    with db.session() as session:
        session.execute(update(TaskModel).where(TaskModel.id == running).values(
            state=TaskState.RUNNING, lease_owner="elsewhere:1:abc", lease_expires=4e9))
    orphan = store / "work" / ("f" * 64)
    orphan.mkdir()
    (orphan / "output.staging").mkdir()
    (orphan / "output.staging" / "half.bin").write_bytes(b"y" * 5000)
    leftover = store / "artifacts" / "eval" / f"{'e' * 64}.discarded.123"
    leftover.mkdir()
    (leftover / "x").write_bytes(b"z" * 300)
    before_md = report_md(monkeypatch, capsys, store, tmp_path / "before")
    before = snapshot(store)

    code, out, _ = cli(monkeypatch, capsys, "store", "gc", "--keep", "chosen", "--store",
                       str(store))
    assert code == 0 and "dry run: would free" in out
    assert snapshot(store) == before
    promised = int(out.split("would free ")[1].split("(")[1].split(" bytes")[0])

    code, out, err = cli(monkeypatch, capsys, "store", "gc", "--keep", "chosen", "--yes",
                         "--store", str(store))
    assert code == 0, err
    freed = int(out.split("freed ")[1].split("(")[1].split(" bytes")[0])
    after = snapshot(store)
    manifest = f"artifacts/train/{train_id}/MANIFEST.json"
    assert after[manifest] < before[manifest]  # rewritten without the removed checkpoints
    assert freed == promised == (sum(v for k, v in before.items() if k != manifest)
                                 - sum(v for k, v in after.items() if k != manifest))
    assert not any(path.startswith(f"work/{i}") for i in tiny for path in after)
    assert f"work/{pending}/checkpoints/state" in after
    assert f"work/{running}/checkpoints/state" in after
    assert not orphan.exists() and not leftover.exists()
    best = str(db_best(store, train_id))
    checkpoints = sorted(p.name for p in (store / "artifacts" / "train" / train_id /
                                          "checkpoints").iterdir())
    assert checkpoints == sorted({best, "latest"})
    recorded = [r[0] for r in rows(store, f"SELECT path FROM artifacts WHERE task_id = "
                                          f"'{train_id}'")]
    assert recorded and all(p.split("/")[1] in (best, "latest") for p in recorded
                            if p.startswith("checkpoints/"))
    assert report_md(monkeypatch, capsys, store, tmp_path / "after") == before_md
    code, out, _ = cli(monkeypatch, capsys, "verify", "--store", str(store))
    assert code == 0 and "all intact" in out
    code, out, _ = cli(monkeypatch, capsys, "store", "gc", "--keep", "chosen", "--store",
                       str(store))
    assert "would free 0 B" in out
    db.dispose()


def db_best(store: Path, train_id: str) -> object:
    summary = rows(store, "SELECT t.summary FROM tasks t JOIN edges e ON e.task_id = t.id "
                          f"WHERE e.input_id = '{train_id}' AND t.kind = 'eval'")[0][0]
    return json.loads(summary)["best_checkpoint"]


def test_gc_skips_a_work_folder_an_execution_holds(monkeypatch, capsys, store: Path) -> None:  # type: ignore[no-untyped-def]
    held = next(iter(_ids(store, "tiny")))
    fd = os.open(store / "work" / held / ".exec.lock", os.O_RDWR | os.O_CREAT)
    fcntl.flock(fd, fcntl.LOCK_EX)
    try:
        code, _, err = cli(monkeypatch, capsys, "store", "gc", "--yes", "--store", str(store))
    finally:
        os.close(fd)
    assert code == 0
    assert "an execution holds its lock" in err
    assert (store / "work" / held).is_dir()
    assert sum(1 for _ in (store / "work").iterdir()) == 1


def test_bad_gc_option_exits_2(monkeypatch, capsys, store: Path) -> None:  # type: ignore[no-untyped-def]
    before = snapshot(store)
    code, _, err = cli(monkeypatch, capsys, "store", "gc", "--keep", "best", "--yes",
                       "--store", str(store))
    assert code == 2 and "--keep 'best' is not allowed; the only value is 'chosen'" in err
    assert snapshot(store) == before


def test_sweep_delete_keeps_what_another_sweep_uses(monkeypatch, capsys, store: Path) -> None:  # type: ignore[no-untyped-def]
    tiny, other = _ids(store, "tiny"), _ids(store, "other")
    before = snapshot(store)
    code, out, _ = cli(monkeypatch, capsys, "sweep", "delete", "tiny", "--store", str(store))
    assert code == 0 and "would remove 2 tasks (1 eval, 1 train)" in out
    assert "keeps 6 that other sweeps use" in out and "dry run" in out
    assert snapshot(store) == before
    code, out, err = cli(monkeypatch, capsys, "sweep", "delete", "tiny", "--yes", "--store",
                         str(store))
    assert code == 0, err
    names = [r[0] for r in rows(store, "SELECT name FROM sweeps")]
    assert names == ["other"]
    left = dict(rows(store, "SELECT id, kind FROM tasks"))
    assert set(left) == set(other)
    gone = [i for i in tiny if i not in other]
    for task_id in gone:
        assert not (store / "artifacts" / tiny[task_id] / task_id).exists()
        assert not (store / "work" / task_id).exists()
        assert not list(store.glob(f"logs/{task_id[:2]}/{task_id}.*"))
        assert not rows(store, f"SELECT 1 FROM trials WHERE task_id = '{task_id}'")
    for task_id in other:
        if task_id in tiny:
            assert (store / "artifacts" / tiny[task_id] / task_id / "MANIFEST.json").exists()
    assert rows(store, "PRAGMA foreign_key_check") == []
    code, _, _ = cli(monkeypatch, capsys, "verify", "--store", str(store))
    assert code == 0


def test_sweep_delete_refused_while_a_task_runs(monkeypatch, capsys, store: Path) -> None:  # type: ignore[no-untyped-def]
    train_id = next(i for i, k in _ids(store, "tiny").items() if k == "train")
    db = Store.open(store)
    with db.session() as session:
        session.execute(update(TaskModel).where(TaskModel.id == train_id).values(
            state=TaskState.RUNNING))
    db.dispose()
    before = snapshot(store)
    code, _, err = cli(monkeypatch, capsys, "sweep", "delete", "tiny", "--yes", "--store",
                       str(store))
    assert code == 2 and f"task {train_id[:12]} (train) is running" in err
    assert "cotrainctl cancel tiny" in err
    assert snapshot(store) == before
    assert len(_ids(store, "tiny")) == 8


def test_archive_then_restore_into_another_store(monkeypatch, capsys, store: Path,  # type: ignore[no-untyped-def]
                                                 tmp_path: Path) -> None:
    archive = tmp_path / "tiny.tar"
    code, out, _ = cli(monkeypatch, capsys, "sweep", "archive", "tiny", "-o", str(archive),
                       "--store", str(store))
    assert code == 0 and "dry run" in out and not archive.exists()
    code, out, err = cli(monkeypatch, capsys, "tag", "tiny", "--add", "kept", "--note",
                         "archived copy", "--store", str(store))
    assert code == 0, err
    code, out, err = cli(monkeypatch, capsys, "sweep", "archive", "tiny", "-o", str(archive),
                         "--yes", "--store", str(store))
    assert code == 0, err
    assert "8 tasks (8 published)" in out and archive.is_file()
    fresh = tmp_path / "fresh"
    code, out, err = cli(monkeypatch, capsys, "sweep", "restore", str(archive), "--store",
                         str(fresh))
    assert code == 2 and "no cotrainctl store" in err and not fresh.exists()
    assert cli(monkeypatch, capsys, "store", "init", "--store", str(fresh))[0] == 0
    code, out, err = cli(monkeypatch, capsys, "sweep", "restore", str(archive), "--store",
                         str(fresh))
    assert code == 0, err
    assert "8 new tasks" in out
    assert report_md(monkeypatch, capsys, fresh, tmp_path / "r2") == \
        report_md(monkeypatch, capsys, store, tmp_path / "r1")
    code, _, _ = cli(monkeypatch, capsys, "verify", "--store", str(fresh))
    assert code == 0
    assert rows(fresh, "SELECT tags, note FROM sweeps") == [('["kept"]', "archived copy")]
    db = Store.open(fresh)
    with db.session(readonly=True) as session:
        assert len(list(session.scalars(select(SweepTaskModel.task_id)))) == 8
    db.dispose()
    before = snapshot(fresh)
    code, _, err = cli(monkeypatch, capsys, "sweep", "restore", str(archive), "--store",
                       str(fresh))
    assert code == 2 and "already has a sweep named 'tiny'" in err
    assert snapshot(fresh) == before


@pytest.mark.parametrize("args, message", [
    (["store", "du", "nope"], "no sweep named 'nope'"),
    (["sweep", "delete", "nope", "--yes"], "no sweep named 'nope'"),
    (["sweep", "archive", "nope", "-o", "{tmp}/a.tar", "--yes"], "no sweep named 'nope'"),
    (["sweep", "restore", "{tmp}/garbage.tar"], "not a sweep archive"),
    (["sweep", "restore", "{tmp}/none.tar"], "no such archive"),
])
def test_bad_input_exits_2_and_changes_nothing(monkeypatch, capsys, store: Path,  # type: ignore[no-untyped-def]
                                               tmp_path: Path, args: list[str],
                                               message: str) -> None:
    (tmp_path / "garbage.tar").write_bytes(os.urandom(2048))
    before = snapshot(store)
    database = rows(store, "SELECT COUNT(*) FROM tasks") + rows(store, "SELECT name FROM sweeps")
    code, _, err = cli(monkeypatch, capsys, *[a.format(tmp=tmp_path) for a in args], "--store",
                       str(store))
    assert code == 2 and message in err and "Traceback" not in err
    assert snapshot(store) == before
    assert rows(store, "SELECT COUNT(*) FROM tasks") + rows(store, "SELECT name FROM sweeps") \
        == database
    assert not (tmp_path / "a.tar").exists()
