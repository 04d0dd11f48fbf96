"""Waiting on another execution's lock is never a failure; repeated notes are collapsed.

A worker that gives up waiting for the workdir's execution lock ends its attempt "busy": the
coordinator re-queues the task without counting a failure, so even ``retries: 0`` succeeds
once the lock is free. A note the coordinator repeats unchanged (a full disk: "will retry …
[Errno 28]" every round) is shown once, then ``(same message N more times)``.
"""

from __future__ import annotations

import fcntl
import os
import threading
from collections.abc import Iterator, Sequence
from pathlib import Path

import pytest
from sqlalchemy import select

from cotrainctl.errors import RunnerUnavailable
from cotrainctl.plan.builder import Plan
from cotrainctl.plan.spec import TaskSpec
from cotrainctl.runners.base import Handle, Phase, Runner, WorkItem, WorkState
from cotrainctl.runners.coordinator import Coordinator
from cotrainctl.runners.local import LocalProfile, LocalRunner
from cotrainctl.store.db import Store
from cotrainctl.store.models import AttemptModel, TaskModel, TaskState
from cotrainctl.store.queries import sweep_task_ids
from cotrainctl.store.writes import record_plan
from cotrainctl.tasks import execute as execute_module
from cotrainctl.tasks.base import Resources
from cotrainctl.tasks.execute import EXEC_LOCK, ExecLockBusyError, busy_tasks, execute


class ThreadRunner(Runner):
    """Runs each work item in a thread of this process, so a monkeypatched constant of
    ``tasks.execute`` applies (the local runner's workers are other processes)."""

    name = "threads"

    def __init__(self) -> None:
        self.states: dict[tuple[str, int], WorkState] = {}
        self.threads: list[threading.Thread] = []

    def capacity(self) -> Resources:
        return Resources(cpus=1, gpus=0)

    def submit(self, items: Sequence[WorkItem]) -> list[Handle]:
        for item in items:
            thread = threading.Thread(target=self._run, args=(item,), daemon=True)
            self.threads.append(thread)
            thread.start()
        return [Handle(item.task_id, item.attempt) for item in items]

    def _run(self, item: WorkItem) -> None:
        try:
            state = WorkState(Phase.SUCCEEDED, 0, summary=execute(item))
        except Exception as exc:  # what a worker answers
            state = WorkState(Phase.FAILED, 1, message=f"{exc.__class__.__name__}: {exc}")
        self.states[(item.task_id, item.attempt)] = state

    def poll(self, handles: Sequence[Handle]) -> list[WorkState]:
        return [self.states.get((h.task_id, h.attempt), WorkState(Phase.RUNNING))
                for h in handles]

    def cancel(self, handle: Handle) -> None:
        pass

    def close(self) -> None:
        for thread in self.threads:
            thread.join(timeout=60)


@pytest.fixture
def short_lock_wait(monkeypatch: pytest.MonkeyPatch) -> Iterator[None]:
    monkeypatch.setattr(execute_module, "EXEC_LOCK_WAIT_S", 0.2)
    # a thread of the test process must not change its thread settings (torch, BLAS)
    monkeypatch.setattr(execute_module, "_limit_threads", lambda cpus: None)
    yield


def _hold(lock: Path) -> int:
    """Take the exec lock with a file descriptor of our own (another execution)."""
    lock.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(lock, os.O_RDWR | os.O_CREAT, 0o644)
    fcntl.flock(fd, fcntl.LOCK_EX)
    return fd


def _ids(store: Store, plan: Plan) -> list[str]:
    sweep_id, _ = record_plan(store, plan)
    with store.session(readonly=True) as session:
        return sweep_task_ids(session, sweep_id)


def test_waiting_on_the_exec_lock_is_not_a_failure(store: Store, short_lock_wait: None) -> None:
    task = TaskSpec("steps", 1, {"steps": 1, "step_s": 0.0, "tag": "busy"}, {}, "busy")
    ids = _ids(store, Plan("busy", [], {task.id: task}))
    held = [_hold(store.layout.workdir(task.id) / EXEC_LOCK)]
    busy_seen = threading.Event()

    def release_after_first_busy(coordinator: Coordinator) -> None:
        # the lock is let go only once an attempt ended busy: no race with the wait
        if held and any(note.startswith("busy, will try again") for note in coordinator.events):
            busy_seen.set()
            os.close(held.pop())

    runner = ThreadRunner()
    try:
        coordinator = Coordinator(store, runner, ids, retries=0, backoff_s=0.05,
                                  on_change=release_after_first_busy)
        outcome = coordinator.run()
    finally:
        for fd in held:
            os.close(fd)
        runner.close()
    assert busy_seen.is_set()
    assert outcome.exit_code == 0, coordinator.events
    with store.session(readonly=True) as session:
        row = session.get(TaskModel, task.id)
        assert row is not None and row.state == TaskState.SUCCEEDED
        assert row.failures == 0
        attempts = list(session.scalars(select(AttemptModel.state).where(
            AttemptModel.task_id == task.id).order_by(AttemptModel.number)))
    assert attempts[0] == TaskState.INTERRUPTED and attempts[-1] == TaskState.SUCCEEDED
    assert TaskState.FAILED not in attempts
    assert (store.layout.artifact_dir("steps", task.id) / "out.json").exists()


def test_only_the_lock_wait_is_busy(tmp_path: Path, short_lock_wait: None) -> None:
    item = WorkItem(task_id="t1", kind="steps", params={"steps": 1, "step_s": 0.0}, inputs={},
                    workdir=str(tmp_path / "work" / "t1"),
                    artifact_dir=str(tmp_path / "artifacts" / "steps" / "t1"),
                    log_path=str(tmp_path / "t1.log"), resources=Resources())
    fd = _hold(Path(item.workdir) / EXEC_LOCK)
    try:
        with pytest.raises(ExecLockBusyError) as info:
            execute(item)
    finally:
        os.close(fd)
    assert busy_tasks(f"ExecLockBusyError: {info.value}") == ["t1"]
    assert busy_tasks("RuntimeError: planned failure on attempt 1") == []
    assert execute(item)["total"] == 1  # free again: it runs

    def task_times_out(*args: object) -> None:
        raise TimeoutError("a socket timed out")  # the task's own: a failure

    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(execute_module, "read_finished", lambda path: None)
        patch.setattr(execute_module, "build_context", task_times_out)
        with pytest.raises(TimeoutError):
            execute(item)


class FullDiskRunner(LocalRunner):
    """Refuses the first ``failures`` submissions as a runner on a full disk does."""

    def __init__(self, failures: int) -> None:
        super().__init__(LocalProfile(cpus=1, gpus=0))
        self.failures = failures

    def submit(self, items: Sequence[WorkItem]) -> list[Handle]:
        if self.failures > 0:
            self.failures -= 1
            raise RunnerUnavailable("[Errno 28] No space left on device")
        return super().submit(items)


def test_repeated_retry_notes_are_collapsed(store: Store) -> None:
    task = TaskSpec("steps", 1, {"steps": 1, "step_s": 0.0, "tag": "disk"}, {}, "disk")
    ids = _ids(store, Plan("disk", [], {task.id: task}))
    runner = FullDiskRunner(failures=6)
    try:
        coordinator = Coordinator(store, runner, ids, retries=0, backoff_s=0.01)
        assert coordinator.run().exit_code == 0
    finally:
        runner.close()
    retry = "runner unavailable, will retry: [Errno 28] No space left on device"
    assert coordinator.events.count(retry) == 1, coordinator.events
    assert any(note.startswith("started steps") for note in coordinator.events)
    # the count comes when the note changes or, as here, when the run ends
    assert coordinator.events[-1] == f"(same message 5 more times: {retry})"


def test_notes_collapse_per_channel_and_flush_when_they_change(store: Store) -> None:
    coordinator = Coordinator(store, LocalRunner(LocalProfile(cpus=1, gpus=0)), [])
    note = coordinator._note
    error = "will retry steps aaaa a (OSError: [Errno 28] No space left on device)"
    for _ in range(4):  # a task started and failing the same way, again and again
        note("started steps aaaa a")
        note(error, key="task:aaaa")
    note("started steps aaaa a")
    note("FAILED steps aaaa a (OSError: [Errno 28] No space left on device)", key="task:aaaa")
    note("x")
    note("x")
    note("x")
    note("y")
    note("z", key="other")
    note("z", key="other")
    coordinator._flush_notes()
    assert coordinator.events == [
        "started steps aaaa a", error,
        "started steps aaaa a", "started steps aaaa a", "started steps aaaa a",
        "started steps aaaa a",
        f"(same message 3 more times: {error})",
        "FAILED steps aaaa a (OSError: [Errno 28] No space left on device)",
        "x", "(same message 2 more times)", "y", "z", "(same message 1 more time)"]
