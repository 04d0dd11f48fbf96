"""Recording outcomes: what finished, and whether it is retried, re-queued or failed for good.

Retry budget: ``tasks.failures`` counts attempts that failed on their own (the task raised, its
worker died); interruptions, lost leases, corrupt inputs and "busy" attempts do not count. A
permanent failure (bad configuration, a missing or corrupt input: the worker's
``tasks.execute`` marks it, :func:`~cotrainctl.errors.permanent_tasks`; or an input still
corrupt after :data:`~cotrainctl.runners.coordinator_records.MAX_REMAKES` re-makes) is not
retried: the task fails at once, its recorded error marked ``permanent: not retried``
(:func:`~cotrainctl.errors.is_permanent`). Every other failure (a worker killed for memory, a
time limit, a stall, an I/O error) keeps its retries, with backoff. A task whose input fails
its checksums goes back to waiting while the input is re-made. An attempt that gave up
waiting for another execution's lock in the workdir (``ExecLockBusyError``) is re-queued after
the backoff, never failed.
"""

from __future__ import annotations

import time
from typing import Any

from cotrainctl.errors import (
    PERMANENT_MARK,
    RunnerUnavailable,
    is_permanent,
    permanent_line,
    permanent_tasks,
)
from cotrainctl.runners.base import FINISHED, Phase, WorkState
from cotrainctl.runners.coordinator_records import MAX_BACKOFF_S, MAX_REMAKES, log_tail
from cotrainctl.runners.leases import LeaseKeeping
from cotrainctl.store.events import ingest_events
from cotrainctl.store.models import TaskState
from cotrainctl.store.queries import lease_rows, task_state
from cotrainctl.store.writes import invalidate_tasks, record_artifacts
from cotrainctl.tasks.execute import busy_tasks, corrupt_inputs
from cotrainctl.workdir import heartbeat as _heartbeat
from cotrainctl.workdir import read_finished


class OutcomeRecording(LeaseKeeping):
    """Follows the runner's work to its end and records each attempt's outcome."""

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

