"""Checking published outputs against their checksums: ``cotrainctl verify``.

A succeeded task's folder must match its ``MANIFEST.json`` (every listed file present, with
its size and sha256) and the manifest must match the checksums the store recorded when the
task succeeded, so neither a damaged file nor a rewritten manifest passes.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from sqlalchemy import select
from sqlalchemy.orm import Session

from cotrainctl.store.db import StoreLayout
from cotrainctl.store.models import ArtifactModel, TaskModel, TaskState
from cotrainctl.store.queries import chunks
from cotrainctl.workdir import verify_manifest


@dataclass
class CorruptTask:
    """A succeeded task whose published outputs do not match their checksums."""

    id: str
    kind: str
    label: str
    problems: list[str]


def recorded_checksums(session: Session, task_id: str) -> dict[str, tuple[str, int]]:
    """path → (sha256, bytes) the store recorded when the task succeeded."""
    rows = session.execute(select(ArtifactModel.path, ArtifactModel.sha256, ArtifactModel.bytes)
                           .where(ArtifactModel.task_id == task_id))
    return {path: (sha, size) for path, sha, size in rows}


def verify_tasks(session: Session, layout: StoreLayout, task_ids: Sequence[str] | None = None,
                 ) -> tuple[int, list[CorruptTask]]:
    """Check every succeeded task (of ``task_ids``, default: the whole store).

    Returns (number of tasks checked, the corrupt ones in id order). Reads files only.
    """
    query = select(TaskModel.id, TaskModel.kind, TaskModel.label).where(
        TaskModel.state == TaskState.SUCCEEDED)
    rows = []
    if task_ids is None:
        rows = list(session.execute(query.order_by(TaskModel.id)))
    else:
        for part in chunks(sorted(set(task_ids))):
            rows.extend(session.execute(query.where(TaskModel.id.in_(part))))
        rows.sort(key=lambda r: r.id)
    corrupt = []
    for task_id, kind, label in rows:
        folder = layout.artifact_dir(kind, task_id)
        problems = verify_manifest(folder, recorded_checksums(session, task_id))
        if not problems and kind == "import":
            problems = _referenced_data_problems(folder)
        if problems:
            corrupt.append(CorruptTask(task_id, kind, label, problems))
    return len(rows), corrupt


def _referenced_data_problems(folder: Path) -> list[str]:
    """An import that references data in place: has the data changed since it was imported?"""
    from cotrainctl.data.fingerprint import changed_since

    try:
        reference = json.loads((folder / "store.json").read_text())
    except (OSError, ValueError):
        return []  # a copied or converted import: its files are under the manifest
    if "fingerprint" not in reference:
        return []
    problem = changed_since(Path(reference["path"]), reference["fingerprint"])
    return [problem] if problem is not None else []
