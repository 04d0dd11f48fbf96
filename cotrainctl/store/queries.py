"""Reads of the store: finders and views. Nothing here writes.

Every function takes an open session (``Store.session(readonly=True)`` is enough) and only
SELECTs; finders raise project errors (:class:`UsageError` naming what was asked for and what
exists). Every write — task state, leases, plans, sweeps, real-world results, imports — is in
:mod:`cotrainctl.store.writes`; what tasks report (metrics, trials, records) is upserted by
:mod:`cotrainctl.store.events`.

The coordinator's reads (its task rows, the previous attempt it may re-attach to) are here
too, as plain snapshots, so that the ORM never carries a write out of this module by accident.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

from sqlalchemy import func, select, tuple_
from sqlalchemy.orm import Session

from cotrainctl.errors import UsageError
from cotrainctl.store.models import (
    ArtifactModel,
    AttemptModel,
    EdgeModel,
    SweepModel,
    SweepTaskModel,
    TaskModel,
    TaskState,
    table,
)

CHUNK = 900  # stays under SQLite's bound-parameter limit


def chunks(items: Sequence[Any], size: int = CHUNK) -> Iterable[Sequence[Any]]:
    for start in range(0, len(items), size):
        yield items[start : start + size]


def existing_task_ids(session: Session, ids: Sequence[str]) -> set[str]:
    found: set[str] = set()
    for part in chunks(list(ids)):
        found.update(session.scalars(select(TaskModel.id).where(TaskModel.id.in_(part))))
    return found


@dataclass
class RunningTask:
    """A running task and its open attempt: where it runs, its heartbeat and progress."""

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

    @property
    def done(self) -> float | None:
        """Work done so far (``ctx.progress``), None before the first report."""
        return (self.progress or {}).get("done")

    @property
    def total(self) -> float | None:
        return (self.progress or {}).get("total")

    @property
    def info(self) -> dict[str, Any]:
        """What the task reported with its progress (batch, loss, …)."""
        return dict((self.progress or {}).get("info") or {})

    def to_json(self) -> dict[str, Any]:
        return {**asdict(self), "done": self.done, "total": self.total, "info": self.info}


def _running_query() -> Any:
    """Running tasks joined with their open attempts, as :class:`RunningTask` columns."""
    tasks, attempts = table(TaskModel), table(AttemptModel)
    return (select(tasks.c.id, tasks.c.kind, tasks.c.label, attempts.c.number.label("attempt"),
                   attempts.c.started_at, attempts.c.heartbeat_at, attempts.c.progress,
                   attempts.c.external_id, attempts.c.external_state, attempts.c.runner)
            .select_from(tasks.join(attempts, attempts.c.task_id == tasks.c.id))
            .where(tasks.c.state == TaskState.RUNNING, attempts.c.ended_at.is_(None)))


def running_tasks(session: Session, sweep_id: int, limit: int = 20) -> list[RunningTask]:
    """The running tasks of a sweep with their open attempts, oldest first, at most ``limit``."""
    tasks, links, attempts = table(TaskModel), table(SweepTaskModel), table(AttemptModel)
    query = (_running_query()
             .where(tasks.c.id.in_(select(links.c.task_id).where(links.c.sweep_id == sweep_id)))
             .order_by(attempts.c.started_at).limit(limit))
    return [RunningTask(**row._mapping) for row in session.execute(query)]


def running_task(session: Session, task_id: str) -> RunningTask | None:
    """``task_id`` with its open attempt (the latest one) while it runs; else None."""
    tasks, attempts = table(TaskModel), table(AttemptModel)
    row = session.execute(_running_query().where(tasks.c.id == task_id)
                          .order_by(attempts.c.number.desc()).limit(1)).first()
    return RunningTask(**row._mapping) if row is not None else None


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
    #: the sweep's labels (``cotrainctl tag``)
    tags: list[str] = field(default_factory=list)
    note: str = ""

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
    status = SweepStatus(sweep.name, counts, updated_at=sweep.updated_at,
                         tags=list(sweep.tags or []), note=sweep.note or "")
    in_sweep = select(links.c.task_id).where(links.c.sweep_id == sweep.id)
    if state in (None, TaskState.RUNNING):
        status.running = running_tasks(session, sweep.id, limit)
    if state in (None, TaskState.FAILED):
        query = (select(tasks.c.id, tasks.c.kind, tasks.c.label, tasks.c.attempts, tasks.c.error)
                 .where(tasks.c.state == TaskState.FAILED, tasks.c.id.in_(in_sweep))
                 .order_by(tasks.c.updated_at.desc()).limit(limit))
        status.failed = [FailedTask(r[0], r[1], r[2], r[3], r[4] or "") for r in
                         session.execute(query)]
    return status


def all_sweeps(session: Session) -> list[SweepModel]:
    return list(session.scalars(select(SweepModel).order_by(SweepModel.updated_at.desc())))


def dependents_of(session: Session, task_ids: Iterable[str]) -> list[str]:
    """Every task that consumes the given ones, directly or through others (inputs first)."""
    seen: dict[str, None] = {}
    frontier = list(dict.fromkeys(task_ids))
    while frontier:
        users: list[str] = []
        for start in range(0, len(frontier), 900):
            users.extend(session.scalars(select(EdgeModel.task_id).where(
                EdgeModel.input_id.in_(frontier[start:start + 900]))))
        frontier = [u for u in dict.fromkeys(users) if u not in seen]
        seen.update(dict.fromkeys(frontier))
    return list(seen)


def kinds_of(session: Session, ids: list[str]) -> list[tuple[str, str]]:
    """(kind, id) of each task, in the order given."""
    kinds = dict(session.execute(select(TaskModel.id, TaskModel.kind)
                                 .where(TaskModel.id.in_(ids))).all())
    return [(kinds[t], t) for t in ids if t in kinds]


def find_sweep(session: Session, name: str) -> SweepModel:
    sweep = session.scalar(select(SweepModel).where(SweepModel.name == name))
    if sweep is None:
        names = list(session.scalars(select(SweepModel.name).order_by(SweepModel.name)))
        raise UsageError(
            f"no sweep named '{name}' in the store; sweeps: "
            f"{', '.join(names) or 'none (run a recipe first)'}"
        )
    return sweep


def find_task(session: Session, ref: str) -> TaskModel:
    """A task by full id or a unique prefix (≥ 6 characters)."""
    if len(ref) < 6:
        raise UsageError(f"task id '{ref}' is too short; give at least 6 characters")
    # `_` and `%` are LIKE wildcards: matched literally here
    matches = list(session.scalars(select(TaskModel).where(
        TaskModel.id.startswith(ref, autoescape=True)).limit(2)))
    if not matches:
        raise UsageError(f"no task with id starting '{ref}'")
    if len(matches) > 1:
        raise UsageError(f"task id prefix '{ref}' is ambiguous; give more characters")
    return matches[0]


def sweep_task_ids(session: Session, sweep_id: int) -> list[str]:
    return list(
        session.scalars(select(SweepTaskModel.task_id).where(SweepTaskModel.sweep_id == sweep_id))
    )


def dependencies(session: Session, task_ids: Sequence[str]) -> dict[str, dict[str, str]]:
    """task id → {role: input task id} for the given tasks."""
    result: dict[str, dict[str, str]] = {t: {} for t in task_ids}
    for part in chunks(list(task_ids)):
        for task, role, dep in session.execute(
            select(EdgeModel.task_id, EdgeModel.role, EdgeModel.input_id).where(
                EdgeModel.task_id.in_(part)
            )
        ):
            result[task][role] = dep
    return result


# -- tasks and attempts -------------------------------------------------------------------------
def task_states(session: Session, task_ids: Sequence[str]) -> dict[str, str]:
    """task id → state, for the given ids (unknown ids are left out)."""
    states: dict[str, str] = {}
    for part in chunks(list(task_ids)):
        states.update(session.execute(select(TaskModel.id, TaskModel.state)
                                      .where(TaskModel.id.in_(part))).all())
    return states


def task_state(session: Session, task_id: str) -> str | None:
    """The state of one task (None: no such task)."""
    return session.scalar(select(TaskModel.state).where(TaskModel.id == task_id))


def task_summary(session: Session, task_id: str) -> dict[str, Any]:
    """The summary a finished task recorded ({} when none or no such task)."""
    summary = session.scalar(select(TaskModel.summary).where(TaskModel.id == task_id))
    return dict(summary or {})


def failed_task_ids(session: Session, sweep_id: int | None = None) -> list[str]:
    """Every failed task (of one sweep when ``sweep_id``)."""
    query = select(TaskModel.id).where(TaskModel.state == TaskState.FAILED)
    if sweep_id is not None:
        query = query.where(TaskModel.id.in_(
            select(SweepTaskModel.task_id).where(SweepTaskModel.sweep_id == sweep_id)))
    return list(session.scalars(query))


def sweep_graph(session: Session, sweep_id: int) -> tuple[dict[str, str], dict[str, list[str]]]:
    """(task id → state, task id → input ids) of one sweep's tasks."""
    in_sweep = select(SweepTaskModel.task_id).where(SweepTaskModel.sweep_id == sweep_id)
    states = dict(session.execute(select(TaskModel.id, TaskModel.state)
                                  .where(TaskModel.id.in_(in_sweep))).all())
    inputs: dict[str, list[str]] = {}
    for task_id, input_id in session.execute(select(EdgeModel.task_id, EdgeModel.input_id)
                                             .where(EdgeModel.task_id.in_(in_sweep))):
        inputs.setdefault(task_id, []).append(input_id)
    return states, inputs


def latest_attempt(session: Session, task_id: str, number: int | None = None,
                   ) -> AttemptModel | None:
    """The task's last attempt row, or attempt ``number`` when given (None: none yet)."""
    query = select(AttemptModel).where(AttemptModel.task_id == task_id)
    if number is not None:
        query = query.where(AttemptModel.number == number)
    return session.scalar(query.order_by(AttemptModel.number.desc()).limit(1))


def attempt_logs(session: Session, task_id: str, first: int, last: int) -> list[tuple[int, str]]:
    """(number, log path) of the task's attempts ``first`` to ``last``."""
    if first > last:
        return []
    rows = session.execute(select(AttemptModel.number, AttemptModel.log_path).where(
        AttemptModel.task_id == task_id, AttemptModel.number.between(first, last))
        .order_by(AttemptModel.number)).all()
    return [(number, log) for number, log in rows]


def running_jobs(session: Session, task_ids: Sequence[str]) -> list[tuple[str, str | None]]:
    """(runner, external id) of the open attempts of the given running tasks."""
    rows: list[tuple[str, str | None]] = []
    for part in chunks(list(task_ids)):
        rows.extend(session.execute(
            select(AttemptModel.runner, AttemptModel.external_id)
            .join(TaskModel, TaskModel.id == AttemptModel.task_id)
            .where(AttemptModel.ended_at.is_(None), TaskModel.state == TaskState.RUNNING,
                   AttemptModel.task_id.in_(part), AttemptModel.external_id.is_not(None)))
            .tuples())
    return rows


# -- the coordinator's reads ---------------------------------------------------------------------
@dataclass
class TaskRow:
    """What the coordinator follows of a task row (the lease included)."""

    id: str
    kind: str
    label: str
    params: dict[str, Any]
    state: str
    attempts: int
    retry_after: float
    lease_owner: str | None
    lease_expires: float
    lease_epoch: int
    failures: int


_LEASE_COLUMNS = (TaskModel.id, TaskModel.state, TaskModel.attempts, TaskModel.retry_after,
                  TaskModel.lease_owner, TaskModel.lease_expires, TaskModel.lease_epoch,
                  TaskModel.failures)


def task_rows(session: Session, task_ids: Sequence[str]) -> list[TaskRow]:
    """The full rows of the given tasks (unknown ids are left out)."""
    rows: list[TaskRow] = []
    for part in chunks(list(task_ids)):
        rows.extend(TaskRow(*row) for row in session.execute(select(
            TaskModel.id, TaskModel.kind, TaskModel.label, TaskModel.params, TaskModel.state,
            TaskModel.attempts, TaskModel.retry_after, TaskModel.lease_owner,
            TaskModel.lease_expires, TaskModel.lease_epoch, TaskModel.failures)
            .where(TaskModel.id.in_(part))))
    return rows


def lease_rows(session: Session, task_ids: Sequence[str]) -> list[Any]:
    """(id, state, attempts, retry_after, lease_owner, lease_expires, lease_epoch, failures)
    rows of the given tasks: what changes while a sweep runs."""
    rows: list[Any] = []
    for part in chunks(list(task_ids)):
        rows.extend(session.execute(select(*_LEASE_COLUMNS).where(TaskModel.id.in_(part))))
    return rows


def held_leases(session: Session, owner: str, held: Sequence[tuple[str, int]]) -> set[str]:
    """The ids among ``held`` ((task id, epoch) pairs) whose lease ``owner`` still holds."""
    tasks = table(TaskModel)
    ours: set[str] = set()
    for part in chunks(list(held), 400):
        ours.update(session.scalars(select(tasks.c.id).where(
            tasks.c.lease_owner == owner,
            tuple_(tasks.c.id, tasks.c.lease_epoch).in_(list(part)))))
    return ours


def attempt_coordinator(session: Session, attempt_id: int) -> str | None:
    """The coordinator an attempt row names now (None: no such row)."""
    attempts = table(AttemptModel)
    return session.scalar(select(attempts.c.coordinator).where(attempts.c.id == attempt_id))


@dataclass(frozen=True)
class OpenAttempt:
    """A task's last attempt while it is still open (``ended_at`` unset): re-attach material."""

    id: int
    number: int
    runner: str
    external_id: str
    runner_data: dict[str, Any]
    log_path: str


def open_attempt(session: Session, task_id: str) -> OpenAttempt | None:
    """The task's last attempt if it has not ended, else None."""
    attempts = table(AttemptModel)
    row = session.execute(select(attempts.c.id, attempts.c.number, attempts.c.runner,
                                 attempts.c.external_id, attempts.c.runner_data,
                                 attempts.c.log_path, attempts.c.ended_at)
                          .where(attempts.c.task_id == task_id)
                          .order_by(attempts.c.number.desc()).limit(1)).first()
    if row is None or row.ended_at is not None:
        return None
    return OpenAttempt(row.id, row.number, row.runner or "", row.external_id or "",
                       dict(row.runner_data or {}), row.log_path or "")


@dataclass(frozen=True)
class RecordedOutputs:
    """What the store recorded of a succeeded task's published files: path → (sha256, bytes),
    and when the task was recorded as finished (None: never)."""

    checksums: dict[str, tuple[str, int]]
    finished_at: float | None


def recorded_outputs(session: Session, task_ids: Sequence[str]) -> dict[str, RecordedOutputs]:
    """The recorded checksums of the given tasks' outputs (tasks with none are left out)."""
    artifacts, tasks = table(ArtifactModel), table(TaskModel)
    result: dict[str, RecordedOutputs] = {}
    for part in chunks(sorted(set(task_ids))):
        for task_id, path, sha, size, finished in session.execute(
                select(artifacts.c.task_id, artifacts.c.path, artifacts.c.sha256,
                       artifacts.c.bytes, tasks.c.finished_at)
                .join(tasks, tasks.c.id == artifacts.c.task_id)
                .where(artifacts.c.task_id.in_(list(part)))):
            if task_id not in result:
                result[task_id] = RecordedOutputs({}, finished)
            result[task_id].checksums[path] = (sha, size)
    return result
