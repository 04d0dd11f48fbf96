"""Read-only views of the store for ``status``, ``logs`` and reports."""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field
from typing import Any

from sqlalchemy import func, select, update
from sqlalchemy.orm import Session

from cotrainctl.store.models import (
    AttemptModel,
    SweepModel,
    SweepTaskModel,
    TaskModel,
    TaskState,
    table,
)


@dataclass
class RunningTask:
    id: str
    kind: str
    label: str
    attempt: int
    started_at: float
    heartbeat_at: float | None
    progress: dict[str, Any] | None
    external_id: str | None
    external_state: str | None
    runner: str


@dataclass
class FailedTask:
    id: str
    kind: str
    label: str
    attempts: int
    error: str


@dataclass
class SweepStatus:
    name: str
    counts: dict[str, dict[str, int]]  # kind → state → n
    running: list[RunningTask] = field(default_factory=list)
    failed: list[FailedTask] = field(default_factory=list)
    updated_at: float = 0.0

    def totals(self) -> dict[str, int]:
        result: dict[str, int] = {}
        for states in self.counts.values():
            for state, n in states.items():
                result[state] = result.get(state, 0) + n
        return result

    def to_json(self) -> dict[str, Any]:
        return {**asdict(self), "totals": self.totals()}


def sweep_status(session: Session, sweep: SweepModel, *, state: str | None = None,
                 limit: int = 20) -> SweepStatus:
    tasks, links = table(TaskModel), table(SweepTaskModel)
    rows = session.execute(
        select(tasks.c.kind, tasks.c.state, func.count())
        .select_from(links.join(tasks, links.c.task_id == tasks.c.id))
        .where(links.c.sweep_id == sweep.id).group_by(tasks.c.kind, tasks.c.state))
    counts: dict[str, dict[str, int]] = {}
    for kind, task_state, n in rows:
        counts.setdefault(kind, {})[task_state] = n
    status = SweepStatus(sweep.name, counts, updated_at=sweep.updated_at)
    in_sweep = select(links.c.task_id).where(links.c.sweep_id == sweep.id)
    if state in (None, TaskState.RUNNING):
        attempts = table(AttemptModel)
        query = (select(tasks.c.id, tasks.c.kind, tasks.c.label, attempts.c.number.label("attempt"),
                        attempts.c.started_at, attempts.c.heartbeat_at, attempts.c.progress,
                        attempts.c.external_id, attempts.c.external_state, attempts.c.runner)
                 .select_from(tasks.join(attempts, attempts.c.task_id == tasks.c.id))
                 .where(tasks.c.state == TaskState.RUNNING, attempts.c.ended_at.is_(None),
                        tasks.c.id.in_(in_sweep))
                 .order_by(attempts.c.started_at).limit(limit))
        status.running = [RunningTask(**row._mapping) for row in session.execute(query)]
    if state in (None, TaskState.FAILED):
        query = (select(tasks.c.id, tasks.c.kind, tasks.c.label, tasks.c.attempts, tasks.c.error)
                 .where(tasks.c.state == TaskState.FAILED, tasks.c.id.in_(in_sweep))
                 .order_by(tasks.c.updated_at.desc()).limit(limit))
        status.failed = [FailedTask(r[0], r[1], r[2], r[3], r[4] or "") for r in
                         session.execute(query)]
    return status


def all_sweeps(session: Session) -> list[SweepModel]:
    return list(session.scalars(select(SweepModel).order_by(SweepModel.updated_at.desc())))


def latest_attempt(session: Session, task_id: str) -> AttemptModel | None:
    return session.scalar(select(AttemptModel).where(AttemptModel.task_id == task_id)
                          .order_by(AttemptModel.number.desc()).limit(1))


def reset_for_retry(session: Session, task_ids: list[str]) -> int:
    """Make failed/cancelled/interrupted tasks runnable again with a fresh retry budget."""
    if not task_ids:
        return 0
    result = session.execute(
        update(TaskModel).where(TaskModel.id.in_(task_ids),
                                TaskModel.state.in_((TaskState.FAILED, TaskState.CANCELLED,
                                                     TaskState.INTERRUPTED)))
        .values(state=TaskState.READY, attempts=0, retry_after=0.0, error=None,
                updated_at=time.time()))
    return int(getattr(result, "rowcount", 0) or 0)


def cancel_tasks(session: Session, task_ids: list[str]) -> int:
    """Mark unfinished tasks cancelled; a running coordinator stops their work."""
    result = session.execute(
        update(TaskModel).where(TaskModel.id.in_(task_ids),
                                TaskModel.state.notin_(TaskState.DONE))
        .values(state=TaskState.CANCELLED, updated_at=time.time(), finished_at=time.time()))
    return int(getattr(result, "rowcount", 0) or 0)
