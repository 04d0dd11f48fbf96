"""The runner contract: ``submit(work) → handle``, ``poll(handles) → states``, ``cancel(handle)``.

A runner executes :class:`WorkItem` s somewhere (local worker processes, Slurm jobs) by calling
:func:`cotrainctl.tasks.execute.execute` on them, and reports how each one ended. It never
writes the store: the coordinator does, from the :class:`WorkState` s that ``poll`` returns and
from the task's ``events.jsonl``.

Every runner must pass the conformance suite in ``cotrainctl/testing/conformance/runner.py``.
"""

from __future__ import annotations

import enum
import time
from abc import ABC, abstractmethod
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from cotrainctl.tasks.base import Resources
from cotrainctl.tasks.execute import WorkItem  # noqa: F401  (re-exported)


class Phase(str, enum.Enum):
    QUEUED = "queued"
    RUNNING = "running"
    SUCCEEDED = "succeeded"
    FAILED = "failed"
    CANCELLED = "cancelled"
    LOST = "lost"  # the runner no longer knows the work (killed worker, vanished job)


FINISHED = {Phase.SUCCEEDED, Phase.FAILED, Phase.CANCELLED, Phase.LOST}


@dataclass
class Handle:
    """A runner's reference to submitted work; ``external_id`` is stored (e.g. a Slurm job id)."""

    task_id: str
    attempt: int
    external_id: str = ""
    data: dict[str, Any] = field(default_factory=dict)


@dataclass
class WorkState:
    """How submitted work stands. ``summary`` is the TaskResult summary on success."""

    phase: Phase
    exit_code: int | None = None
    message: str = ""
    summary: dict[str, Any] | None = None
    external_state: str = ""


class Runner(ABC):
    """Base of every runner. Implementations must be safe to call from one coordinator thread."""

    #: free-form description shown by ``cotrainctl status``
    name: str = "runner"
    #: variables every task's process gets on top of the coordinator's environment: execution
    #: settings that are no part of a task's identity (the experiment trackers of
    #: ``cotrainctl run --tracker`` and the sweep's name); see :meth:`set_task_env`
    task_env: Mapping[str, str] = {}

    def set_task_env(self, env: Mapping[str, str]) -> None:
        """Set :attr:`task_env` for the work submitted from now on."""
        self.task_env = dict(env)

    @abstractmethod
    def capacity(self) -> Resources:
        """Total resources this runner can use at once (a large number for clusters)."""

    @abstractmethod
    def submit(self, items: Sequence[WorkItem]) -> list[Handle]:
        """Start the items (may batch them, e.g. as a job array). Returns one handle each."""

    @abstractmethod
    def poll(self, handles: Sequence[Handle]) -> list[WorkState]:
        """The state of each handle, in order. Finished work keeps reporting its final state."""

    @abstractmethod
    def cancel(self, handle: Handle) -> None:
        """Stop the work; a later poll reports CANCELLED (or SUCCEEDED if it won the race)."""

    def wait(self, timeout: float) -> None:
        """Block until some work may have changed state, at most ``timeout`` seconds.

        The coordinator calls this between idle polls; a runner that can tell when work
        finishes (the local runner's worker pipes) returns as soon as it does.
        """
        time.sleep(timeout)

    def reattach(self, handle: Handle) -> bool:
        """Whether work submitted by an earlier coordinator can still be followed."""
        return False

    def can_run(self, resources: Resources) -> str | None:
        """None if the request fits this runner, else a message saying why not."""
        cap = self.capacity()
        if resources.cpus > cap.cpus:
            return f"asks for {resources.cpus} cpus, runner has {cap.cpus}"
        if resources.gpus > cap.gpus:
            return f"asks for {resources.gpus} gpus, runner has {cap.gpus}"
        return None

    def close(self) -> None:  # noqa: B027 - optional hook, most runners hold nothing
        """Release the runner's own resources (worker processes, threads)."""
