"""Every write of the store's state, in one module: the line between reads and writes.

Reads (finders, views, the coordinator's snapshots) are in :mod:`cotrainctl.store.queries`;
what tasks report (``events.jsonl`` → metrics, trials, records) is upserted by
:mod:`cotrainctl.store.events`. Everything else that changes a row is here:

* recording a plan (:func:`record_plan`), sweep labels (:func:`update_sweep_labels`);
* the coordinator's fenced lease writes (:class:`TaskLeases`: claim, open/adopt/close an
  attempt, renew, progress, end, release, reject — docs/architecture.md "Leases and fencing");
* what users do between runs: retry (:func:`reset_for_retry`, :func:`force_retry`), cancel
  (:func:`cancel_tasks`), re-make corrupt inputs (:func:`invalidate_tasks`);
* results recorded by hand (:func:`record_real_trials`) and published checksums
  (:func:`record_artifacts`);
* the lifecycle's rows: :func:`delete_sweep_rows`, :func:`insert_archive_rows`,
  :func:`forget_artifacts`.

Every function takes the caller's session, so one transaction can hold several writes (the
coordinator batches a poll round into one); none commits by itself.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
import socket
import time
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from sqlalchemy import JSON, and_, bindparam, delete, exists, insert, or_, select, tuple_, update
from sqlalchemy.orm import Session

from cotrainctl.errors import UsageError
from cotrainctl.store.db import Store, StoreLayout
from cotrainctl.store.events import upsert_trials
from cotrainctl.store.models import (
    ArtifactModel,
    AttemptModel,
    Base,
    CellModel,
    CellTaskModel,
    EdgeModel,
    MetricModel,
    RecordModel,
    SweepModel,
    SweepTaskModel,
    TaskModel,
    TaskState,
    TrialModel,
    table,
)
from cotrainctl.store.queries import (
    chunks,
    dependents_of,
    existing_task_ids,
    find_sweep,
    kinds_of,
)
from cotrainctl.workdir import read_manifest

if TYPE_CHECKING:  # the planner's output type only: the store does not import the planner
    from cotrainctl.plan.builder import Plan

#: the rows that belong to a task (deleted and archived with it)
TASK_TABLES: tuple[type, ...] = (EdgeModel, AttemptModel, MetricModel, TrialModel, RecordModel,
                                 ArtifactModel)


def _rowcount(result: Any) -> int:
    """Rows an UPDATE matched (the fence's answer)."""
    return int(getattr(result, "rowcount", 0) or 0)


# -- plans ----------------------------------------------------------------------------------------
def bulk_insert(session: Session, table_name: str, columns: Sequence[str],
                rows: Sequence[tuple[Any, ...]]) -> None:
    """Insert many rows through the driver's executemany (JSON columns given as JSON text).

    Planning a 100k-task grid inserts a few hundred thousand rows; SQLAlchemy's per-row
    parameter processing would cost more than the database does.
    """
    if not rows:
        return
    connection = session.connection()
    style = connection.dialect.paramstyle
    marks = {"qmark": "?", "format": "%s", "pyformat": "%s"}.get(style)
    quoted = ", ".join(connection.dialect.identifier_preparer.quote(c) for c in columns)
    if marks is None:  # an unusual driver: go through SQLAlchemy
        session.execute(insert(Base.metadata.tables[table_name]),
                        [dict(zip(columns, row, strict=True)) for row in rows])
        return
    sql = f"INSERT INTO {table_name} ({quoted}) VALUES ({', '.join([marks] * len(columns))})"
    connection.exec_driver_sql(sql, list(rows))


def record_plan(
    store: Store,
    plan: Plan,
    *,
    recipe_path: str = "",
    recipe_text: str = "",
    overrides: Sequence[str] = (),
    retries: int = 2,
    retry_backoff_s: float = 5.0,
) -> tuple[int, int]:
    """Record a sweep, its cells and tasks in one transaction. Idempotent.

    Returns (sweep id, number of tasks that were new to the store).
    """
    now = time.time()
    with store.session() as session:
        sweep = session.scalar(select(SweepModel).where(SweepModel.name == plan.name))
        recipe_hash = hashlib.sha256(recipe_text.encode()).hexdigest()
        if sweep is None:
            sweep = SweepModel(name=plan.name, created_at=now)
            session.add(sweep)
        sweep.recipe_path, sweep.recipe_text, sweep.recipe_hash = (
            recipe_path,
            recipe_text,
            recipe_hash,
        )
        sweep.overrides, sweep.retries, sweep.retry_backoff_s = (
            list(overrides),
            retries,
            retry_backoff_s,
        )
        sweep.updated_at = now
        session.flush()
        known = existing_task_ids(session, list(plan.tasks))
        new_tasks = [t for t in plan.tasks.values() if t.id not in known]
        bulk_insert(session, "tasks", (
            "id", "kind", "version", "params", "label", "state", "attempts", "retry_after",
            "lease_expires", "events_offset", "created_at", "updated_at"), [
            (t.id, t.kind, t.version, t.params_json, t.label, TaskState.PENDING, 0, 0.0, 0.0, 0,
             now, now) for t in new_tasks])
        bulk_insert(session, "edges", ("task_id", "role", "input_id"), [
            (t.id, role, dep) for t in new_tasks for role, dep in t.inputs.items()])
        session.execute(delete(SweepTaskModel).where(SweepTaskModel.sweep_id == sweep.id))
        bulk_insert(session, "sweep_tasks", ("sweep_id", "task_id"),
                    [(sweep.id, t) for t in plan.tasks])
        old_cells = select(CellModel.id).where(CellModel.sweep_id == sweep.id)
        session.execute(delete(CellTaskModel).where(CellTaskModel.cell_id.in_(old_cells)))
        session.execute(delete(CellModel).where(CellModel.sweep_id == sweep.id))
        bulk_insert(session, "cells", ("sweep_id", "index", "coords"),
                    [(sweep.id, c.index, json.dumps(c.coords.to_json() if c.coords else {}))
                     for c in plan.cells])
        if plan.cells:
            ids = dict(session.execute(select(CellModel.index, CellModel.id)
                                       .where(CellModel.sweep_id == sweep.id)).all())
            bulk_insert(session, "cell_tasks", ("cell_id", "role", "task_id"), [
                (ids[c.index], role, task) for c in plan.cells for role, task in c.tasks.items()])
        return sweep.id, len(new_tasks)



# -- retry, cancel, re-make ---------------------------------------------------------------------
def reset_for_retry(session: Session, task_ids: list[str]) -> int:
    """Make failed/cancelled/interrupted tasks runnable again with a fresh retry budget.

    The budget (``failures``) starts again from 0; attempt numbers go on from the last one,
    so the next attempt never collides with a recorded one.
    """
    if not task_ids:
        return 0
    result = session.execute(
        update(TaskModel).where(TaskModel.id.in_(task_ids),
                                TaskModel.state.in_((TaskState.FAILED, TaskState.CANCELLED,
                                                     TaskState.INTERRUPTED)))
        .values(state=TaskState.READY, failures=0, retry_after=0.0, error=None,
                updated_at=time.time()))
    return int(getattr(result, "rowcount", 0) or 0)



def _discard_outputs(layout: StoreLayout, kind: str, task_id: str) -> None:
    """Remove a task's published folder (renamed away first, so it vanishes at once)."""
    folder = layout.artifact_dir(kind, task_id)
    if not folder.exists():
        return
    trash = folder.with_name(f"{folder.name}.discarded.{os.getpid()}.{time.time_ns()}")
    os.replace(folder, trash)
    shutil.rmtree(trash, ignore_errors=True)


def invalidate_tasks(session: Session, layout: StoreLayout, task_ids: list[str], *,
                     state: str = TaskState.READY) -> list[str]:
    """Make succeeded tasks run again: their outputs are discarded, their state is ``state``.

    Only tasks that are succeeded change (a conditional update: a task another coordinator
    is re-making already is left alone). Returns the ids that changed.
    """
    changed: list[str] = []
    now = time.time()
    for task_id in task_ids:
        result = session.execute(
            update(TaskModel).where(TaskModel.id == task_id,
                                    TaskModel.state == TaskState.SUCCEEDED)
            .values(state=state, failures=0, retry_after=0.0, summary=None, error=None,
                    finished_at=None, updated_at=now))
        if int(getattr(result, "rowcount", 0) or 0) == 1:
            changed.append(task_id)
    if not changed:
        return changed
    session.execute(delete(ArtifactModel).where(ArtifactModel.task_id.in_(changed)))
    for task_id, kind in session.execute(select(TaskModel.id, TaskModel.kind)
                                         .where(TaskModel.id.in_(changed))):
        _discard_outputs(layout, kind, task_id)
    return changed


def force_retry(session: Session, layout: StoreLayout, task_id: str) -> list[str]:
    """Re-make a task whatever its state, with every task downstream of it.

    The task becomes ready, its dependents pending; published outputs of all of them are
    discarded; their retry budgets start again. Refused (UsageError) while any of them runs.
    Returns the ids reset, the task first.
    """
    ids = [task_id, *dependents_of(session, [task_id])]
    running = [t for t in ids if session.scalar(
        select(TaskModel.state).where(TaskModel.id == t)) == TaskState.RUNNING]
    if running:
        raise UsageError(f"task {running[0][:12]} is running; wait for it or cancel its sweep "
                         "before retry --force")
    now = time.time()
    for index, (kind, reset_id) in enumerate(kinds_of(session, ids)):
        session.execute(update(TaskModel).where(TaskModel.id == reset_id).values(
            state=TaskState.READY if index == 0 else TaskState.PENDING, failures=0,
            retry_after=0.0, summary=None, error=None, finished_at=None, updated_at=now))
        _discard_outputs(layout, kind, reset_id)
    session.execute(delete(ArtifactModel).where(ArtifactModel.task_id.in_(ids)))
    return ids



def cancel_tasks(session: Session, task_ids: list[str]) -> int:
    """Mark unfinished tasks cancelled; a running coordinator stops their work."""
    result = session.execute(
        update(TaskModel).where(TaskModel.id.in_(task_ids),
                                TaskModel.state.notin_(TaskState.DONE))
        .values(state=TaskState.CANCELLED, updated_at=time.time(), finished_at=time.time()))
    return int(getattr(result, "rowcount", 0) or 0)


#: a sweep tag: short, no spaces or markup (``cotrainctl tag``)
TAG_PATTERN = r"[A-Za-z0-9_.:-]{1,40}"
#: the longest note a sweep keeps
NOTE_MAX_CHARS = 10_000


def check_tag(tag: str, where: str = "<command line>") -> str:
    """A valid tag as given, or a UsageError naming it and what is allowed."""

    if not re.fullmatch(TAG_PATTERN, tag):
        raise UsageError(f"{where}: tag '{tag}' is not allowed; a tag is 1–40 characters of "
                         "letters, digits and _ . : -")
    return tag


def update_sweep_labels(session: Session, name: str, *, add: Iterable[str] = (),
                        remove: Iterable[str] = (), note: str | None = None) -> SweepModel:
    """Add and remove tags (each checked first) and set the note of the sweep ``name``.

    Tags keep the order they were added in; adding one the sweep has, or removing one it
    lacks, changes nothing. The note is stored as given (plain text; shown escaped).
    """
    adding = [check_tag(t, "<command line>: --add") for t in add]
    removing = [check_tag(t, "<command line>: --remove") for t in remove]
    if note is not None and len(note) > NOTE_MAX_CHARS:
        raise UsageError(f"<command line>: --note is {len(note)} characters; at most "
                         f"{NOTE_MAX_CHARS} are kept")
    sweep = find_sweep(session, name)
    tags = [t for t in list(sweep.tags or []) if t not in removing]
    tags.extend(t for t in dict.fromkeys(adding) if t not in tags)
    values: dict[str, Any] = {"tags": tags}
    if note is not None:
        values["note"] = note
    session.execute(update(SweepModel).where(SweepModel.id == sweep.id).values(**values))
    session.expire(sweep)
    return session.get(SweepModel, sweep.id)  # type: ignore[return-value]


# -- results recorded by hand, published checksums ------------------------------------------------
def record_real_trials(session: Session, *, real_id: str, kind: str, policy_id: str,
                       params: dict[str, Any], label: str, summary: dict[str, Any],
                       trials: list[dict[str, Any]]) -> bool:
    """Record operator-judged trials as a finished task that consumes the policy.

    The task row (succeeded, ``summary``) and its ``policy`` edge are written once; the trials
    are upserted by (checkpoint, trial), so recording the same file again changes nothing.
    Returns whether the task row was new.
    """
    now = time.time()
    new = session.get(TaskModel, real_id) is None
    if new:
        session.execute(insert(table(TaskModel)), [{
            "id": real_id, "kind": kind, "version": 1, "params": params, "label": label,
            "state": TaskState.SUCCEEDED, "attempts": 0, "retry_after": 0.0,
            "lease_expires": 0.0, "events_offset": 0, "summary": summary, "created_at": now,
            "updated_at": now, "finished_at": now}])
        session.execute(insert(table(EdgeModel)), [{"task_id": real_id, "role": "policy",
                                                     "input_id": policy_id}])
    upsert_trials(session, real_id, trials)
    return new


ARTIFACTS = table(ArtifactModel)
_FORGET_ARTIFACTS = delete(ARTIFACTS).where(ARTIFACTS.c.task_id == bindparam("b_id"))


def record_artifacts(session: Session, task_id: str, artifact_dir: Path) -> None:
    """Replace the task's checksum rows with those of its published ``MANIFEST.json``."""
    manifest = read_manifest(artifact_dir)
    if manifest is None:
        return
    connection = session.connection()  # Core on the session's transaction: the hot path
    connection.execute(_FORGET_ARTIFACTS, {"b_id": task_id})
    rows = [{"task_id": task_id, "path": path, "sha256": info["sha256"], "bytes": info["bytes"]}
            for path, info in manifest["files"].items()]
    for part in chunks(rows, 500):
        connection.execute(insert(ARTIFACTS), list(part))


def forget_artifacts(session: Session, task_id: str, paths: Sequence[str]) -> None:
    """Drop the checksum rows of files about to be removed (``store gc`` of checkpoints)."""
    for part in chunks(list(paths)):
        session.execute(delete(ArtifactModel).where(ArtifactModel.task_id == task_id,
                                                    ArtifactModel.path.in_(part)))


# -- the lifecycle: deleting and restoring sweeps -------------------------------------------------
def delete_sweep_rows(session: Session, sweep_id: int, task_ids: Sequence[str]) -> None:
    """Delete a sweep, its cells and links, and the given tasks with every row they own."""
    ids = list(task_ids)
    cells = select(CellModel.id).where(CellModel.sweep_id == sweep_id)
    session.execute(delete(CellTaskModel).where(CellTaskModel.cell_id.in_(cells)))
    session.execute(delete(CellModel).where(CellModel.sweep_id == sweep_id))
    session.execute(delete(SweepTaskModel).where(SweepTaskModel.sweep_id == sweep_id))
    for part in chunks(ids):
        for model in TASK_TABLES:
            session.execute(delete(model).where(model.task_id.in_(part)))  # type: ignore[attr-defined]
    for part in chunks(ids):
        session.execute(delete(TaskModel).where(TaskModel.id.in_(part)))
    session.execute(delete(SweepModel).where(SweepModel.id == sweep_id))


def delete_task_rows(session: Session, task_ids: Sequence[str]) -> None:
    """Delete tasks that no sweep plans, with every row they own (``store gc`` of superseded
    tasks: the caller checked that no kept task consumes them)."""
    ids = list(task_ids)
    for part in chunks(ids):
        for model in TASK_TABLES:
            session.execute(delete(model).where(model.task_id.in_(part)))  # type: ignore[attr-defined]
    for part in chunks(ids):
        session.execute(delete(TaskModel).where(TaskModel.id.in_(part),
                                                TaskModel.id.notin_(select(SweepTaskModel.task_id))))


def insert_archive_rows(session: Session, rows: dict[str, Any], new_ids: set[str]) -> None:
    """Insert an archived sweep and the rows of its tasks in ``new_ids`` (``sweep restore``).

    A task archived while running comes back interrupted, with no lease.
    """
    sweep = {k: v for k, v in rows["sweep"].items() if k != "id"}
    sweep_id = session.execute(insert(table(SweepModel)).values(**sweep)
                               .returning(table(SweepModel).c.id)).scalar_one()
    new_tasks = [{**t, "lease_owner": None, "lease_expires": 0.0,
                  "state": TaskState.INTERRUPTED if t["state"] == TaskState.RUNNING
                  else t["state"]} for t in rows["tasks"] if t["id"] in new_ids]
    if new_tasks:
        session.execute(insert(table(TaskModel)), new_tasks)
    for model in TASK_TABLES:
        wanted = [{k: v for k, v in r.items() if not (k == "id" and model in
                                                      (AttemptModel, MetricModel))}
                  for r in rows[model.__tablename__] if r["task_id"] in new_ids]  # type: ignore[attr-defined]
        if wanted:
            session.execute(insert(table(model)), wanted)
    if rows["sweep_tasks"]:
        session.execute(insert(table(SweepTaskModel)),
                        [{"sweep_id": sweep_id, "task_id": t} for t in rows["sweep_tasks"]])
    cell_ids: dict[int, int] = {}
    for cell in rows["cells"]:
        cell_ids[cell["id"]] = session.execute(
            insert(table(CellModel)).values(sweep_id=sweep_id, index=cell["index"],
                                            coords=cell["coords"])
            .returning(table(CellModel).c.id)).scalar_one()
    links = [{"cell_id": cell_ids[r["cell_id"]], "role": r["role"], "task_id": r["task_id"]}
             for r in rows["cell_tasks"]]
    if links:
        session.execute(insert(table(CellTaskModel)), links)


# -- the coordinator's fenced lease writes --------------------------------------------------------
# Core tables and prebuilt statements: the scheduler's hot path skips the ORM's bookkeeping
TASKS = table(TaskModel)
ATTEMPTS = table(AttemptModel)
#: the fence: the task row still names this coordinator and the claim generation it won
_HOLDS = and_(TASKS.c.id == bindparam("b_id"), TASKS.c.lease_owner == bindparam("b_owner"),
              TASKS.c.lease_epoch == bindparam("b_epoch"))
_END_TASK = (update(TASKS).where(_HOLDS)
             .values(state=bindparam("b_state"), lease_owner=None, lease_expires=0.0,
                     updated_at=bindparam("b_now"), summary=bindparam("b_summary", type_=JSON),
                     finished_at=bindparam("b_finished"), error=bindparam("b_error"),
                     retry_after=bindparam("b_retry"),
                     failures=TASKS.c.failures + bindparam("b_failed")))
_CLAIM_VALUES = {"state": TaskState.RUNNING, "lease_owner": bindparam("b_owner"),
                 "lease_expires": bindparam("b_expires"), "updated_at": bindparam("b_now"),
                 "attempts": TASKS.c.attempts + 1, "lease_epoch": TASKS.c.lease_epoch + 1}
_RUNNABLE = and_(TASKS.c.state.in_(TaskState.RUNNABLE), TASKS.c.retry_after <= bindparam("b_now"))
_SAME_EPOCH = TASKS.c.lease_epoch == bindparam("b_epoch")
_CLAIM = (update(TASKS).where(TASKS.c.id == bindparam("b_id"), _SAME_EPOCH, _RUNNABLE)
          .values(_CLAIM_VALUES))
_CLAIM_STALE = (update(TASKS).where(TASKS.c.id == bindparam("b_id"), _SAME_EPOCH, or_(
    _RUNNABLE, and_(TASKS.c.state == TaskState.RUNNING,
                    or_(TASKS.c.lease_expires < bindparam("b_now"),
                        TASKS.c.lease_owner == bindparam("b_old_owner")))))
                .values(_CLAIM_VALUES))
_NEW_ATTEMPT = insert(ATTEMPTS).values(
    task_id=bindparam("b_id"), number=bindparam("b_number"), epoch=bindparam("b_epoch"),
    coordinator=bindparam("b_owner"), host=bindparam("b_host"), runner=bindparam("b_runner"),
    state=TaskState.RUNNING, started_at=bindparam("b_now"), log_path=bindparam("b_log"))
_ATTEMPT_STARTED = (update(ATTEMPTS).where(ATTEMPTS.c.id == bindparam("b_attempt"))
                    .values(pid=bindparam("b_pid"), external_id=bindparam("b_external"),
                            runner_data=bindparam("b_data", type_=JSON)))
#: an attempt is addressed by its own id, and only while this coordinator still follows it
_END_ATTEMPT = (update(ATTEMPTS)
                .where(ATTEMPTS.c.id == bindparam("b_attempt"),
                       ATTEMPTS.c.coordinator == bindparam("b_owner"),
                       ATTEMPTS.c.ended_at.is_(None))
                .values(state=bindparam("b_state"), ended_at=bindparam("b_now"),
                        exit_code=bindparam("b_exit"), log_tail=bindparam("b_tail"),
                        external_state=bindparam("b_external"),
                        heartbeat_at=bindparam("b_heartbeat")))
#: a progress write: only while the lease (owner, epoch) still holds
_PROGRESS = (update(ATTEMPTS)
             .where(ATTEMPTS.c.id == bindparam("b_attempt"), ATTEMPTS.c.ended_at.is_(None),
                    exists().where(_HOLDS))
             .values(progress=bindparam("b_progress", type_=JSON),
                     heartbeat_at=bindparam("b_heartbeat"),
                     external_state=bindparam("b_external")))


class TaskLeases:
    """The writes one coordinator (``owner``) makes to the tasks it claims: all fenced.

    A claim is a compare-and-swap on the epoch last read; every later write of the task row
    is conditional on (owner, epoch), and attempt rows are addressed by id and by their
    coordinator. Methods that can lose the lease return whether their write matched; a False
    means the lease is gone and the task row must not be written again.

    The statements are prebuilt Core statements run on the session's connection (same
    transaction, none of the ORM's per-call bookkeeping): the scheduler's hot path.
    """

    def __init__(self, owner: str, runner: str) -> None:
        self.owner = owner
        self.runner = runner
        self.host = socket.gethostname()

    # claiming
    def claim(self, session: Session, task_id: str, epoch: int, now: float, expires: float, *,
              stale: bool, dead_owner: str | None = None) -> bool:
        """Win the lease of a runnable task (``stale``: or of a running one whose lease expired
        in the store, or whose owner ``dead_owner`` is dead). Bumps epoch and attempts."""
        result = session.connection().execute(_CLAIM_STALE if stale else _CLAIM, {
            "b_id": task_id, "b_now": now, "b_owner": self.owner, "b_expires": expires,
            "b_old_owner": dead_owner, "b_epoch": epoch})
        return _rowcount(result) == 1

    def open_attempt(self, session: Session, task_id: str, number: int, epoch: int,
                     log_path: str) -> int:
        """The new attempt's row (in the claim's transaction); returns its id."""
        result = session.connection().execute(_NEW_ATTEMPT, {
            "b_id": task_id, "b_number": number, "b_epoch": epoch, "b_owner": self.owner,
            "b_host": self.host, "b_runner": self.runner, "b_now": time.time(),
            "b_log": log_path})
        key = result.inserted_primary_key
        assert key is not None  # an INSERT always has one
        return int(key[0])

    def keep_attempt_number(self, session: Session, task_id: str, attempts: int) -> None:
        """A re-attached claim follows the same attempt: undo the claim's attempt count."""
        session.connection().execute(update(TASKS).where(TASKS.c.id == task_id).values(attempts=attempts))

    def adopt_attempt(self, session: Session, attempt_id: int, epoch: int) -> None:
        """Follow the previous owner's attempt: its row names us and the new epoch."""
        session.connection().execute(update(ATTEMPTS).where(ATTEMPTS.c.id == attempt_id)
                        .values(coordinator=self.owner, epoch=epoch))

    def close_previous_attempt(self, session: Session, attempt_id: int, log_tail: str) -> None:
        """The previous owner's attempt cannot be followed: it ends interrupted."""
        session.connection().execute(update(ATTEMPTS).where(ATTEMPTS.c.id == attempt_id)
                        .values(state=TaskState.INTERRUPTED, ended_at=time.time(),
                                log_tail=log_tail))

    def attempts_started(self, session: Session, rows: list[dict[str, Any]]) -> None:
        """What the runner answered for submitted attempts: ``{attempt, pid, external, data}``."""
        if rows:
            session.connection().execute(_ATTEMPT_STARTED, [
                {"b_attempt": r["attempt"], "b_pid": r.get("pid"),
                 "b_external": r.get("external"), "b_data": r.get("data")} for r in rows])

    # following
    def renew(self, session: Session, held: Sequence[tuple[str, int]], expires: float,
              ) -> int:
        """Extend the leases of ``held`` ((task id, epoch) pairs); how many still matched."""
        renewed = 0
        for part in chunks(list(held), 400):
            renewed += _rowcount(session.connection().execute(update(TASKS).where(
                TASKS.c.lease_owner == self.owner,
                tuple_(TASKS.c.id, TASKS.c.lease_epoch).in_(list(part)))
                .values(lease_expires=expires)))
        return renewed

    def progress(self, session: Session, task_id: str, epoch: int, attempt_id: int,
                 progress: dict[str, Any] | None, heartbeat: float | None,
                 external_state: str | None) -> bool:
        """Record a running attempt's progress; False: the lease was lost."""
        return _rowcount(session.connection().execute(_PROGRESS, {
            "b_attempt": attempt_id, "b_id": task_id, "b_owner": self.owner, "b_epoch": epoch,
            "b_progress": progress, "b_heartbeat": heartbeat,
            "b_external": external_state})) == 1

    # ending
    def end(self, session: Session, task_id: str, epoch: int, state: str, now: float, *,
            summary: dict[str, Any] | None = None, finished_at: float | None = None,
            error: str | None = None, retry_after: float = 0.0, failed: bool = False) -> bool:
        """Move the task to ``state`` and let go of its lease; False: the lease was lost.

        ``failed`` counts the attempt against the retry budget (``tasks.failures``).
        """
        return _rowcount(session.connection().execute(_END_TASK, {
            "b_id": task_id, "b_owner": self.owner, "b_epoch": epoch, "b_state": state,
            "b_now": now, "b_summary": summary, "b_finished": finished_at, "b_error": error,
            "b_retry": retry_after, "b_failed": int(failed)})) == 1

    def end_attempt(self, session: Session, attempt_id: int, state: str, now: float, *,
                    exit_code: int | None = None, log_tail: str | None = None,
                    external_state: str | None = None, heartbeat: float | None = None,
                    ) -> bool:
        """Close our attempt row; False when it was closed already or is not ours any more."""
        return _rowcount(session.connection().execute(_END_ATTEMPT, {
            "b_attempt": attempt_id, "b_owner": self.owner, "b_state": state, "b_now": now,
            "b_exit": exit_code, "b_tail": log_tail, "b_external": external_state,
            "b_heartbeat": heartbeat})) == 1

    def reject(self, session: Session, task_id: str, epoch: int, attempt_id: int, why: str,
               now: float) -> None:
        """The runner refused the claimed task outright: the task and its attempt fail."""
        message = f"the runner refused the task: {why}"
        session.connection().execute(update(TASKS).where(_HOLDS).values(
            state=TaskState.FAILED, lease_owner=None, lease_expires=0.0, error=message,
            finished_at=now, updated_at=now),
            {"b_id": task_id, "b_owner": self.owner, "b_epoch": epoch})
        session.connection().execute(update(ATTEMPTS).where(ATTEMPTS.c.id == attempt_id)
                        .values(state=TaskState.FAILED, ended_at=now, log_tail=message))

    def release(self, session: Session, task_id: str, epoch: int, attempt_id: int,
                attempts: int, retry_after: float) -> None:
        """Give a claimed task back unstarted (the scheduler was briefly unavailable): its
        attempt row goes, its attempt count is restored, nothing counts as failed."""
        session.connection().execute(delete(ATTEMPTS).where(ATTEMPTS.c.id == attempt_id))
        session.connection().execute(update(TASKS).where(_HOLDS).values(
            state=TaskState.READY, attempts=attempts, lease_owner=None, lease_expires=0.0,
            retry_after=retry_after),
            {"b_id": task_id, "b_owner": self.owner, "b_epoch": epoch})
