"""``store du``: the bytes of the store's folders by category, by task kind and by sweep (reads only)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session

from cotrainctl.store.db import Store
from cotrainctl.store.lifecycle import (
    CATEGORIES,
    StoreFiles,
    folder_bytes,
)
from cotrainctl.store.models import (
    SweepModel,
    SweepTaskModel,
    TaskModel,
)
from cotrainctl.store.queries import find_sweep


@dataclass
class SweepUsage:
    """Bytes of one sweep's tasks; ``shared`` counts the tasks other sweeps use too."""

    name: str
    tasks: int
    artifacts: int = 0
    work: int = 0
    logs: int = 0
    reports: int = 0
    shared: int = 0

    @property
    def total(self) -> int:
        return self.artifacts + self.work + self.logs + self.reports


@dataclass
class DiskUsage:
    """What ``cotrainctl store du`` shows."""

    totals: dict[str, int]  # category → bytes (plus "database", "leftovers")
    by_kind: dict[str, dict[str, int]]  # kind → {"tasks", "artifacts", "work", "logs"}
    sweeps: list[SweepUsage]

    def to_json(self) -> dict[str, Any]:
        return {"totals": self.totals, "by_kind": self.by_kind,
                "sweeps": [{**s.__dict__, "total": s.total} for s in self.sweeps]}


def _task_kinds(session: Session) -> dict[str, str]:
    return dict(session.execute(select(TaskModel.id, TaskModel.kind)).all())


def _sweep_members(session: Session) -> dict[str, list[str]]:
    """sweep name → its task ids."""
    members: dict[str, list[str]] = {}
    rows = session.execute(select(SweepModel.name, SweepTaskModel.task_id)
                           .join(SweepTaskModel, SweepTaskModel.sweep_id == SweepModel.id))
    for name, task_id in rows:
        members.setdefault(name, []).append(task_id)
    for name in session.scalars(select(SweepModel.name)):
        members.setdefault(name, [])
    return members


def disk_usage(session: Session, store: Store, sweep: str | None = None) -> DiskUsage:
    """Bytes of the store by category, by task kind and by sweep (``sweep``: that one only)."""
    layout = store.layout
    files = StoreFiles.scan(layout)
    kinds = _task_kinds(session)
    every = _sweep_members(session)
    members = every
    if sweep is not None:
        find_sweep(session, sweep)
        members = {sweep: members.get(sweep, [])}
        selected = set(members[sweep])
    else:
        selected = set(kinds) | set(files.artifacts) | set(files.work) | set(files.logs)
    count: dict[str, int] = {}
    for ids in every.values():
        for task_id in ids:
            count[task_id] = count.get(task_id, 0) + 1
    by_kind: dict[str, dict[str, int]] = {}
    for task_id in selected:
        kind = kinds.get(task_id) or files.artifact_kind.get(task_id) or "(not in the store)"
        row = by_kind.setdefault(kind, {"tasks": 0, "artifacts": 0, "work": 0, "logs": 0})
        row["tasks"] += 1
        for category in ("artifacts", "work", "logs"):
            row[category] += getattr(files, category).get(task_id, 0)
    sweeps = []
    for name, ids in sorted(members.items()):
        usage = SweepUsage(name, len(ids), reports=files.reports.get(name, 0))
        for task_id in ids:
            size = sum(getattr(files, c).get(task_id, 0) for c in ("artifacts", "work", "logs"))
            usage.artifacts += files.artifacts.get(task_id, 0)
            usage.work += files.work.get(task_id, 0)
            usage.logs += files.logs.get(task_id, 0)
            if count.get(task_id, 0) > 1:
                usage.shared += size
        sweeps.append(usage)
    if sweep is None:
        totals = {c: sum(getattr(files, c).values()) for c in CATEGORIES}
        totals["leftovers"] = sum(files.leftovers.values())
        totals["database"] = _database_bytes(store)
    else:
        only = sweeps[0]
        totals = {c: getattr(only, c) for c in CATEGORIES}
    return DiskUsage(totals, dict(sorted(by_kind.items())), sweeps)


def _database_bytes(store: Store) -> int:
    if not store.is_sqlite:
        return 0
    path = Path(store.url[len("sqlite:///"):])
    return sum(folder_bytes(Path(f"{path}{suffix}")) for suffix in ("", "-wal", "-shm"))
