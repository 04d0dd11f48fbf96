"""Atomic writes: the destination is the old file or the new one, and no temporary is left."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

from cotrainctl.fsutil import atomic_path, atomic_write_bytes, atomic_write_json, atomic_write_text


def test_writes_replace_the_file_and_leave_no_temporary(tmp_path: Path) -> None:
    target = tmp_path / "state.json"
    atomic_write_json(target, {"a": 1})
    atomic_write_json(target, {"a": 2}, fsync=True, indent=1)
    assert json.loads(target.read_text()) == {"a": 2}
    atomic_write_text(tmp_path / "t.txt", "héllo")
    atomic_write_bytes(tmp_path / "b.bin", b"\x00\x01")
    assert (tmp_path / "t.txt").read_text(encoding="utf-8") == "héllo"
    assert (tmp_path / "b.bin").read_bytes() == b"\x00\x01"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["b.bin", "state.json", "t.txt"]


def test_a_failed_write_keeps_the_old_file(tmp_path: Path) -> None:
    target = tmp_path / "view.png"
    target.write_bytes(b"old")
    with pytest.raises(RuntimeError, match="disk"), atomic_path(target) as temp:
        assert temp.parent == tmp_path and temp.suffix == ".tmp"  # what manifests skip
        temp.write_bytes(b"half")
        raise RuntimeError("disk full")
    assert target.read_bytes() == b"old"
    assert [p.name for p in tmp_path.iterdir()] == ["view.png"]
    with atomic_path(target, keep_suffix=True) as temp:  # for writers that pick a format
        assert temp.name.endswith(".tmp.png")
        temp.write_bytes(b"new")
    assert target.read_bytes() == b"new"


def test_new_files_get_the_umask_permissions(tmp_path: Path) -> None:
    old = os.umask(0o022)
    try:
        atomic_write_text(tmp_path / "f", "x")
    finally:
        os.umask(old)
    assert (tmp_path / "f").stat().st_mode & 0o777 == 0o644


def test_task_progress_is_written_atomically(tmp_path: Path) -> None:
    from cotrainctl.tasks.base import PROGRESS_FILE, Resources, TaskContext

    ctx = TaskContext("t", "k", tmp_path, tmp_path / "out", {}, Resources())
    ctx.progress(3, 3, loss=0.5)
    assert json.loads((tmp_path / PROGRESS_FILE).read_text())["info"] == {"loss": 0.5}
    assert [p.name for p in tmp_path.iterdir()] == [PROGRESS_FILE]
