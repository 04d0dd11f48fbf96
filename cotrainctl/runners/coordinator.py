"""The coordinator: the only writer of task state. Hands ready tasks to a runner, follows them.

One loop: poll the runner, record what finished (retry with backoff, or fail with the log
tail), read each running task's ``events.jsonl`` into the store, renew leases, claim and submit
ready tasks that fit the free capacity. Each job of the loop has its module, and
:class:`Coordinator` puts them together:

* :mod:`~cotrainctl.runners.coordinator_records`: the values kept about tasks, claims and
  the run's outcome;
* :mod:`~cotrainctl.runners.coordinator_state`: the tasks, their order, the notes;
* :mod:`~cotrainctl.runners.claiming`: picking and claiming (leases won by compare-and-swap,
  expired ones reclaimed, followed work re-attached);
* :mod:`~cotrainctl.runners.launching`: submitting claimed work to the runner;
* :mod:`~cotrainctl.runners.leases`: renewing leases, fencing, letting go of lost ones;
* :mod:`~cotrainctl.runners.outcomes`: recording what finished, retries and permanent
  failures;
* here: the loop itself, its transaction per round, store faults and interruptions.

A store that cannot be written (locked, disk full) is waited out for ``store_patience_s``; then
the running work is stopped and the run ends with :data:`~cotrainctl.errors.EXIT_STORE_UNAVAILABLE`.
"""

from __future__ import annotations

import dataclasses
import signal
import time
from typing import Any

from sqlalchemy.exc import OperationalError

from cotrainctl.errors import StoreError
from cotrainctl.runners.base import Phase, WorkState
from cotrainctl.runners.claiming import Claiming
from cotrainctl.runners.coordinator_records import (  # noqa: F401  (imported from here too)
    MAX_BACKOFF_S,
    ActiveTask,
    Claim,
    FollowedTask,
    RunOutcome,
)
from cotrainctl.runners.coordinator_state import log
from cotrainctl.runners.faults import store_fault
from cotrainctl.runners.launching import Launching
from cotrainctl.runners.outcomes import OutcomeRecording, failure_class  # noqa: F401
from cotrainctl.store.models import TaskState
from cotrainctl.store.queries import lease_rows


class Coordinator(OutcomeRecording, Claiming, Launching):
    """Runs the tasks of one or more sweeps to completion on a runner."""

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

    def _snapshot(self, task_ids: list[str],
                  ) -> tuple[dict[str, FollowedTask], dict[str, ActiveTask]]:
        return ({t: dataclasses.replace(self.tasks[t]) for t in task_ids}, dict(self.active))

    def _restore(self, saved: tuple[dict[str, FollowedTask], dict[str, ActiveTask]]) -> None:
        """Undo what a rolled-back transaction did to our copy of the tasks."""
        tasks, active = saved
        self.tasks.update(tasks)
        self.active = active

    def _step(self) -> bool:
        now = time.time()
        finished = self._poll()
        picks = self._pick(now)
        claimed: list[Claim] = []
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

    def _waiting(self) -> bool:
        blocked = self.blocked()
        return any(t.state not in TaskState.DONE and t.id not in blocked
                   for t in self.tasks.values())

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



def _counts_text(counts: dict[str, int]) -> str:
    return ", ".join(f"{n} {state}" for state, n in sorted(counts.items())) or "no tasks"


def _raise_interrupt(signum: int, frame: Any) -> None:
    raise KeyboardInterrupt
