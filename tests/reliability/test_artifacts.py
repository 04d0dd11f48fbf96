"""Faults 4 and 5: published outputs are checked before use, and publication is durable.

A truncated or tampered output of a succeeded task is never consumed: its user's attempt
stops before reading it, the input is re-made and the user runs on the good copy;
``cotrainctl verify`` finds what is corrupt (exit 3) and ``retry --force`` re-makes it with its
dependents. A torn ``MANIFEST.json`` never crashes a run; leftover ``*.tmp`` files are never
published; files and folders are fsynced before the manifest names them.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest
from sqlalchemy import select

from cotrainctl.plan.builder import Cell, Plan
from cotrainctl.plan.spec import TaskSpec
from cotrainctl.store.db import Store
from cotrainctl.store.models import AttemptModel, TaskModel, TaskState
from cotrainctl.tasks import execute as execute_module
from cotrainctl.tasks.execute import (
    CorruptInputError,
    corrupt_inputs,
    read_finished,
    run_inline,
    verify_manifest,
)
from cotrainctl.testing.cli import run_cli as cli
from tests.reliability.helpers import run_plan


def _specs() -> tuple[TaskSpec, TaskSpec]:
    a = TaskSpec("steps", 1, {"steps": 2, "step_s": 0.0, "tag": "a"}, {}, "a")
    b = TaskSpec("steps", 1, {"steps": 3, "step_s": 0.0, "tag": "b"}, {"x": a.id}, "b")
    return a, b


def _out(store: Store, task: TaskSpec) -> Path:
    return store.layout.artifact_dir("steps", task.id) / "out.json"


def _attempt_states(store: Store, task: TaskSpec) -> list[str]:
    with store.session(readonly=True) as session:
        return list(session.scalars(select(AttemptModel.state).where(
            AttemptModel.task_id == task.id).order_by(AttemptModel.number)))


def test_truncated_input_is_remade_not_consumed(store: Store) -> None:
    a, b = _specs()
    assert run_plan(store, Plan("first", [], {a.id: a}))[1] == 0
    good = _out(store, a).read_text()
    _out(store, a).write_text(good[: len(good) // 2])  # a torn write, a full disk, bit rot
    _, code = run_plan(store, Plan("second", [Cell(0, None, {"b": b.id})], {a.id: a, b.id: b}),
                       retries=0)
    assert code == 0
    assert _out(store, a).read_text() == good  # re-made
    assert json.loads(_out(store, b).read_text())["total"] == 5  # consumed the good copy
    assert _attempt_states(store, a) == ["succeeded", "succeeded"]
    assert _attempt_states(store, b) == ["failed", "succeeded"]  # stopped before reading
    with store.session(readonly=True) as session:
        task_b = session.get(TaskModel, b.id)
    assert task_b is not None and task_b.failures == 0  # not counted against its budget


def test_input_check_names_the_corrupt_input(tmp_path: Path) -> None:
    a, _ = _specs()
    folder = run_inline("steps", dict(a.params), tmp_path, task_id="aaaa0001")
    assert verify_manifest(folder) == []
    (folder / "out.json").write_text('{"total": 999, "tag": "a"}')  # valid JSON, wrong data
    problems = verify_manifest(folder)
    assert len(problems) == 1 and problems[0].startswith("out.json: 26 bytes, manifest says")
    ref = {"x": {"task_id": "aaaa0001", "kind": "steps", "params": {}, "path": str(folder)}}
    with pytest.raises(CorruptInputError) as info:
        run_inline("steps", {"steps": 1, "step_s": 0.0}, tmp_path, task_id="bbbb0002",
                   inputs=ref)
    assert corrupt_inputs(f"CorruptInputError: {info.value}") == ["aaaa0001"]
    assert not (tmp_path / "artifacts" / "steps" / "bbbb0002").exists()


def test_verify_finds_tampering_and_retry_force_remakes_with_dependents(
        monkeypatch, capsys, store: Store) -> None:  # type: ignore[no-untyped-def]
    a, b = _specs()
    plan = Plan("tamper", [Cell(0, None, {"b": b.id})], {a.id: a, b.id: b})
    assert run_plan(store, plan)[1] == 0
    where = ("--store", str(store.layout.root))
    assert cli(monkeypatch, capsys, "verify", *where)[0] == 0
    assert cli(monkeypatch, capsys, "verify", "tamper", *where)[0] == 0
    _out(store, a).write_text(_out(store, a).read_text().replace('"total": 2', '"total": 7'))
    code, out, _ = cli(monkeypatch, capsys, "verify", *where)
    assert code == 3
    assert f"corrupt steps {a.id[:12]} a" in out and "out.json: sha256 differs" in out
    assert f"cotrainctl retry --force {a.id[:12]}" in out and b.id[:12] not in out
    # a manifest rewritten to match the tampered file is caught by the store's checksums
    from cotrainctl.tasks.execute import write_manifest

    write_manifest(_out(store, a).parent, {"total": 7})
    code, out, _ = cli(monkeypatch, capsys, "verify", *where)
    assert code == 3 and "differs from the checksum recorded in the store" in out
    code, _, err = cli(monkeypatch, capsys, "retry", a.id[:12], *where)
    assert code == 2 and "--force" in err
    code, out, _ = cli(monkeypatch, capsys, "retry", "--force", a.id[:12], *where)
    assert code == 0 and "1 dependent" in out
    with store.session(readonly=True) as session:
        assert session.get(TaskModel, a.id).state == TaskState.READY  # type: ignore[union-attr]
        assert session.get(TaskModel, b.id).state == TaskState.PENDING  # type: ignore[union-attr]
    assert not _out(store, a).exists() and not _out(store, b).exists()
    assert run_plan(store, plan)[1] == 0
    assert json.loads(_out(store, a).read_text())["total"] == 2
    assert json.loads(_out(store, b).read_text())["total"] == 5
    assert cli(monkeypatch, capsys, "verify", *where)[0] == 0


def test_verify_unknown_sweep_is_a_usage_error(monkeypatch, capsys, store: Store) -> None:  # type: ignore[no-untyped-def]
    code, _, err = cli(monkeypatch, capsys, "verify", "nope", "--store", str(store.layout.root))
    assert code == 2 and "no sweep named 'nope'" in err


def test_torn_manifest_is_discarded_and_the_task_runs_again(store: Store) -> None:
    a, _ = _specs()
    folder = store.layout.artifact_dir("steps", a.id)
    folder.mkdir(parents=True)
    (folder / "out.json").write_text('{"total": 2}')
    (folder / "MANIFEST.json").write_text('{"files": {"out.json": {"sha2')  # torn by a crash
    assert read_finished(folder) is None
    _, code = run_plan(store, Plan("torn", [], {a.id: a}), retries=0)
    assert code == 0
    assert verify_manifest(folder) == []
    assert json.loads((folder / "MANIFEST.json").read_text())["summary"]["total"] == 2


def test_leftover_tmp_is_never_listed_and_publication_is_fsynced(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    staging = tmp_path / "work" / "t1" / execute_module.STAGING
    staging.mkdir(parents=True)
    (staging / "MANIFEST.json.tmp").write_text("{")  # a killed earlier publication
    (staging / "half.json.tmp").write_text("{")
    synced: list[str] = []
    real_fsync = os.fsync

    def record(fd: int) -> None:
        synced.append(os.readlink(f"/proc/self/fd/{fd}"))
        real_fsync(fd)

    monkeypatch.setattr(execute_module.os, "fsync", record)
    folder = run_inline("steps", {"steps": 1, "step_s": 0.0}, tmp_path, task_id="t1")
    manifest = json.loads((folder / "MANIFEST.json").read_text())
    assert list(manifest["files"]) == ["out.json"]
    assert sorted(p.name for p in folder.iterdir()) == ["MANIFEST.json", "out.json"]
    assert str(staging / "out.json") in synced  # the data, before the manifest names it
    # the manifest, written to a temporary file next to it and synced before its rename
    manifest_tmp = [p for p in synced if Path(p).parent == staging
                    and Path(p).name.startswith(".MANIFEST.json.") and p.endswith(".tmp")]
    assert len(manifest_tmp) == 1
    assert str(folder.parent) in synced  # the rename itself
    assert synced.index(str(staging / "out.json")) < synced.index(
        manifest_tmp[0])
