"""Claiming: which ready tasks fit the free capacity, and winning their leases.

Claims are conditional UPDATEs (compare-and-swap on the task's ``lease_epoch``), so two
coordinators on one store never run the same task at once. A task whose lease expired (its
coordinator was killed or paused) is reclaimed: re-attached if the runner can still follow
it, else resubmitted, and it resumes from the checkpoints in its workdir.
"""

from __future__ import annotations

from typing import Any

from cotrainctl.errors import RunnerUnavailable
from cotrainctl.runners.base import Handle
from cotrainctl.runners.coordinator_records import Claim, FollowedTask, log_tail
from cotrainctl.runners.coordinator_state import CoordinatorState, log
from cotrainctl.runners.process import owner_alive
from cotrainctl.runners.profile import resources_for
from cotrainctl.store.models import TaskState
from cotrainctl.store.queries import OpenAttempt, open_attempt, recorded_outputs
from cotrainctl.tasks.base import Resources
from cotrainctl.tasks.registry import get_kind


class Claiming(CoordinatorState):
    """Picks the tasks to start and claims them, in the transaction of one loop round."""

    def _free(self) -> Resources:
        used_cpus = sum(a.resources.cpus for a in self.active.values())
        used_gpus = sum(a.resources.gpus for a in self.active.values())
        return Resources(cpus=self._capacity.cpus - used_cpus, gpus=self._capacity.gpus - used_gpus)

    def _claimable(self, task: FollowedTask, now: float) -> bool:
        if task.id in self.active:
            return False
        if task.state == TaskState.RUNNING:
            return task.lease_expires < now or not owner_alive(task.lease_owner)
        if task.state not in TaskState.RUNNABLE or task.retry_after > now:
            return False
        return all(self.tasks[d].state == TaskState.SUCCEEDED for d in task.deps.values())

    def _pick(self, now: float) -> list[tuple[FollowedTask, Resources]]:
        """Claimable tasks, in plan order, that fit the free capacity."""
        free = self._free()
        picks: list[tuple[FollowedTask, Resources]] = []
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

    def _resources(self, task: FollowedTask) -> Resources:
        kind = get_kind(task.kind)
        wanted = resources_for(task.kind, kind.resources(kind.Params.model_validate(task.params)),
                               self.overrides)
        cap = self._capacity
        # a request bigger than the machine runs alone rather than never
        return Resources(cpus=min(wanted.cpus, cap.cpus), gpus=min(wanted.gpus, cap.gpus),
                         memory_gb=wanted.memory_gb, time_min=wanted.time_min)

    def _claim(self, session: Any, picks: list[tuple[FollowedTask, Resources]], now: float,
               ) -> list[Claim]:
        """Win each pick's lease (compare-and-swap on its epoch) and open its attempt row.

        The attempt row is written in the same transaction as the claim, before any work
        starts: a claim either fully happens or leaves nothing behind.
        """
        claimed: list[Claim] = []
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
            claimed.append(Claim(task, resources, attempt_id,
                                  followed[0] if followed else None))
        fresh = [c for c in claimed if c.handle is None]
        if fresh:  # in the claim's transaction: a failed read undoes the claims too
            recorded = recorded_outputs(session, [d for c in fresh
                                                  for d in c.task.deps.values()])
            for claim in fresh:
                claim.recorded = {d: recorded[d] for d in claim.task.deps.values()
                                  if d in recorded}
        return claimed

    def _open_attempt(self, session: Any, task: FollowedTask) -> int:
        """The new attempt's row; it starts after the previous one was closed."""
        return self.leases.open_attempt(
            session, task.id, task.attempts, task.lease_epoch,
            str(self._paths.log_path(task.id, task.attempts)))

    def _previous_attempt(self, session: Any, task: FollowedTask,
                          ) -> tuple[OpenAttempt, bool] | None:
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

    def _reattach(self, session: Any, task: FollowedTask, previous: tuple[OpenAttempt, bool],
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
