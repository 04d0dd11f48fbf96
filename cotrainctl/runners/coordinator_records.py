"""The values the coordinator keeps about its tasks: each task as it follows it, the work it
runs, a claim won this round, how a run ended, and the store's folders resolved once."""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

from cotrainctl.errors import EXIT_STORE_UNAVAILABLE
from cotrainctl.runners.base import Handle
from cotrainctl.store.db import StoreLayout, TaskPaths
from cotrainctl.store.models import TaskState
from cotrainctl.store.queries import RecordedOutputs, TaskRow
from cotrainctl.tasks.base import Resources

LOG_TAIL_LINES = 30
#: a task that finds a corrupt input this often in one run fails instead (a file system
#: that keeps losing files would otherwise re-make the input forever)
MAX_REMAKES = 3
#: the longest a failed task waits for its retry, whatever the backoff and the failures (a
#: recipe caps retry_backoff_s too; a library caller may pass any number)
MAX_BACKOFF_S = 86_400.0


@dataclass
class FollowedTask(TaskRow):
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
class Claim:
    task: FollowedTask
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
class ResolvedLayout(TaskPaths):
    """The store's artifact, work and log folders, resolved once: a path per task is then a
    join, not a ``realpath`` (four per task would be a third of the scheduler's own time)."""

    artifacts: Path
    work: Path
    logs: Path

    @classmethod
    def of(cls, layout: StoreLayout) -> ResolvedLayout:
        return cls(layout.artifacts.resolve(), layout.work.resolve(), layout.logs.resolve())

