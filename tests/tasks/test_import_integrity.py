"""Imports that reference data in place detect later changes; copies never follow links out."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from cotrainctl.data.episodes import EpisodeWriter
from cotrainctl.errors import TaskError
from cotrainctl.store.integrity import _referenced_data_problems
from cotrainctl.tasks.base import InputArtifact
from cotrainctl.tasks.dataset_view import store_path
from cotrainctl.tasks.execute import run_inline

ROOT = Path(__file__).resolve().parents[2]


def _store(path: Path) -> Path:
    writer = EpisodeWriter(path, {"source": "robot"})
    n = 3
    writer.add({"state": np.zeros((n, 3)), "action": np.zeros((n, 2)),
                "overhead_camera": np.zeros((n, 8, 8, 3), np.uint8),
                "wrist_camera": np.zeros((n, 8, 8, 3), np.uint8)})
    return path


def test_a_referenced_import_records_its_content_and_notices_changes(tmp_path) -> None:
    source = _store(tmp_path / "robot.zarr")
    out = run_inline("import", {"path": str(source)}, tmp_path, task_id="ref")
    reference = json.loads((out / "store.json").read_text())
    assert reference["path"] == str(source.resolve()) and len(reference["sha256"]) == 64
    artifact = InputArtifact(role="target", task_id="ref" * 5, kind="import", params={},
                             path=out)
    assert store_path(artifact) == source.resolve() and _referenced_data_problems(out) == []
    victim = next(p for p in sorted(source.rglob("*")) if p.is_file() and p.name != "zarr.json")
    victim.write_bytes(victim.read_bytes() + b"\0")  # someone edits the data after the import
    (problem,) = _referenced_data_problems(out)
    assert "changed since it was imported" in problem
    with pytest.raises(TaskError, match="changed since it was imported.*retry --force"):
        store_path(artifact)


def test_a_copy_refuses_links_that_lead_out_of_the_dataset(tmp_path) -> None:
    source = _store(tmp_path / "robot.zarr")
    secret = tmp_path / "secret.txt"
    secret.write_text("not part of the dataset")
    os.symlink(secret, source / "notes.txt")
    with pytest.raises(TaskError, match="symbolic links point outside"):
        run_inline("import", {"path": str(source), "mode": "copy"}, tmp_path, task_id="cp")
    result = subprocess.run([sys.executable, "-m", "cotrainctl.cli.app", "import", str(source),
                             "--copy", "--store", str(tmp_path / "store")], cwd=ROOT,
                            capture_output=True, text=True, timeout=120)
    assert result.returncode == 2, result.stderr
    assert "notes.txt ->" in result.stderr and "Traceback" not in result.stderr
    assert not (tmp_path / "store" / "artifacts").exists()
