"""What a coordinator knows: its tasks and their order, the work it runs, its notes.

The base of :class:`~cotrainctl.runners.coordinator.Coordinator`; the jobs of the loop build on
it (:mod:`~cotrainctl.runners.claiming`, :mod:`~cotrainctl.runners.launching`,
:mod:`~cotrainctl.runners.leases`, :mod:`~cotrainctl.runners.outcomes`).

Notes (:attr:`CoordinatorState.events`): a note repeated unchanged is shown once, then
``(same message N more times)`` when it changes or the run ends (a full disk would otherwise
print the same "will retry" line for every round of the loop).
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

from cotrainctl.runners.base import Runner
from cotrainctl.runners.coordinator_records import (
    MAX_BACKOFF_S,
    ActiveTask,
    FollowedTask,
    ResolvedLayout,
)
from cotrainctl.runners.process import coordinator_id
from cotrainctl.store.db import Store
from cotrainctl.store.models import TaskState
from cotrainctl.store.queries import dependencies, task_rows
from cotrainctl.store.writes import TaskLeases
from cotrainctl.workdir import read_progress

if TYPE_CHECKING:
    from cotrainctl.runners.coordinator import Coordinator

#: the coordinator's logger, whichever of its modules writes: operators raise it with
#: ``cotrainctl --log-level info|debug``: every note at info (task started, succeeded, will
#: retry, failed, lease lost, store unavailable), claims and leases at debug
log = logging.getLogger("cotrainctl.runners.coordinator")


class CoordinatorState:
    """The state of one coordinator; :class:`~cotrainctl.runners.coordinator.Coordinator`
    runs it."""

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
        self._paths = ResolvedLayout.of(store.layout)
        self.tasks: dict[str, FollowedTask] = {}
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
                self.tasks[row.id] = FollowedTask(**vars(row), deps=deps.get(row.id, {}))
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

