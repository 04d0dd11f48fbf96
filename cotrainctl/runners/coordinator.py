"""The coordinator: the only writer of task state. Hands ready tasks to a runner, follows them.

One loop: poll the runner, record what finished (retry with backoff, or fail with the log
tail), read each running task's ``events.jsonl`` into the store, renew leases, claim and submit
ready tasks that fit the free capacity. Claims are conditional UPDATEs, so two coordinators on
one store never run the same task at once; a task whose lease expired (its coordinator was
killed or paused) is reclaimed — re-attached if the runner can still follow it, else
resubmitted, and it resumes from the checkpoints in its workdir.

Fencing: every claim bumps the task's ``lease_epoch``; every later write of the holder (renew,
progress, end) is conditional on (owner, epoch) and checks its rowcount. A coordinator whose
write matches nothing has lost the lease: it stops its worker (unless the new holder adopted
the same job), closes its own attempt row (addressed by id) and never touches the task row
again. The holder also names its attempt in the workdir's fence file, so a superseded worker
stops itself and never publishes (``tasks.execute``).

Retry budget: ``tasks.failures`` counts attempts that failed on their own (the task raised, its
worker died); interruptions, lost leases, corrupt inputs and "busy" attempts do not count. A
permanent failure (bad configuration, a missing or corrupt input: the worker's
``tasks.execute`` marks it, :func:`~cotrainctl.errors.permanent_tasks`; or an input still
corrupt after :data:`MAX_REMAKES` re-makes) is not retried: the task fails at once, its recorded
error marked ``permanent: not retried`` (:func:`~cotrainctl.errors.is_permanent`). Every other
failure (a worker killed for memory, a time limit, a stall, an I/O error) keeps its retries. A
task whose input fails its checksums goes back to waiting while the input is re-made. Inputs
are handed to the worker with the checksums the store recorded for them, so an input whose
files were rewritten together with its ``MANIFEST.json`` is found corrupt too. An attempt that
gave up waiting for another execution's lock in the workdir (``ExecLockBusyError``) is re-queued
after the backoff, never failed.

Notes (:attr:`Coordinator.events`): a note repeated unchanged is shown once, then
``(same message N more times)`` when it changes or the run ends (a full disk otherwise printed
the same "will retry" line for every round of the loop).
"""

from __future__ import annotations

import dataclasses
import logging
import os
import signal
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from sqlalchemy.exc import OperationalError

from cotrainctl.errors import (
    EXIT_STORE_UNAVAILABLE,
    PERMANENT_MARK,
    RunnerError,
    RunnerUnavailable,
    StoreError,
    is_permanent,
    permanent_line,
    permanent_tasks,
)
from cotrainctl.runners.base import FINISHED, Handle, Phase, Runner, WorkItem, WorkState
from cotrainctl.runners.faults import store_fault
from cotrainctl.runners.process import coordinator_id, owner_alive
from cotrainctl.runners.profile import resources_for
from cotrainctl.store.db import Store, StoreLayout, TaskPaths
from cotrainctl.store.events import ingest_events
from cotrainctl.store.models import TaskState
from cotrainctl.store.queries import (
    OpenAttempt,
    RecordedOutputs,
    TaskRow,
    attempt_coordinator,
    dependencies,
    held_leases,
    lease_rows,
    open_attempt,
    recorded_outputs,
    task_rows,
    task_state,
)
from cotrainctl.store.writes import TaskLeases, invalidate_tasks, record_artifacts
from cotrainctl.tasks.base import Resources
from cotrainctl.tasks.execute import busy_tasks, corrupt_inputs
from cotrainctl.tasks.registry import get_kind
from cotrainctl.workdir import heartbeat as _heartbeat
from cotrainctl.workdir import read_finished, read_progress, write_fence

LOG_TAIL_LINES = 30
#: a task that finds a corrupt input this often in one run fails instead (a file system
#: that keeps losing files would otherwise re-make the input forever)
MAX_REMAKES = 3
#: the longest a failed task waits for its retry, whatever the backoff and the failures (a
#: recipe caps retry_backoff_s too; a sweep recorded before may hold any number)
MAX_BACKOFF_S = 86_400.0

#: operators raise it with ``cotrainctl --log-level info|debug``: every note at info (task
#: started, succeeded, will retry, failed, lease lost, store unavailable), claims and leases
#: at debug
log = logging.getLogger(__name__)

@dataclass
class _Task(TaskRow):
    """A task row as the coordinator follows it: its ``lease_epoch`` is the claim generation
    last seen (ours while we hold the lease), ``deps`` its inputs by role."""

    deps: dict[str, str] = field(default_factory=dict)

    @property
    def epoch(self) -> int:
        """The claim generation last seen (``lease_epoch``)."""
        return self.lease_epoch


@dataclass
class ActiveTask:
    """A task this coordinator runs: its runner handle and the lease it holds."""

    handle: Handle
    resources: Resources
    started: float
    log_path: str
    attempt_id: int  # the attempt row this coordinator writes
    epoch: int  # the claim generation this coordinator holds the lease with
    external_state: str = ""  # the scheduler's word for it (PENDING, RUNNING, …)


@dataclass
class _Claim:
    task: _Task
    resources: Resources
    attempt_id: int
    handle: Handle | None = None  # set when the previous owner's work is followed on
    #: the store's checksums of its inputs' outputs, by input task id (read with the claim)
    recorded: dict[str, RecordedOutputs] = field(default_factory=dict)


@dataclass
class RunOutcome:
    counts: dict[str, int]
    interrupted: bool = False
    #: why the coordinator stopped because the store could not be written (None: it did not)
    store_error: str | None = None

    @property
    def exit_code(self) -> int:
        if self.store_error is not None:
            return EXIT_STORE_UNAVAILABLE
        if self.interrupted:
            return 130
        return 1 if self.counts.get(TaskState.FAILED, 0) else 0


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


@dataclass(frozen=True)
class _ResolvedLayout(TaskPaths):
    """The store's artifact, work and log folders, resolved once: a path per task is then a
    join, not a ``realpath`` (four per task were a third of the scheduler's own time)."""

    artifacts: Path
    work: Path
    logs: Path

    @classmethod
    def of(cls, layout: StoreLayout) -> _ResolvedLayout:
        return cls(layout.artifacts.resolve(), layout.work.resolve(), layout.logs.resolve())


class Coordinator:
    """Runs the tasks of one or more sweeps to completion on a runner."""

    def __init__(self, store: Store, runner: Runner, task_ids: list[str], *,
                 retries: int = 2, backoff_s: float = 5.0, lease_s: float = 60.0,
                 overrides: dict[str, dict[str, Any]] | None = None,
                 on_change: Callable[[Coordinator], None] | None = None,
                 poll_s: float = 0.02, store_patience_s: float = 120.0) -> None:
        self.store = store
        self.runner = runner
        self.retries = retries
        # NaN or negative: no wait; infinite or huge: at most MAX_BACKOFF_S
        self.backoff_s = min(backoff_s, MAX_BACKOFF_S) if backoff_s > 0 else 0.0
        self.lease_s = lease_s
        self.overrides = overrides or {}
        self.on_change = on_change
        self.poll_s = poll_s
        self.owner = coordinator_id()
        #: every write this coordinator makes to its tasks goes through the fenced lease API
        self.leases = TaskLeases(self.owner, runner.name)
        #: the store's folders with symbolic links resolved once (workers get absolute paths)
        self._paths = _ResolvedLayout.of(store.layout)
        self.tasks: dict[str, _Task] = {}
        self.order: list[str] = list(dict.fromkeys(task_ids))
        self.active: dict[str, ActiveTask] = {}
        self.events: list[str] = []  # human-readable log of transitions, newest last
        self._last_renew = 0.0
        self._last_refresh = 0.0
        self._last_ingest = 0.0
        self._capacity = runner.capacity()
        self._todo: list[str] = []
        self._remakes: dict[str, int] = {}  # task id → inputs re-made for it in this run
        #: how long store writes may keep failing (locked, disk full) before the run stops
        self.store_patience_s = store_patience_s
        self._store_down_since: float | None = None
        #: notes held back as repeats: channel → [the note, how many times it was held back]
        self._repeats: dict[str, list[Any]] = {}
        self._last_note: str | None = None

    # -- loading ---------------------------------------------------------------------------------
    def _load(self) -> None:
        with self.store.session(readonly=True) as session:
            deps = dependencies(session, self.order)
            for row in task_rows(session, self.order):
                self.tasks[row.id] = _Task(**vars(row), deps=deps.get(row.id, {}))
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
        """Re-read states of unfinished tasks (other coordinators, cancel, lost leases)."""
        ids = [t.id for t in self.tasks.values()
               if t.state not in (TaskState.SUCCEEDED, TaskState.FAILED) or t.id in self.active]
        if not ids:
            return
        lost: list[str] = []
        with self.store.session(readonly=True) as session:
            for row in lease_rows(session, ids):
                task = self.tasks[row.id]
                active = self.active.get(row.id)
                if active is not None and (row.lease_owner != self.owner
                                           or row.lease_epoch != active.epoch):
                    lost.append(row.id)
                task.state, task.attempts, task.retry_after = row.state, row.attempts, row.retry_after
                task.lease_owner, task.lease_expires = row.lease_owner, row.lease_expires
                task.failures = row.failures
                if active is None:
                    task.lease_epoch = row.lease_epoch
        if lost:
            self._lost(lost)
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
        log.info("coordinating %d task(s) on the %s runner (%s) as %s", len(self.tasks),
                 self.runner.name, f"{self._capacity.cpus} cpus, {self._capacity.gpus} gpus",
                 self.owner)
        previous = signal.getsignal(signal.SIGTERM)
        signal.signal(signal.SIGTERM, _raise_interrupt)
        try:
            while True:
                try:
                    changed = self._step()
                except (OperationalError, OSError, StoreError) as exc:
                    cause = store_fault(exc)
                    if cause is None:
                        raise
                    if not self._wait_out_store_fault(cause):
                        return RunOutcome(self.counts(), store_error=cause)
                    continue
                self._store_down_since = None
                if self.on_change is not None:
                    self.on_change(self)
                if not self.active and not self._waiting():
                    break
                if not changed:
                    self.runner.wait(self.poll_s)
            log.info("coordinator done: %s", _counts_text(self.counts()))
            return RunOutcome(self.counts())
        except KeyboardInterrupt:
            self._interrupt()
            log.info("coordinator interrupted: %s", _counts_text(self.counts()))
            return RunOutcome(self.counts(), interrupted=True)
        finally:
            self._flush_notes()
            signal.signal(signal.SIGTERM, previous)

    def _wait_out_store_fault(self, cause: str) -> bool:
        """Back off while the store cannot be written; False once past ``store_patience_s``
        (running work is stopped then, and its tasks marked interrupted where possible)."""
        now = time.monotonic()
        if self._store_down_since is None:
            self._store_down_since = now
            self._note(f"store unavailable ({cause}); retrying for up to "
                       f"{self.store_patience_s:g} s", key="store")
        waited = now - self._store_down_since
        if waited >= self.store_patience_s:
            self._note(f"store unavailable for {waited:.0f} s ({cause}): stopping", key="store")
            self._stop_after_store_fault()
            return False
        time.sleep(min(0.5 * 2 ** min(8, int(waited // 2)), 5.0,
                       max(0.05, self.store_patience_s - waited)))
        return True

    def _stop_after_store_fault(self) -> None:
        """Stop running work; mark it interrupted if the store takes one last write. If it does
        not, the tasks keep this coordinator's lease, which the next run takes over at once
        (a dead owner on this host) or when it expires, and resumes from the checkpoints."""
        for task_id, active in list(self.active.items()):
            try:
                self.runner.cancel(active.handle)
            except Exception as exc:  # keep stopping the others
                self._note(f"could not stop {task_id[:12]}: {exc}")
        try:
            with self.store.session() as session:
                for task_id in list(self.active):
                    self._end_attempt(session, task_id, WorkState(
                        Phase.CANCELLED, message="stopped: store unavailable"),
                        TaskState.INTERRUPTED)
        except (OperationalError, OSError, StoreError) as exc:
            if store_fault(exc) is None:
                raise
            self.active.clear()

    def _snapshot(self, task_ids: list[str]) -> tuple[dict[str, _Task], dict[str, ActiveTask]]:
        return ({t: dataclasses.replace(self.tasks[t]) for t in task_ids}, dict(self.active))

    def _restore(self, saved: tuple[dict[str, _Task], dict[str, ActiveTask]]) -> None:
        """Undo what a rolled-back transaction did to our copy of the tasks."""
        tasks, active = saved
        self.tasks.update(tasks)
        self.active = active

    def _step(self) -> bool:
        now = time.time()
        finished = self._poll()
        picks = self._pick(now)
        claimed: list[_Claim] = []
        if finished or picks:
            saved = self._snapshot([t for t, _ in finished] + [task.id for task, _ in picks])
            try:
                with self.store.session() as session:
                    for task_id, state in finished:
                        self._finish(session, task_id, state)
                    if picks:
                        claimed = self._claim(session, picks, now)
            except BaseException:
                self._restore(saved)
                raise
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
               ) -> list[_Claim]:
        """Win each pick's lease (compare-and-swap on its epoch) and open its attempt row.

        The attempt row is written in the same transaction as the claim, before any work
        starts: a claim either fully happens or leaves nothing behind.
        """
        claimed: list[_Claim] = []
        expires = now + self.lease_s
        for task, resources in picks:
            previous: tuple[Any, bool] | None = None
            if task.state == TaskState.RUNNING:
                try:  # ask before claiming: a scheduler we cannot reach leaves the task be
                    previous = self._previous_attempt(session, task)
                except RunnerUnavailable as exc:
                    self._note(f"cannot tell whether {task.kind} {task.id[:12]} still runs "
                               f"(runner unavailable: {exc}); will ask again",
                               key=f"task:{task.id}")
                    continue
            # a live owner's lease is taken only once it expired in the store, never because
            # our copy of its expiry is old; a dead owner's (same host) is taken at once
            dead_owner = None if owner_alive(task.lease_owner) else task.lease_owner
            if not self.leases.claim(session, task.id, task.lease_epoch, now, expires,
                                     stale=task.state == TaskState.RUNNING,
                                     dead_owner=dead_owner):
                continue
            task.lease_epoch += 1
            log.debug("claimed %s %s (epoch %d, lease until %.0f)", task.kind, task.id[:12],
                      task.lease_epoch, expires)
            followed = self._reattach(session, task, previous) if previous is not None \
                else None
            if followed is None:
                task.attempts += 1
                attempt_id = self._open_attempt(session, task)
            else:  # following the same attempt: it is not a new one
                handle, attempt_id = followed
                self.leases.keep_attempt_number(session, task.id, task.attempts)
            task.state, task.lease_owner, task.lease_expires = (TaskState.RUNNING,
                                                                self.owner, expires)
            claimed.append(_Claim(task, resources, attempt_id,
                                  followed[0] if followed else None))
        fresh = [c for c in claimed if c.handle is None]
        if fresh:  # in the claim's transaction: a failed read undoes the claims too
            recorded = recorded_outputs(session, [d for c in fresh
                                                  for d in c.task.deps.values()])
            for claim in fresh:
                claim.recorded = {d: recorded[d] for d in claim.task.deps.values()
                                  if d in recorded}
        return claimed

    def _open_attempt(self, session: Any, task: _Task) -> int:
        """The new attempt's row; it starts after the previous one was closed."""
        return self.leases.open_attempt(
            session, task.id, task.attempts, task.lease_epoch,
            str(self._paths.log_path(task.id, task.attempts)))

    def _previous_attempt(self, session: Any, task: _Task) -> tuple[OpenAttempt, bool] | None:
        """The previous owner's open attempt of ``task`` and whether the runner can follow it.

        Raises:
            RunnerUnavailable: the scheduler cannot be asked now (claim the task later).
        """
        attempt = open_attempt(session, task.id)
        if attempt is None:
            return None
        handle = Handle(task.id, attempt.number, attempt.external_id, dict(attempt.runner_data))
        followable = bool(attempt.runner == self.runner.name and attempt.external_id
                          and self.runner.reattach(handle))
        return attempt, followable

    def _reattach(self, session: Any, task: _Task, previous: tuple[OpenAttempt, bool],
                  ) -> tuple[Handle, int] | None:
        """Follow the previous coordinator's attempt if the runner still can; else close it.

        A followed attempt is adopted (its row names this coordinator and the new epoch), so
        the previous owner, should it wake up, neither cancels the work nor writes its row.
        """
        attempt, followable = previous
        if followable:
            handle = Handle(task.id, attempt.number, attempt.external_id,
                            dict(attempt.runner_data))
            self.leases.adopt_attempt(session, attempt.id, task.lease_epoch)
            self._note(f"re-attached {task.kind} {task.id[:12]} ({attempt.external_id})")
            return handle, attempt.id
        self.leases.close_previous_attempt(session, attempt.id, log_tail(attempt.log_path))
        return None

    def _submit(self, claimed: list[_Claim], now: float) -> None:
        layout = self.store.layout
        for claim in claimed:
            task = claim.task
            attempt = claim.handle.attempt if claim.handle else task.attempts
            write_fence(layout.workdir(task.id), attempt, task.lease_epoch, self.owner)
            if claim.handle is not None:
                self.active[task.id] = ActiveTask(
                    claim.handle, claim.resources, now,
                    str(layout.log_path(task.id, claim.handle.attempt)), claim.attempt_id,
                    task.lease_epoch)
        fresh = [c for c in claimed if c.handle is None]
        if not fresh:
            return
        items = [self._work_item(c.task, c.resources, c.recorded) for c in fresh]
        try:
            handles = self.runner.submit(items)
        except RunnerUnavailable as exc:
            self._release(fresh, str(exc))
            return
        except RunnerError as exc:  # a request the runner can never satisfy
            self._reject(fresh, str(exc))
            return
        rows = []
        for claim, item, handle in zip(fresh, items, handles, strict=True):
            task = claim.task
            rows.append({"attempt": claim.attempt_id, "pid": handle.data.get("pid"),
                         "external": handle.external_id or None, "data": handle.data or None})
            self.active[task.id] = ActiveTask(handle, claim.resources, now, item.log_path,
                                              claim.attempt_id, task.lease_epoch)
            self._note(f"started {task.kind} {task.id[:12]} {task.label}")
        with self.store.session() as session:
            self.leases.attempts_started(session, rows)

    def _reject(self, claims: list[_Claim], why: str) -> None:
        """Fail claimed tasks the runner refused outright (unknown partition, too big)."""
        now = time.time()
        with self.store.session() as session:
            for claim in claims:
                task = claim.task
                task.state = TaskState.FAILED
                self.leases.reject(session, task.id, task.lease_epoch, claim.attempt_id, why, now)
                self._note(f"FAILED {task.kind} {task.id[:12]} {task.label} (runner: {why})")

    def _release(self, claims: list[_Claim], why: str) -> None:
        """Give claimed tasks back (scheduler briefly unavailable): nothing is marked failed."""
        with self.store.session() as session:
            for claim in claims:
                task = claim.task
                task.attempts -= 1
                task.state = TaskState.READY
                self.leases.release(session, task.id, task.lease_epoch, claim.attempt_id,
                                    task.attempts, time.time() + self.backoff_s)
        self._note(f"runner unavailable, will retry: {why}", key="runner:submit")

    def _work_item(self, task: _Task, resources: Resources,
                   recorded: dict[str, RecordedOutputs] | None = None) -> WorkItem:
        """The work item of ``task``. Each input's reference carries the checksums the store
        recorded for it (``recorded``), which the worker checks the input against: a worker
        may have no store access (a Slurm node)."""
        paths = self._paths
        inputs: dict[str, dict[str, Any]] = {}
        for role, dep in task.deps.items():
            dep_task = self.tasks[dep]
            inputs[role] = {"task_id": dep, "kind": dep_task.kind, "params": dep_task.params,
                            "path": str(paths.artifact_dir(dep_task.kind, dep))}
            outputs = (recorded or {}).get(dep)
            if outputs is not None and outputs.checksums:
                inputs[role]["checksums"] = {name: [sha, size] for name, (sha, size)
                                             in outputs.checksums.items()}
                inputs[role]["finished_at"] = outputs.finished_at
        return WorkItem(task_id=task.id, kind=task.kind, params=task.params, inputs=inputs,
                        workdir=str(paths.workdir(task.id)),
                        artifact_dir=str(paths.artifact_dir(task.kind, task.id)),
                        log_path=str(paths.log_path(task.id, task.attempts)),
                        resources=resources, attempt=task.attempts)

    # -- following -------------------------------------------------------------------------------
    def _poll(self) -> list[tuple[str, WorkState]]:
        if not self.active:
            return []
        ids = list(self.active)
        try:
            states = self.runner.poll([self.active[t].handle for t in ids])
        except RunnerUnavailable as exc:
            self._note(f"runner unavailable, still following {len(ids)} tasks: {exc}",
                       key="runner:poll")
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
        if task_state(session, task_id) == TaskState.CANCELLED:
            task.state = TaskState.CANCELLED
            self._end_attempt(session, task_id, state, TaskState.CANCELLED)
            return
        # a task may have published its outputs and died before answering: it is done
        published = read_finished(self.store.layout.artifact_dir(task.kind, task_id))
        if published is not None:
            self._end_attempt(session, task_id, WorkState(Phase.SUCCEEDED, 0, summary=published),
                              TaskState.SUCCEEDED)
            return
        if task_id in busy_tasks(state.message):
            # another execution held the workdir's lock all along: not the task's fault
            self._end_attempt(session, task_id, state, TaskState.READY, busy=True)
            return
        corrupt = [d for d in corrupt_inputs(state.message) if d in task.deps.values()]
        if corrupt and self._remakes.get(task_id, 0) < MAX_REMAKES:
            # not the task's fault: re-make the input, then run the task again
            self._remakes[task_id] = self._remakes.get(task_id, 0) + 1
            if self._end_attempt(session, task_id, state, TaskState.PENDING, failed=False):
                self._remake(session, corrupt)
            return
        why = failure_class(task_id, state.message, corrupt)
        final = why is not None or task.failures + 1 > self.retries
        self._end_attempt(session, task_id, state, TaskState.FAILED if final else TaskState.READY,
                          failed=True, permanent=why)

    def _remake(self, session: Any, task_ids: list[str]) -> None:
        """Inputs found corrupt: discard their outputs and run them again before their users."""
        remade = invalidate_tasks(session, self.store.layout, task_ids)
        for task_id in task_ids:  # those not remade here are being re-made by someone else
            task = self.tasks[task_id]
            row = lease_rows(session, [task_id])[0]
            (task.state, task.retry_after, task.failures, task.lease_owner, task.lease_expires,
             task.lease_epoch) = (row.state, row.retry_after, row.failures, row.lease_owner,
                            row.lease_expires, row.lease_epoch)
            if task_id in remade:
                self._note(f"corrupt output of {task.kind} {task_id[:12]} {task.label}: "
                           "re-making it")
        self._todo = self._schedule_order()

    def _end_attempt(self, session: Any, task_id: str, state: WorkState, new_state: str, *,
                     failed: bool = False, busy: bool = False, permanent: str | None = None,
                     ) -> bool:
        """Record how our attempt ended and move the task to ``new_state``, fenced.

        ``failed``: the attempt failed on its own and counts against the retry budget.
        ``permanent``: why it failed for good (not retried); the recorded error then carries
        the mark (:func:`~cotrainctl.errors.permanent_line`) wherever the message lacks it.
        ``busy``: it never ran (another execution held the workdir's lock): the attempt is
        closed as interrupted and the task waits for its backoff, nothing counted. Returns
        False (and writes nothing to the task) when the lease was lost meanwhile.
        """
        active = self.active.pop(task_id, None)
        task = self.tasks[task_id]
        now = time.time()
        tail = log_tail(active.log_path) if active and new_state != TaskState.SUCCEEDED else None
        artifact_dir = self.store.layout.artifact_dir(task.kind, task_id)
        epoch = active.epoch if active else task.lease_epoch
        summary: dict[str, Any] | None = None
        finished_at: float | None = None
        error: str | None = None
        retry_after = 0.0
        if new_state == TaskState.SUCCEEDED:
            summary, finished_at = state.summary or read_finished(artifact_dir) or {}, now
        elif new_state == TaskState.READY:
            task.retry_after = now + min(self.backoff_s * 2 ** min(task.failures, 64),
                                         MAX_BACKOFF_S)
            retry_after = task.retry_after
        elif new_state == TaskState.FAILED:
            error, finished_at = (state.message + "\n" + (tail or "")).strip(), now
            if permanent is not None and not is_permanent(error):
                error = permanent_line(task_id, permanent) + "\n" + error
        attempt_state = {TaskState.READY: TaskState.FAILED,
                         TaskState.PENDING: TaskState.FAILED}.get(new_state, new_state)
        if busy:
            attempt_state = TaskState.INTERRUPTED
        if not self.leases.end(session, task_id, epoch, new_state, now, summary=summary,
                               finished_at=finished_at, error=error, retry_after=retry_after,
                               failed=failed):
            if active is not None:
                self._close_lost(session, task_id, active, now)
            return False
        ingest_events(session, task_id, self.store.layout.workdir(task_id))
        if new_state == TaskState.SUCCEEDED:
            record_artifacts(session, task_id, artifact_dir)
        if active is not None:
            self.leases.end_attempt(session, active.attempt_id, attempt_state, now,
                                    exit_code=state.exit_code, log_tail=tail,
                                    external_state=state.external_state or None,
                                    heartbeat=_heartbeat(self.store.layout.workdir(task_id)))
        task.state, task.lease_owner = new_state, None
        task.failures += int(failed)
        verb = {TaskState.SUCCEEDED: "succeeded", TaskState.READY: "will retry",
                TaskState.FAILED: "FAILED", TaskState.CANCELLED: "cancelled",
                TaskState.INTERRUPTED: "interrupted",
                TaskState.PENDING: "waits for a re-made input"}[new_state]
        if busy:
            verb = "busy, will try again"
        detail = f" ({state.message.splitlines()[-1]})" if state.message and new_state != \
            TaskState.SUCCEEDED else ""
        if permanent is not None and new_state == TaskState.FAILED:
            verb = "FAILED (permanent: not retried)"
            lines = [line for line in state.message.splitlines()
                     if line.strip() and not permanent_tasks(line)]
            detail = f" ({lines[-1] if lines else permanent})"
        self._note(f"{verb} {task.kind} {task_id[:12]} {task.label}{detail}",
                   key=f"task:{task_id}")
        return True

    # -- losing a lease ---------------------------------------------------------------------------
    def _lost(self, task_ids: list[str]) -> None:
        """Leases another coordinator took over: stop our work, close our attempts, let go."""
        with self.store.session() as session:
            for task_id in task_ids:
                active = self.active.pop(task_id, None)
                if active is not None:
                    self._close_lost(session, task_id, active, time.time())

    def _close_lost(self, session: Any, task_id: str, active: ActiveTask, now: float) -> None:
        """Stop the worker of a lease we lost, unless its new holder follows the same job."""
        task = self.tasks[task_id]
        still_ours = self.leases.end_attempt(
            session, active.attempt_id, TaskState.INTERRUPTED, now,
            log_tail="lease lost to another coordinator",
            heartbeat=_heartbeat(self.store.layout.workdir(task_id)))
        adopted = attempt_coordinator(session, active.attempt_id) not in (None, self.owner)
        if not adopted:
            try:
                self.runner.cancel(active.handle)
            except Exception as exc:  # keep going: the fence stops the worker anyway
                self._note(f"could not stop {task_id[:12]}: {exc}")
        row = lease_rows(session, [task_id])[0]
        task.state, task.lease_owner, task.lease_epoch, task.lease_expires = (
            row.state, row.lease_owner, row.lease_epoch, row.lease_expires)
        what = "left its job to it" if adopted else "stopped its worker"
        self._note(f"lost the lease of {task.kind} {task_id[:12]} {task.label} to "
                   f"{row.lease_owner or 'nobody'}: {what}"
                   + ("" if still_ours or adopted else " (attempt already closed)"))

    def _ingest_running(self) -> None:
        if not self.active:
            return
        lost: list[str] = []
        with self.store.session() as session:
            for task_id, active in self.active.items():
                workdir = self.store.layout.workdir(task_id)
                progress = read_progress(workdir)
                if not self.leases.progress(
                        session, task_id, active.epoch, active.attempt_id, progress,
                        progress.get("time") if progress else None,
                        active.external_state or None):
                    lost.append(task_id)
                    continue
                ingest_events(session, task_id, workdir)
        if lost:
            self._lost(lost)

    def _renew(self, now: float) -> None:
        """Extend our leases; any lease that no longer matches (owner, epoch) was lost."""
        self._last_renew = now
        if not self.active:
            return
        held = [(task_id, active.epoch) for task_id, active in self.active.items()]
        with self.store.session() as session:
            if self.leases.renew(session, held, now + self.lease_s) == len(held):
                log.debug("renewed %d lease(s) until %.0f", len(held), now + self.lease_s)
                return
            ours = held_leases(session, self.owner, held)
        self._lost([task_id for task_id, _ in held if task_id not in ours])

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

    def _note(self, message: str, key: str | None = None) -> None:
        """Append ``message`` to :attr:`events`, collapsing repeats.

        A note equal to the one just before it, or with a ``key`` (one channel of messages: a
        task, the runner, the store) equal to the last note of that channel, is held back and
        counted; the count is shown as ``(same message N more times)`` when the channel's
        note changes or the run ends (:meth:`_flush_notes`). Other notes in between do not
        end a keyed channel's repeats: a task retried on a full disk prints its "will retry"
        line once, however often it is started again.
        """
        channel = "" if key is None else f"key:{key}"
        held = self._repeats.get(channel)
        repeat = held is not None and held[0] == message and (
            key is not None or self._last_note == message)
        self._last_note = message
        log.log(logging.DEBUG if repeat else logging.INFO, "%s", message)
        if repeat:
            assert held is not None
            held[1] += 1
            return
        self._flush_notes(channel)
        if channel:
            self._flush_notes("")  # the unkeyed repeats ended with this other note
        self.events.append(message)
        self._repeats[channel] = [message, 0]

    def _flush_notes(self, channel: str | None = None) -> None:
        """Show the held-back repeats of ``channel`` (None: of every channel)."""
        for name in list(self._repeats) if channel is None else [channel]:
            held = self._repeats.get(name)
            if not held or not held[1]:
                continue
            message, times = held
            held[1] = 0
            count = f"same message {times} more time{'s' if times > 1 else ''}"
            if self.events and self.events[-1] == message:
                self.events.append(f"({count})")
            else:
                self.events.append(f"({count}: {message})")

    def running_progress(self) -> dict[str, dict[str, Any]]:
        """task id → last progress payload of each running task."""
        result = {}
        for task_id in self.active:
            progress = read_progress(self.store.layout.workdir(task_id))
            if progress is not None:
                result[task_id] = progress
        return result


def failure_class(task_id: str, message: str, corrupt: list[str] | None = None) -> str | None:
    """Why a failed attempt of ``task_id`` is permanent (no retry), or None if it is retried.

    The one rule of the coordinator: the worker's execution marked the failure permanent
    (:func:`~cotrainctl.tasks.execute.permanent_reason` classified the task's exception), or
    an input is still corrupt after :data:`MAX_REMAKES` re-makes (``corrupt``). A lost worker
    (killed for memory, a vanished job), a time limit or a stall carries no mark: retried.
    """
    if task_id in permanent_tasks(message):
        lines = [line for line in message.splitlines() if task_id in permanent_tasks(line)]
        reason = lines[-1].split(PERMANENT_MARK, 1)[1].strip() if lines else ""
        if reason.startswith("(") and reason.endswith(")"):
            reason = reason[1:-1]
        return reason or "permanent"
    if corrupt:
        return (f"input {', '.join(t[:12] for t in corrupt)} still corrupt after "
                f"{MAX_REMAKES} re-makes")
    return None


def _counts_text(counts: dict[str, int]) -> str:
    return ", ".join(f"{n} {state}" for state, n in sorted(counts.items())) or "no tasks"


def _raise_interrupt(signum: int, frame: Any) -> None:
    raise KeyboardInterrupt
