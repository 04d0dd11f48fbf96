"""Keeping leases: renewing them, reporting progress under them, and letting go of lost ones.

Fencing: every claim bumps the task's ``lease_epoch``; every later write of the holder (renew,
progress, end) is conditional on (owner, epoch) and checks its rowcount. A coordinator whose
write matches nothing has lost the lease: it stops its worker (unless the new holder adopted
the same job), closes its own attempt row (addressed by id) and never touches the task row
again. The holder also names its attempt in the workdir's fence file, so a superseded worker
stops itself and never publishes (``tasks.execute``).
"""

from __future__ import annotations

import time
from typing import Any

from cotrainctl.runners.coordinator_records import ActiveTask
from cotrainctl.runners.coordinator_state import CoordinatorState, log
from cotrainctl.store.events import ingest_events
from cotrainctl.store.models import TaskState
from cotrainctl.store.queries import attempt_coordinator, held_leases, lease_rows
from cotrainctl.workdir import heartbeat as _heartbeat
from cotrainctl.workdir import read_progress


class LeaseKeeping(CoordinatorState):
    """Holds the leases of the running work (fenced by owner and epoch)."""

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
