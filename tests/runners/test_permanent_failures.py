"""Permanent failures (bad configuration, a missing input) fail at once; transient ones retry."""

from __future__ import annotations

from pathlib import Path

import pytest
from sqlalchemy import select

from cotrainctl.errors import PermanentTaskError, is_permanent, permanent_line, permanent_tasks
from cotrainctl.plan.builder import Plan
from cotrainctl.plan.spec import TaskSpec
from cotrainctl.runners.coordinator import failure_class
from cotrainctl.store.db import Store
from cotrainctl.store.models import AttemptModel, TaskModel, TaskState
from cotrainctl.tasks.execute import CorruptInputError, ExecLockBusyError, permanent_reason
from tests.reliability.helpers import run_plan
from tests.runners import failing_kinds


@pytest.fixture(autouse=True)
def _fails_kind(monkeypatch: pytest.MonkeyPatch) -> None:
    """Workers started by the runner import the ``fails`` kind too."""
    import os

    plugins = os.environ.get("COTRAINCTL_PLUGINS", "")
    monkeypatch.setenv("COTRAINCTL_PLUGINS", f"{plugins},{failing_kinds.MODULE}".strip(","))


def attempts(store: Store, task_id: str) -> list[AttemptModel]:
    with store.session(readonly=True) as session:
        return list(session.scalars(select(AttemptModel).where(AttemptModel.task_id == task_id)
                                    .order_by(AttemptModel.number)))


def task(store: Store, task_id: str) -> TaskModel:
    with store.session(readonly=True) as session:
        row = session.get(TaskModel, task_id)
        assert row is not None
        session.expunge(row)
        return row


@pytest.mark.parametrize("how", ["permanent", "usage", "task", "missing_file"])
def test_permanent_failure_is_attempted_once_and_marked(store: Store, how: str) -> None:
    bad = TaskSpec("fails", 1, {"how": how}, {}, f"bad {how}")
    after = TaskSpec("steps", 1, {"steps": 1, "step_s": 0.0}, {"x": bad.id}, "after")
    _, code = run_plan(store, Plan("perm", [], {bad.id: bad, after.id: after}), retries=3)
    assert code == 1
    row = task(store, bad.id)
    assert row.state == TaskState.FAILED and row.attempts == 1 and row.failures == 1
    assert is_permanent(row.error), row.error
    assert [a.state for a in attempts(store, bad.id)] == ["failed"]
    assert task(store, after.id).state == TaskState.PENDING


def test_execute_marks_params_the_kind_refuses(tmp_path: Path) -> None:
    from cotrainctl.tasks.base import Resources
    from cotrainctl.tasks.execute import WorkItem, execute

    item = WorkItem(task_id="t1", kind="steps", params={"steps": "many"}, inputs={},
                    workdir=str(tmp_path / "w"), artifact_dir=str(tmp_path / "a"),
                    log_path=str(tmp_path / "log"), resources=Resources())
    with pytest.raises(PermanentTaskError) as info:
        execute(item)
    assert permanent_tasks(str(info.value)) == ["t1"]
    assert "params refused by kind 'steps'" in str(info.value)
    assert str(info.value).startswith("ValidationError: 1 validation error")


@pytest.mark.parametrize("how", ["transient", "io", "io_wrapped"])
def test_transient_failure_keeps_its_retries(store: Store, how: str) -> None:
    flaky = TaskSpec("fails", 1, {"how": how, "attempts": 2}, {}, f"flaky {how}")
    _, code = run_plan(store, Plan("flaky", [], {flaky.id: flaky}), retries=2)
    assert code == 0
    assert [a.state for a in attempts(store, flaky.id)] == ["failed", "failed", "succeeded"]
    bad = TaskSpec("fails", 1, {"how": how}, {}, f"always {how}")
    _, code = run_plan(store, Plan("flaky", [], {bad.id: bad}), retries=1)
    row = task(store, bad.id)
    assert code == 1 and row.attempts == 2 and not is_permanent(row.error)


def test_status_marks_a_permanent_failure(store: Store) -> None:
    from cotrainctl.cli.status import failed_title
    from cotrainctl.store.queries import find_sweep, sweep_status

    bad = TaskSpec("fails", 1, {"how": "usage"}, {}, "bad")
    flaky = TaskSpec("fails", 1, {"how": "transient"}, {}, "flaky")
    run_plan(store, Plan("marks", [], {bad.id: bad, flaky.id: flaky}), retries=1)
    with store.session(readonly=True) as session:
        status = sweep_status(session, find_sweep(session, "marks"))
    titles = {t.label: failed_title(t).plain for t in status.failed}
    assert "permanent: not retried" in titles["bad"]
    assert "permanent" not in titles["flaky"]


# -- the classification, without a runner ---------------------------------------------------
def _raised(exc: BaseException) -> BaseException:
    try:
        raise exc
    except BaseException as caught:
        return caught


def test_permanent_reason(tmp_path: Path) -> None:
    from pydantic import BaseModel, ValidationError

    class M(BaseModel):
        n: int

    try:
        M.model_validate({"n": "x"})
    except ValidationError as exc:
        assert permanent_reason(exc) is not None
    assert permanent_reason(FileNotFoundError(2, "no such file", "/elsewhere/x")) == \
        "missing file /elsewhere/x"
    # a task's own file may vanish after a crash: made again on a retry
    assert permanent_reason(FileNotFoundError(2, "gone", str(tmp_path / "w" / "count")),
                            tmp_path / "w") is None
    assert permanent_reason(OSError(28, "No space left on device")) is None
    assert permanent_reason(TimeoutError("slow")) is None
    assert permanent_reason(MemoryError()) is None
    assert permanent_reason(RuntimeError("CUDA error: an illegal memory access")) is None
    assert permanent_reason(CorruptInputError("data", "abc", ["x: size"])) is None
    assert permanent_reason(ExecLockBusyError("abc", 1.0)) is None
    assert permanent_reason(PermanentTaskError("no", reason="bad configuration")) == \
        "bad configuration"


def test_failure_class_reads_the_mark() -> None:
    message = f"PermanentTaskError: DatasetError: x\n{permanent_line('abc123', 'bad input')}"
    assert permanent_tasks(message) == ["abc123"]
    assert failure_class("abc123", message) == "bad input"
    assert failure_class("other", message) is None
    assert failure_class("abc123", "worker process 7 died (exit code -9)") is None
    assert failure_class("abc123", "x", corrupt=["def456"]) is not None
