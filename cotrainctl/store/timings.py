"""How long finished tasks took: the measurements cost forecasts are fitted on."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from sqlalchemy import func, select
from sqlalchemy.orm import Session

from cotrainctl.store.models import AttemptModel, EdgeModel, TaskModel, TaskState
from cotrainctl.store.queries import chunks


@dataclass(frozen=True)
class Timing:
    """One succeeded task: its kind and params, its inputs' params and the seconds it ran
    (all its attempts together: an interrupted attempt's work is resumed, not redone)."""

    task_id: str
    kind: str
    params: dict[str, Any]
    inputs: dict[str, dict[str, Any]]
    seconds: float


#: summary keys of an adaptive sweep's passthrough tasks (a pruned rung, a stopped evaluation
#: round): they finish in a second without doing their work, so they measure nothing
PASSTHROUGH_KEYS = ("pruned", "stopped")


def finished_timings(session: Session) -> list[Timing]:
    """Every succeeded task of the store with its total attempt time, passthroughs left out."""
    seconds = (select(AttemptModel.task_id,
                      func.sum(AttemptModel.ended_at - AttemptModel.started_at).label("s"))
               .where(AttemptModel.ended_at.is_not(None))
               .group_by(AttemptModel.task_id).subquery())
    rows = session.execute(
        select(TaskModel.id, TaskModel.kind, TaskModel.params, TaskModel.summary, seconds.c.s)
        .join(seconds, seconds.c.task_id == TaskModel.id)
        .where(TaskModel.state == TaskState.SUCCEEDED)).all()
    rows = [row for row in rows
            if not any((row.summary or {}).get(key) for key in PASSTHROUGH_KEYS)]
    ids = [row.id for row in rows]
    inputs: dict[str, dict[str, dict[str, Any]]] = {}
    if ids:
        source = select(EdgeModel.task_id, EdgeModel.role, TaskModel.params).join(
            TaskModel, TaskModel.id == EdgeModel.input_id)
        for task_id, role, params in session.execute(source):
            inputs.setdefault(task_id, {})[role] = params
    return [Timing(row.id, row.kind, dict(row.params), inputs.get(row.id, {}),
                   float(row.s or 0.0)) for row in rows]


def succeeded_ids(session: Session, task_ids: list[str]) -> set[str]:
    """Which of ``task_ids`` the store already holds as succeeded."""
    found: set[str] = set()
    for part in chunks(task_ids):
        found.update(session.scalars(select(TaskModel.id).where(
            TaskModel.id.in_(part), TaskModel.state == TaskState.SUCCEEDED)))
    return found
