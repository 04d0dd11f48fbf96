"""The coordinator: the only writer of task state. Hands ready tasks to a runner, follows them.

One loop: poll the runner, record what finished (retry with backoff, or fail with the log
tail), read each running task's ``events.jsonl`` into the store, renew leases, claim and submit
ready tasks that fit the free capacity. Claims are conditional UPDATEs, so two coordinators on
one store never run the same task at once; a task whose lease expired (its coordinator was
killed) is reclaimed — re-attached if the runner can still follow it, else resubmitted, and it
resumes from the checkpoints in its workdir.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import time
import uuid
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from sqlalchemy import JSON, and_, bindparam, insert, or_, select, update

from cotrainctl.errors import RunnerError, RunnerUnavailable
from cotrainctl.runners.base import FINISHED, Handle, Phase, Runner, WorkItem, WorkState
from cotrainctl.runners.execute import read_finished
from cotrainctl.runners.profile import resources_for
from cotrainctl.store.db import Store
from cotrainctl.store.events import ingest_events
from cotrainctl.store.models import ArtifactModel, AttemptModel, TaskModel, TaskState, table
from cotrainctl.store.repo import chunks, dependencies
from cotrainctl.tasks.base import PROGRESS_FILE, Resources
from cotrainctl.tasks.registry import get_kind

LOG_TAIL_LINES = 30

# Core tables and prebuilt statements: the scheduler's hot path skips the ORM's bookkeeping
TASKS = table(TaskModel)
ATTEMPTS = table(AttemptModel)
_END_TASK = (update(TASKS)
             .where(TASKS.c.id == bindparam("b_id"), TASKS.c.lease_owner == bindparam("b_owner"))
             .values(state=bindparam("b_state"), lease_owner=None, lease_expires=0.0,
                     updated_at=bindparam("b_now"), summary=bindparam("b_summary", type_=JSON),
                     finished_at=bindparam("b_finished"), error=bindparam("b_error"),
                     retry_after=bindparam("b_retry")))
_CLAIM_VALUES = {"state": TaskState.RUNNING, "lease_owner": bindparam("b_owner"),
                 "lease_expires": bindparam("b_expires"), "updated_at": bindparam("b_now"),
                 "attempts": TASKS.c.attempts + 1}
_RUNNABLE = and_(TASKS.c.state.in_(TaskState.RUNNABLE), TASKS.c.retry_after <= bindparam("b_now"))
_CLAIM = update(TASKS).where(TASKS.c.id == bindparam("b_id"), _RUNNABLE).values(_CLAIM_VALUES)
_CLAIM_STALE = (update(TASKS).where(TASKS.c.id == bindparam("b_id"), or_(_RUNNABLE, and_(
    TASKS.c.state == TaskState.RUNNING, or_(TASKS.c.lease_expires < bindparam("b_now"),
                                            TASKS.c.lease_owner == bindparam("b_old_owner")))))
                .values(_CLAIM_VALUES))
_END_ATTEMPT = (update(ATTEMPTS)
                .where(ATTEMPTS.c.task_id == bindparam("b_id"), ATTEMPTS.c.ended_at.is_(None))
                .values(state=bindparam("b_state"), ended_at=bindparam("b_now"),
                        exit_code=bindparam("b_exit"), log_tail=bindparam("b_tail"),
                        external_state=bindparam("b_external"),
                        heartbeat_at=bindparam("b_heartbeat")))


@dataclass
class _Task:
    id: str
    kind: str
    label: str
    params: dict[str, Any]
    state: str
    attempts: int
    retry_after: float
    lease_owner: str | None
    lease_expires: float
    deps: dict[str, str] = field(default_factory=dict)


@dataclass
class _Active:
    handle: Handle
    resources: Resources
    started: float
    log_path: str
    external_state: str = ""  # the scheduler's word for it (PENDING, RUNNING, …)


@dataclass
class RunOutcome:
    counts: dict[str, int]
    interrupted: bool = False

    @property
    def exit_code(self) -> int:
        if self.interrupted:
            return 130
        return 1 if self.counts.get(TaskState.FAILED, 0) else 0


def coordinator_id() -> str:
    return f"{socket.gethostname()}:{os.getpid()}:{uuid.uuid4().hex[:8]}"


def owner_alive(owner: str | None) -> bool:
    """False when ``owner`` is a coordinator process on this host that no longer exists."""
    if not owner:
        return False
    host, _, rest = owner.partition(":")
    pid_text = rest.partition(":")[0]
    if host != socket.gethostname() or not pid_text.isdigit():
        return True  # another machine's coordinator: trust its lease
    try:
        os.kill(int(pid_text), 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def log_tail(path: str, lines: int = LOG_TAIL_LINES) -> str:
    try:
        with open(path, "rb") as fh:
            fh.seek(0, os.SEEK_END)
            size = fh.tell()
            fh.seek(max(0, size - 16384))
            text = fh.read().decode(errors="replace")
    except OSError:
        return ""
    return "\n".join(text.splitlines()[-lines:])


class Coordinator:
    """Runs the tasks of one or more sweeps to completion on a runner."""

    def __init__(self, store: Store, runner: Runner, task_ids: list[str], *,
                 retries: int = 2, backoff_s: float = 5.0, lease_s: float = 60.0,
                 overrides: dict[str, dict[str, Any]] | None = None,
                 on_change: Callable[[Coordinator], None] | None = None,
                 poll_s: float = 0.02) -> None:
        self.store = store
        self.runner = runner
        self.retries = retries
        self.backoff_s = backoff_s
        self.lease_s = lease_s
        self.overrides = overrides or {}
        self.on_change = on_change
        self.poll_s = poll_s
        self.owner = coordinator_id()
        self.tasks: dict[str, _Task] = {}
        self.order: list[str] = list(dict.fromkeys(task_ids))
        self.active: dict[str, _Active] = {}
        self.events: list[str] = []  # human-readable log of transitions, newest last
        self._last_renew = 0.0
        self._last_refresh = 0.0
        self._last_ingest = 0.0
        self._capacity = runner.capacity()
        self._todo: list[str] = []

    # -- loading ---------------------------------------------------------------------------------
    def _load(self) -> None:
        with self.store.session(readonly=True) as session:
            deps = dependencies(session, self.order)
            for part in chunks(self.order):
                for row in session.execute(select(
                        TaskModel.id, TaskModel.kind, TaskModel.label, TaskModel.params,
                        TaskModel.state, TaskModel.attempts, TaskModel.retry_after,
                        TaskModel.lease_owner, TaskModel.lease_expires)
                        .where(TaskModel.id.in_(part))):
                    self.tasks[row.id] = _Task(row.id, row.kind, row.label, row.params, row.state,
                                               row.attempts, row.retry_after, row.lease_owner,
                                               row.lease_expires, deps.get(row.id, {}))
        missing = [d for t in self.tasks.values() for d in t.deps.values() if d not in self.tasks]
        if missing:  # inputs recorded by another sweep: follow their state too
            self.order = list(dict.fromkeys(missing)) + self.order
            self._load()

    def _schedule_order(self) -> list[str]:
        """Plan order, with the tasks that head the longest chains of dependents first.

        The critical-path rule of list scheduling: on a fixed pool it starts every cell's
        training before the evaluations that can wait, so the last long chain does not run
        alone while the rest of the pool idles. Ties keep plan order.
        """
        dependents: dict[str, list[str]] = {}
        for task in self.tasks.values():
            for dep in task.deps.values():
                dependents.setdefault(dep, []).append(task.id)
        height: dict[str, int] = {}
        for root in self.order:  # iterative post-order: plans can be deep and wide
            stack = [(root, False)]
            while stack:
                node, expanded = stack.pop()
                if node in height:
                    continue
                below = dependents.get(node, ())
                if expanded:
                    height[node] = 1 + max((height[c] for c in below), default=-1)
                else:
                    stack.append((node, True))
                    stack.extend((c, False) for c in below if c not in height)
        index = {task_id: i for i, task_id in enumerate(self.order)}
        return sorted(self.order, key=lambda t: (-height[t], index[t]))

    def _refresh(self) -> None:
        """Re-read states of unfinished tasks we do not run (other coordinators, cancel)."""
        ids = [t.id for t in self.tasks.values()
               if t.state not in (TaskState.SUCCEEDED, TaskState.FAILED)]
        if not ids:
            return
        with self.store.session(readonly=True) as session:
            for part in chunks(ids):
                for row in session.execute(select(
                        TaskModel.id, TaskModel.state, TaskModel.attempts, TaskModel.retry_after,
                        TaskModel.lease_owner, TaskModel.lease_expires)
                        .where(TaskModel.id.in_(part))):
                    task = self.tasks[row.id]
                    task.state, task.attempts, task.retry_after = row.state, row.attempts, row.retry_after
                    task.lease_owner, task.lease_expires = row.lease_owner, row.lease_expires
        cancelled = [t for t in self.active if self.tasks[t].state == TaskState.CANCELLED]
        if cancelled:
            with self.store.session() as session:
                for task_id in cancelled:
                    self.runner.cancel(self.active[task_id].handle)
                    self._end_attempt(session, task_id, WorkState(Phase.CANCELLED,
                                                                  message="cancelled"),
                                      TaskState.CANCELLED)

    # -- main loop -------------------------------------------------------------------------------
    def run(self) -> RunOutcome:
        self._load()
        self._todo = self._schedule_order()
        previous = signal.getsignal(signal.SIGTERM)
        signal.signal(signal.SIGTERM, _raise_interrupt)
        try:
            while True:
                changed = self._step()
                if self.on_change is not None:
                    self.on_change(self)
                if not self.active and not self._waiting():
                    break
                if not changed:
                    time.sleep(self.poll_s)
            return RunOutcome(self.counts())
        except KeyboardInterrupt:
            self._interrupt()
            return RunOutcome(self.counts(), interrupted=True)
        finally:
            signal.signal(signal.SIGTERM, previous)

    def _step(self) -> bool:
        now = time.time()
        finished = self._poll()
        picks = self._pick(now)
        claimed: list[tuple[_Task, Resources, Handle | None]] = []
        if finished or picks:
            with self.store.session() as session:
                for task_id, state in finished:
                    self._finish(session, task_id, state)
                if picks:
                    claimed = self._claim(session, picks, now)
        if claimed:
            self._submit(claimed, now)
        if now - self._last_ingest > 0.5:
            self._ingest_running()
            self._last_ingest = now
        if now - self._last_renew > self.lease_s / 3:
            self._renew(now)
        if now - self._last_refresh > 1.0:
            self._refresh()
            self._last_refresh = now
        return bool(finished or claimed)

    def counts(self) -> dict[str, int]:
        result: dict[str, int] = {}
        for task in self.tasks.values():
            result[task.state] = result.get(task.state, 0) + 1
        return result

    def blocked(self) -> set[str]:
        """Tasks that can never run because an input failed or was cancelled."""
        blocked: set[str] = set()
        for task_id in self.order:
            task = self.tasks[task_id]
            for dep in task.deps.values():
                if dep in blocked or self.tasks[dep].state in (TaskState.FAILED,
                                                               TaskState.CANCELLED):
                    blocked.add(task_id)
                    break
        return blocked

    def _waiting(self) -> bool:
        blocked = self.blocked()
        return any(t.state not in TaskState.DONE and t.id not in blocked
                   for t in self.tasks.values())

    # -- launching -------------------------------------------------------------------------------
    def _free(self) -> Resources:
        used_cpus = sum(a.resources.cpus for a in self.active.values())
        used_gpus = sum(a.resources.gpus for a in self.active.values())
        return Resources(cpus=self._capacity.cpus - used_cpus, gpus=self._capacity.gpus - used_gpus)

    def _claimable(self, task: _Task, now: float) -> bool:
        if task.id in self.active:
            return False
        if task.state == TaskState.RUNNING:
            return task.lease_expires < now or not owner_alive(task.lease_owner)
        if task.state not in TaskState.RUNNABLE or task.retry_after > now:
            return False
        return all(self.tasks[d].state == TaskState.SUCCEEDED for d in task.deps.values())

    def _pick(self, now: float) -> list[tuple[_Task, Resources]]:
        """Claimable tasks, in plan order, that fit the free capacity."""
        free = self._free()
        picks: list[tuple[_Task, Resources]] = []
        if free.cpus <= 0 and free.gpus <= 0:
            return picks
        self._todo = [t for t in self._todo if self.tasks[t].state not in TaskState.DONE]
        for task_id in self._todo:
            task = self.tasks[task_id]
            if not self._claimable(task, now):
                continue
            wanted = self._resources(task)
            if wanted.cpus <= free.cpus and wanted.gpus <= free.gpus:
                picks.append((task, wanted))
                free = Resources(cpus=free.cpus - wanted.cpus, gpus=free.gpus - wanted.gpus)
                if free.cpus <= 0 and free.gpus <= 0:
                    break
        return picks

    def _resources(self, task: _Task) -> Resources:
        kind = get_kind(task.kind)
        wanted = resources_for(task.kind, kind.resources(kind.Params.model_validate(task.params)),
                               self.overrides)
        cap = self._capacity
        # a request bigger than the machine runs alone rather than never
        return Resources(cpus=min(wanted.cpus, cap.cpus), gpus=min(wanted.gpus, cap.gpus),
                         memory_gb=wanted.memory_gb, time_min=wanted.time_min)

    def _claim(self, session: Any, picks: list[tuple[_Task, Resources]], now: float,
               ) -> list[tuple[_Task, Resources, Handle | None]]:
        claimed: list[tuple[_Task, Resources, Handle | None]] = []
        expires = now + self.lease_s
        for task, resources in picks:
            statement = _CLAIM_STALE if task.state == TaskState.RUNNING else _CLAIM
            result = session.execute(statement, {
                "b_id": task.id, "b_now": now, "b_owner": self.owner, "b_expires": expires,
                "b_old_owner": task.lease_owner})
            if result.rowcount != 1:
                continue
            reattached = self._reattach(session, task) if task.state == TaskState.RUNNING else None
            if reattached is None:
                task.attempts += 1
            else:  # following the same attempt: it is not a new one
                session.execute(update(TASKS).where(TASKS.c.id == task.id)
                                .values(attempts=task.attempts))
            task.state, task.lease_owner, task.lease_expires = (TaskState.RUNNING,
                                                                self.owner, expires)
            claimed.append((task, resources, reattached))
        return claimed

    def _reattach(self, session: Any, task: _Task) -> Handle | None:
        """Follow the previous coordinator's attempt if the runner still can; else close it."""
        attempt = session.scalar(select(AttemptModel).where(AttemptModel.task_id == task.id)
                                 .order_by(AttemptModel.number.desc()).limit(1))
        if attempt is None or attempt.ended_at is not None:
            return None
        handle = Handle(task.id, attempt.number, attempt.external_id or "",
                        dict(attempt.runner_data or {}))
        if attempt.runner == self.runner.name and attempt.external_id and \
                self.runner.reattach(handle):
            attempt.coordinator = self.owner
            self._note(f"re-attached {task.kind} {task.id[:12]} ({attempt.external_id})")
            return handle
        attempt.state, attempt.ended_at = TaskState.INTERRUPTED, time.time()
        attempt.log_tail = log_tail(attempt.log_path)
        return None

    def _submit(self, claimed: list[tuple[_Task, Resources, Handle | None]], now: float) -> None:
        fresh = [(t, r) for t, r, h in claimed if h is None]
        for task, resources, handle in claimed:
            if handle is not None:
                self.active[task.id] = _Active(handle, resources, now,
                                               str(self.store.layout.log_path(task.id,
                                                                               handle.attempt)))
        if not fresh:
            return
        items = [self._work_item(t, r) for t, r in fresh]
        try:
            handles = self.runner.submit(items)
        except RunnerUnavailable as exc:
            self._release([t for t, _ in fresh], str(exc))
            return
        except RunnerError as exc:  # a request the runner can never satisfy
            self._reject([t for t, _ in fresh], str(exc))
            return
        rows = []
        for (task, resources), item, handle in zip(fresh, items, handles, strict=True):
            rows.append({"task_id": task.id, "number": item.attempt, "coordinator": self.owner,
                         "host": socket.gethostname(), "pid": handle.data.get("pid"),
                         "runner": self.runner.name, "external_id": handle.external_id or None,
                         "runner_data": handle.data or None, "state": TaskState.RUNNING,
                         "started_at": now, "log_path": item.log_path})
            self.active[task.id] = _Active(handle, resources, now, item.log_path)
            self._note(f"started {task.kind} {task.id[:12]} {task.label}")
        with self.store.session() as session:
            session.execute(insert(ATTEMPTS), rows)

    def _reject(self, tasks: list[_Task], why: str) -> None:
        """Fail claimed tasks the runner refused outright (unknown partition, too big)."""
        now = time.time()
        with self.store.session() as session:
            for task in tasks:
                task.state = TaskState.FAILED
                session.execute(update(TASKS).where(TASKS.c.id == task.id).values(
                    state=TaskState.FAILED, lease_owner=None, lease_expires=0.0,
                    error=f"the runner refused the task: {why}", finished_at=now,
                    updated_at=now))
                self._note(f"FAILED {task.kind} {task.id[:12]} {task.label} (runner: {why})")

    def _release(self, tasks: list[_Task], why: str) -> None:
        """Give claimed tasks back (scheduler briefly unavailable): nothing is marked failed."""
        with self.store.session() as session:
            for task in tasks:
                task.attempts -= 1
                task.state = TaskState.READY
                session.execute(update(TaskModel).where(TaskModel.id == task.id).values(
                    state=TaskState.READY, attempts=task.attempts, lease_owner=None,
                    lease_expires=0.0, retry_after=time.time() + self.backoff_s))
        self._note(f"runner unavailable, will retry: {why}")

    def _work_item(self, task: _Task, resources: Resources) -> WorkItem:
        layout = self.store.layout
        inputs = {}
        for role, dep in task.deps.items():
            dep_task = self.tasks[dep]
            inputs[role] = {"task_id": dep, "kind": dep_task.kind, "params": dep_task.params,
                            "path": str(layout.artifact_dir(dep_task.kind, dep).resolve())}
        return WorkItem(task_id=task.id, kind=task.kind, params=task.params, inputs=inputs,
                        workdir=str(layout.workdir(task.id).resolve()),
                        artifact_dir=str(layout.artifact_dir(task.kind, task.id).resolve()),
                        log_path=str(layout.log_path(task.id, task.attempts).resolve()),
                        resources=resources, attempt=task.attempts)

    # -- following -------------------------------------------------------------------------------
    def _poll(self) -> list[tuple[str, WorkState]]:
        if not self.active:
            return []
        ids = list(self.active)
        try:
            states = self.runner.poll([self.active[t].handle for t in ids])
        except RunnerUnavailable as exc:
            self._note(f"runner unavailable, still following {len(ids)} tasks: {exc}")
            return []
        for task_id, state in zip(ids, states, strict=True):
            if state.external_state:
                self.active[task_id].external_state = state.external_state
        return [(t, s) for t, s in zip(ids, states, strict=True) if s.phase in FINISHED]

    def _finish(self, session: Any, task_id: str, state: WorkState) -> None:
        task = self.tasks[task_id]
        if state.phase == Phase.SUCCEEDED:
            self._end_attempt(session, task_id, state, TaskState.SUCCEEDED)
            return
        if state.phase == Phase.CANCELLED and task.state == TaskState.CANCELLED:
            self._end_attempt(session, task_id, state, TaskState.CANCELLED)
            return
        # `cotrainctl cancel` may have cancelled it while we were not looking: keep that
        if session.scalar(select(TASKS.c.state).where(TASKS.c.id == task_id)) == \
                TaskState.CANCELLED:
            task.state = TaskState.CANCELLED
            self._end_attempt(session, task_id, state, TaskState.CANCELLED)
            return
        # a task may have published its outputs and died before answering: it is done
        published = read_finished(self.store.layout.artifact_dir(task.kind, task_id))
        if published is not None:
            self._end_attempt(session, task_id, WorkState(Phase.SUCCEEDED, 0, summary=published),
                              TaskState.SUCCEEDED)
            return
        final = task.attempts > self.retries
        self._end_attempt(session, task_id, state, TaskState.FAILED if final else TaskState.READY)

    def _end_attempt(self, session: Any, task_id: str, state: WorkState, new_state: str,
                     ) -> None:
        active = self.active.pop(task_id, None)
        task = self.tasks[task_id]
        now = time.time()
        tail = log_tail(active.log_path) if active and new_state != TaskState.SUCCEEDED else None
        artifact_dir = self.store.layout.artifact_dir(task.kind, task_id)
        ingest_events(session, task_id, self.store.layout.workdir(task_id))
        values: dict[str, Any] = {"b_id": task_id, "b_owner": self.owner, "b_state": new_state,
                                  "b_now": now, "b_summary": None, "b_finished": None,
                                  "b_error": None, "b_retry": 0.0}
        if new_state == TaskState.SUCCEEDED:
            values.update(b_summary=state.summary or read_finished(artifact_dir) or {},
                          b_finished=now)
            _record_artifacts(session, task_id, artifact_dir)
        elif new_state == TaskState.READY:
            task.retry_after = now + self.backoff_s * 2 ** max(0, task.attempts - 1)
            values["b_retry"] = task.retry_after
        elif new_state == TaskState.FAILED:
            values.update(b_error=(state.message + "\n" + (tail or "")).strip(), b_finished=now)
        session.execute(_END_TASK, values)
        session.execute(_END_ATTEMPT, {
            "b_id": task_id, "b_state": {TaskState.READY: TaskState.FAILED}.get(new_state,
                                                                               new_state),
            "b_now": now, "b_exit": state.exit_code, "b_tail": tail,
            "b_external": state.external_state or None,
            "b_heartbeat": _heartbeat(self.store.layout.workdir(task_id))})
        task.state, task.lease_owner = new_state, None
        verb = {TaskState.SUCCEEDED: "succeeded", TaskState.READY: "will retry",
                TaskState.FAILED: "FAILED", TaskState.CANCELLED: "cancelled",
                TaskState.INTERRUPTED: "interrupted"}[new_state]
        detail = f" ({state.message.splitlines()[-1]})" if state.message and new_state != \
            TaskState.SUCCEEDED else ""
        self._note(f"{verb} {task.kind} {task_id[:12]} {task.label}{detail}")

    def _ingest_running(self) -> None:
        if not self.active:
            return
        with self.store.session() as session:
            for task_id in self.active:
                workdir = self.store.layout.workdir(task_id)
                ingest_events(session, task_id, workdir)
                progress = read_progress(workdir)
                values: dict[str, Any] = {}
                if progress is not None:
                    values.update(progress=progress, heartbeat_at=progress.get("time"))
                if self.active[task_id].external_state:
                    values["external_state"] = self.active[task_id].external_state
                if values:
                    session.execute(update(ATTEMPTS).where(
                        ATTEMPTS.c.task_id == task_id, ATTEMPTS.c.ended_at.is_(None))
                        .values(**values))

    def _renew(self, now: float) -> None:
        self._last_renew = now
        if not self.active:
            return
        with self.store.session() as session:
            session.execute(update(TaskModel).where(
                TaskModel.lease_owner == self.owner, TaskModel.state == TaskState.RUNNING)
                .values(lease_expires=now + self.lease_s))

    def _interrupt(self) -> None:
        """Ctrl-C: stop running work, mark it interrupted; its checkpoints stay for resume."""
        for task_id, active in list(self.active.items()):
            try:
                self.runner.cancel(active.handle)
            except Exception as exc:  # keep interrupting the others
                self._note(f"could not cancel {task_id[:12]}: {exc}")
        with self.store.session() as session:
            for task_id in list(self.active):
                self._end_attempt(session, task_id, WorkState(Phase.CANCELLED,
                                                              message="interrupted"),
                                  TaskState.INTERRUPTED)

    def _note(self, message: str) -> None:
        self.events.append(message)

    def running_progress(self) -> dict[str, dict[str, Any]]:
        """task id → last progress payload of each running task."""
        result = {}
        for task_id in self.active:
            progress = read_progress(self.store.layout.workdir(task_id))
            if progress is not None:
                result[task_id] = progress
        return result


def read_progress(workdir: Path) -> dict[str, Any] | None:
    try:
        return json.loads((workdir / PROGRESS_FILE).read_text())
    except (OSError, ValueError):
        return None


def _heartbeat(workdir: Path) -> float | None:
    try:
        return (workdir / PROGRESS_FILE).stat().st_mtime
    except OSError:
        return None


def _record_artifacts(session: Any, task_id: str, artifact_dir: Path) -> None:
    manifest_path = artifact_dir / "MANIFEST.json"
    try:
        manifest = json.loads(manifest_path.read_text())
    except (OSError, ValueError):
        return
    session.execute(table(ArtifactModel).delete().where(ArtifactModel.task_id == task_id))
    rows = [{"task_id": task_id, "path": path, "sha256": info["sha256"], "bytes": info["bytes"]}
            for path, info in manifest.get("files", {}).items()]
    for part in chunks(rows, 500):
        session.execute(table(ArtifactModel).insert(), list(part))


def _raise_interrupt(signum: int, frame: Any) -> None:
    raise KeyboardInterrupt
