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

from sqlalchemy import and_, or_, select, update

from cotrainctl.errors import RunnerUnavailable
from cotrainctl.runners.base import FINISHED, Handle, Phase, Runner, WorkItem, WorkState
from cotrainctl.runners.execute import read_finished
from cotrainctl.runners.profile import resources_for
from cotrainctl.store.db import Store
from cotrainctl.store.events import ingest_events
from cotrainctl.store.models import AttemptModel, ArtifactModel, TaskModel, TaskState
from cotrainctl.store.repo import chunks, dependencies
from cotrainctl.tasks.base import PROGRESS_FILE, Resources
from cotrainctl.tasks.registry import get_kind

LOG_TAIL_LINES = 30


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
        for task_id in list(self.active):
            if self.tasks[task_id].state == TaskState.CANCELLED:
                self.runner.cancel(self.active[task_id].handle)
                self._end_attempt(task_id, WorkState(Phase.CANCELLED, message="cancelled"),
                                  TaskState.CANCELLED)

    # -- main loop -------------------------------------------------------------------------------
    def run(self) -> RunOutcome:
        self._load()
        previous = signal.getsignal(signal.SIGTERM)
        signal.signal(signal.SIGTERM, _raise_interrupt)
        try:
            while True:
                changed = self._step()
                if self.on_change is not None and changed:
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
        changed = self._poll()
        if now - self._last_ingest > 0.5:
            self._ingest_running()
            self._last_ingest = now
        if now - self._last_renew > self.lease_s / 3:
            self._renew(now)
        if now - self._last_refresh > 1.0:
            self._refresh()
            self._last_refresh = now
        changed = self._launch(now) or changed
        return changed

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

    def _launch(self, now: float) -> bool:
        free = self._free()
        if free.cpus <= 0 and free.gpus <= 0:
            return False
        picks: list[tuple[_Task, Resources]] = []
        for task_id in self.order:
            task = self.tasks[task_id]
            if not self._claimable(task, now):
                continue
            wanted = self._resources(task)
            if wanted.cpus <= free.cpus and wanted.gpus <= free.gpus:
                picks.append((task, wanted))
                free = Resources(cpus=free.cpus - wanted.cpus, gpus=free.gpus - wanted.gpus)
                if free.cpus <= 0 and free.gpus <= 0:
                    break
        if not picks:
            return False
        claimed = self._claim(picks, now)
        if claimed:
            self._submit(claimed, now)
        return True

    def _resources(self, task: _Task) -> Resources:
        kind = get_kind(task.kind)
        wanted = resources_for(task.kind, kind.resources(kind.Params.model_validate(task.params)),
                               self.overrides)
        cap = self._capacity
        # a request bigger than the machine runs alone rather than never
        return Resources(cpus=min(wanted.cpus, cap.cpus), gpus=min(wanted.gpus, cap.gpus),
                         memory_gb=wanted.memory_gb, time_min=wanted.time_min)

    def _claim(self, picks: list[tuple[_Task, Resources]], now: float,
               ) -> list[tuple[_Task, Resources, Handle | None]]:
        claimed: list[tuple[_Task, Resources, Handle | None]] = []
        expires = now + self.lease_s
        with self.store.session() as session:
            for task, resources in picks:
                runnable = and_(TaskModel.state.in_(TaskState.RUNNABLE),
                                TaskModel.retry_after <= now)
                stale = and_(TaskModel.state == TaskState.RUNNING,
                             or_(TaskModel.lease_expires < now,
                                 TaskModel.lease_owner == task.lease_owner))
                condition = or_(runnable, stale) if task.state == TaskState.RUNNING else runnable
                result = session.execute(
                    update(TaskModel).where(TaskModel.id == task.id, condition)
                    .values(state=TaskState.RUNNING, lease_owner=self.owner,
                            lease_expires=expires, updated_at=now))
                if result.rowcount != 1:
                    continue
                reattached = self._reattach(session, task) if task.state == TaskState.RUNNING else None
                if reattached is None:
                    task.attempts += 1
                    session.execute(update(TaskModel).where(TaskModel.id == task.id)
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
        with self.store.session() as session:
            for (task, resources), item, handle in zip(fresh, items, handles, strict=True):
                session.add(AttemptModel(
                    task_id=task.id, number=item.attempt, coordinator=self.owner,
                    host=socket.gethostname(), pid=handle.data.get("pid"),
                    runner=self.runner.name, external_id=handle.external_id or None,
                    runner_data=handle.data or None, state=TaskState.RUNNING,
                    started_at=now, log_path=item.log_path))
                self.active[task.id] = _Active(handle, resources, now, item.log_path)
                self._note(f"started {task.kind} {task.id[:12]} {task.label}")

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
    def _poll(self) -> bool:
        if not self.active:
            return False
        ids = list(self.active)
        try:
            states = self.runner.poll([self.active[t].handle for t in ids])
        except RunnerUnavailable as exc:
            self._note(f"runner unavailable, still following {len(ids)} tasks: {exc}")
            return False
        changed = False
        for task_id, state in zip(ids, states, strict=True):
            if state.phase in FINISHED:
                self._finish(task_id, state)
                changed = True
        return changed

    def _finish(self, task_id: str, state: WorkState) -> None:
        task = self.tasks[task_id]
        if state.phase == Phase.SUCCEEDED:
            self._end_attempt(task_id, state, TaskState.SUCCEEDED)
            return
        if state.phase == Phase.CANCELLED and task.state == TaskState.CANCELLED:
            self._end_attempt(task_id, state, TaskState.CANCELLED)
            return
        # a task may have published its outputs and died before answering: it is done
        if read_finished(self.store.layout.artifact_dir(task.kind, task_id)) is not None:
            self._end_attempt(task_id, WorkState(Phase.SUCCEEDED, 0, summary=read_finished(
                self.store.layout.artifact_dir(task.kind, task_id))), TaskState.SUCCEEDED)
            return
        final = task.attempts > self.retries
        self._end_attempt(task_id, state, TaskState.FAILED if final else TaskState.READY)

    def _end_attempt(self, task_id: str, state: WorkState, new_state: str) -> None:
        active = self.active.pop(task_id, None)
        task = self.tasks[task_id]
        now = time.time()
        tail = log_tail(active.log_path) if active and new_state != TaskState.SUCCEEDED else None
        artifact_dir = self.store.layout.artifact_dir(task.kind, task_id)
        with self.store.session() as session:
            ingest_events(session, task_id, self.store.layout.workdir(task_id))
            values: dict[str, Any] = {"state": new_state, "lease_owner": None,
                                      "lease_expires": 0.0, "updated_at": now}
            if new_state == TaskState.SUCCEEDED:
                values.update(summary=state.summary or read_finished(artifact_dir) or {},
                              finished_at=now, error=None)
                _record_artifacts(session, task_id, artifact_dir)
            elif new_state == TaskState.READY:
                values["retry_after"] = now + self.backoff_s * 2 ** max(0, task.attempts - 1)
                task.retry_after = values["retry_after"]
            elif new_state == TaskState.FAILED:
                values.update(error=(state.message + "\n" + (tail or "")).strip(),
                              finished_at=now)
            session.execute(update(TaskModel).where(TaskModel.id == task_id,
                                                    TaskModel.lease_owner == self.owner)
                            .values(**values))
            attempt_state = {TaskState.READY: TaskState.FAILED}.get(new_state, new_state)
            session.execute(update(AttemptModel).where(
                AttemptModel.task_id == task_id, AttemptModel.ended_at.is_(None)).values(
                state=attempt_state, ended_at=now, exit_code=state.exit_code,
                log_tail=tail, external_state=state.external_state or None,
                heartbeat_at=_heartbeat(self.store.layout.workdir(task_id))))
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
                if progress is not None:
                    session.execute(update(AttemptModel).where(
                        AttemptModel.task_id == task_id, AttemptModel.ended_at.is_(None))
                        .values(progress=progress, heartbeat_at=progress.get("time")))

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
            self._end_attempt(task_id, WorkState(Phase.CANCELLED, message="interrupted"),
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
    session.execute(ArtifactModel.__table__.delete().where(ArtifactModel.task_id == task_id))
    rows = [{"task_id": task_id, "path": path, "sha256": info["sha256"], "bytes": info["bytes"]}
            for path, info in manifest.get("files", {}).items()]
    for part in chunks(rows, 500):
        session.execute(ArtifactModel.__table__.insert(), list(part))


def _raise_interrupt(signum: int, frame: Any) -> None:
    raise KeyboardInterrupt
