"""Launching: claimed tasks handed to the runner as work items, and their attempts started.

Inputs are handed to the worker with the checksums the store recorded for them, so an input
whose files were rewritten together with its ``MANIFEST.json`` is found corrupt too. A
scheduler briefly unavailable gives the claims back; a request it can never satisfy fails.
"""

from __future__ import annotations

import time
from typing import Any

from cotrainctl.errors import RunnerError, RunnerUnavailable
from cotrainctl.runners.base import WorkItem
from cotrainctl.runners.coordinator_records import ActiveTask, Claim, FollowedTask
from cotrainctl.runners.coordinator_state import CoordinatorState
from cotrainctl.store.models import TaskState
from cotrainctl.store.queries import RecordedOutputs
from cotrainctl.tasks.base import Resources
from cotrainctl.workdir import write_fence


class Launching(CoordinatorState):
    """Submits claimed tasks and records what the runner made of them."""

    def _submit(self, claimed: list[Claim], now: float) -> None:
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

    def _reject(self, claims: list[Claim], why: str) -> None:
        """Fail claimed tasks the runner refused outright (unknown partition, too big)."""
        now = time.time()
        with self.store.session() as session:
            for claim in claims:
                task = claim.task
                task.state = TaskState.FAILED
                self.leases.reject(session, task.id, task.lease_epoch, claim.attempt_id, why, now)
                self._note(f"FAILED {task.kind} {task.id[:12]} {task.label} (runner: {why})")

    def _release(self, claims: list[Claim], why: str) -> None:
        """Give claimed tasks back (scheduler briefly unavailable): nothing is marked failed."""
        with self.store.session() as session:
            for claim in claims:
                task = claim.task
                task.attempts -= 1
                task.state = TaskState.READY
                self.leases.release(session, task.id, task.lease_epoch, claim.attempt_id,
                                    task.attempts, time.time() + self.backoff_s)
        self._note(f"runner unavailable, will retry: {why}", key="runner:submit")

    def _work_item(self, task: FollowedTask, resources: Resources,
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
