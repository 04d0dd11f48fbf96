"""Inputs are checked against the checksums the store recorded, not only their own manifest.

A file rewritten together with its ``MANIFEST.json`` (both consistent, so the manifest check
alone passes) is re-made before its user reads it, whether or not the rewrite kept the file's
size and mtime. An unchanged input costs a stat per file: nothing is hashed.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import pytest
from sqlalchemy import select

from cotrainctl import workdir as workdir_module
from cotrainctl.plan.builder import Cell, Plan
from cotrainctl.plan.spec import TaskSpec
from cotrainctl.store.db import Store
from cotrainctl.store.models import AttemptModel, TaskModel
from cotrainctl.store.queries import recorded_outputs
from cotrainctl.tasks.base import InputArtifact
from cotrainctl.tasks.execute import (
    CorruptInputError,
    run_inline,
    verify_inputs,
    verify_manifest,
    write_manifest,
)
from cotrainctl.workdir import read_manifest, verify_recorded
from tests.reliability.helpers import run_plan
from tests.reliability.test_artifacts import _specs


def _attempt_states(store: Store, task: TaskSpec) -> list[str]:
    with store.session(readonly=True) as session:
        return list(session.scalars(select(AttemptModel.state).where(
            AttemptModel.task_id == task.id).order_by(AttemptModel.number)))


def _rewrite_consistently(folder: Path, total: int, *, keep_size_and_mtime: bool) -> None:
    """Replace ``out.json`` and write a manifest that matches it: the manifest check passes."""
    out = folder / "out.json"
    before = out.stat()
    data = json.loads(out.read_text())
    data["total"] = total
    text = json.dumps(data)
    if keep_size_and_mtime:
        assert len(text) == before.st_size, "pick a total of as many digits"
    out.write_text(text)
    summary = read_manifest(folder)["summary"]  # type: ignore[index]
    write_manifest(folder, {**summary, "total": total})
    if keep_size_and_mtime:
        os.utime(out, ns=(before.st_atime_ns, before.st_mtime_ns))
    assert verify_manifest(folder) == []  # what the worker checked before: it passes


@pytest.mark.parametrize("keep_size_and_mtime", [False, True])
def test_input_rewritten_with_its_manifest_is_remade_not_consumed(
        store: Store, keep_size_and_mtime: bool) -> None:
    a, b = _specs()
    assert run_plan(store, Plan("first", [], {a.id: a}))[1] == 0
    folder = store.layout.artifact_dir("steps", a.id)
    good = (folder / "out.json").read_text()
    _rewrite_consistently(folder, 8 if keep_size_and_mtime else 908,
                          keep_size_and_mtime=keep_size_and_mtime)
    _, code = run_plan(store, Plan("second", [Cell(0, None, {"b": b.id})], {a.id: a, b.id: b}),
                       retries=0)
    assert code == 0
    assert (folder / "out.json").read_text() == good  # re-made
    out_b = json.loads((store.layout.artifact_dir("steps", b.id) / "out.json").read_text())
    assert out_b["total"] == 5  # 3 + the good copy's 2, never 3 + the rewritten total
    assert _attempt_states(store, a) == ["succeeded", "succeeded"]
    assert _attempt_states(store, b) == ["failed", "succeeded"]  # stopped before reading
    with store.session(readonly=True) as session:
        task_b = session.get(TaskModel, b.id)
        assert task_b is not None and task_b.failures == 0  # not counted against its budget
        assert task_b.summary is not None and task_b.summary["total"] == 5


def _published(tmp_path: Path) -> tuple[Path, dict[str, tuple[str, int]], float]:
    """A published ``steps`` folder, its checksums as the store would record them, and a
    finished_at just after its publication."""
    folder = run_inline("steps", {"steps": 2, "step_s": 0.0}, tmp_path, task_id="aaaa0001")
    manifest = read_manifest(folder)
    assert manifest is not None
    recorded = {name: (info["sha256"], info["bytes"]) for name, info in manifest["files"].items()}
    finished_at = max((folder / name).stat().st_mtime for name in recorded) + 1.0
    return folder, recorded, finished_at


def test_unchanged_input_is_not_hashed(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    folder, recorded, finished_at = _published(tmp_path)
    hashed: list[Path] = []
    real = workdir_module.checksum
    monkeypatch.setattr(workdir_module, "checksum", lambda p: hashed.append(p) or real(p))
    assert verify_recorded(folder, recorded, finished_at) == []
    assert hashed == []  # stat and compare only
    assert verify_recorded(folder, recorded, None) == []  # no finished_at: hash to be sure
    assert hashed == [folder / "out.json"]


def test_recorded_checksums_catch_what_the_manifest_does_not(tmp_path: Path) -> None:
    folder, recorded, finished_at = _published(tmp_path)
    out = folder / "out.json"
    before = out.stat()
    # same size, mtime put back, manifest rewritten to match: only the store can tell
    out.write_text(out.read_text().replace('"total": 2', '"total": 7'))
    write_manifest(folder, {"total": 7})
    os.utime(out, ns=(before.st_atime_ns, before.st_mtime_ns))
    assert verify_manifest(folder) == []
    assert verify_recorded(folder, recorded, finished_at) == [
        "out.json: sha256 differs from the checksum recorded in the store"]
    artifact = InputArtifact("x", "aaaa0001", "steps", {}, folder, checksums=recorded,
                             finished_at=finished_at)
    with pytest.raises(CorruptInputError, match=r"\(task aaaa0001\) is corrupt"):
        verify_inputs({"x": artifact})
    verify_inputs({"x": InputArtifact("x", "aaaa0001", "steps", {}, folder)})  # manifest only


def test_recorded_checksums_other_problems(tmp_path: Path) -> None:
    folder, recorded, finished_at = _published(tmp_path)
    # a file added with a manifest entry of its own is not what the store recorded
    (folder / "extra.json").write_text("{}")
    write_manifest(folder, {"total": 2})
    assert verify_recorded(folder, recorded, finished_at) == [
        "extra.json: in the manifest, not recorded in the store"]
    (folder / "extra.json").unlink()
    write_manifest(folder, {"total": 2})
    assert verify_recorded(folder, recorded, finished_at) == []
    # a size change is caught without hashing, whatever the mtime
    (folder / "out.json").write_text('{"total": 2}')
    assert verify_recorded(folder, recorded, time.time() + 3600)[0].startswith(
        "out.json: 12 bytes, the store recorded")
    # a recorded file gone from the disk and the manifest was pruned (store gc): no problem
    (folder / "out.json").unlink()
    write_manifest(folder, {"total": 2})
    assert verify_recorded(folder, recorded, finished_at) == []
    (folder / "MANIFEST.json").unlink()
    assert "no MANIFEST.json" in verify_recorded(folder, recorded, finished_at)[0]


def test_the_coordinator_hands_over_the_recorded_checksums(store: Store) -> None:
    a, b = _specs()
    assert run_plan(store, Plan("first", [], {a.id: a}))[1] == 0
    with store.session(readonly=True) as session:
        recorded = recorded_outputs(session, [a.id, b.id])
        finished = session.get(TaskModel, a.id).finished_at  # type: ignore[union-attr]
    assert list(recorded) == [a.id]  # b recorded nothing (yet)
    manifest = read_manifest(store.layout.artifact_dir("steps", a.id))
    assert manifest is not None
    assert recorded[a.id].checksums == {
        name: (info["sha256"], info["bytes"]) for name, info in manifest["files"].items()}
    assert recorded[a.id].finished_at == finished
