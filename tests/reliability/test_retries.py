"""Faults 6 and 7: retrying after a failure, and what counts against the retry budget.

``retry`` gives a fresh budget but attempt numbers go on (the next attempt never collides with
a recorded one, and nothing is left ``running``); interruptions are not failures.
"""

from __future__ import annotations

import sqlite3
from pathlib import Path

from alembic import command
from sqlalchemy import select

from cotrainctl.plan.builder import Plan
from cotrainctl.plan.spec import TaskSpec
from cotrainctl.runners.coordinator import Coordinator
from cotrainctl.runners.local import LocalProfile, LocalRunner
from cotrainctl.store.db import Store
from cotrainctl.store.models import AttemptModel, TaskModel, TaskState
from cotrainctl.store.writes import record_plan, reset_for_retry
from tests.reliability.helpers import run_plan


def _attempts(store: Store, task_id: str) -> list[tuple[int, str]]:
    with store.session(readonly=True) as session:
        return [tuple(r) for r in session.execute(  # type: ignore[misc]
            select(AttemptModel.number, AttemptModel.state)
            .where(AttemptModel.task_id == task_id).order_by(AttemptModel.number))]


def _task(store: Store, task_id: str) -> TaskModel:
    with store.session(readonly=True) as session:
        task = session.get(TaskModel, task_id)
    assert task is not None
    return task


def test_retry_then_run_continues_the_attempt_numbers(store: Store) -> None:
    flaky = TaskSpec("steps", 1, {"steps": 2, "step_s": 0.0, "fail_attempts": 1}, {}, "flaky")
    plan = Plan("retry-run", [], {flaky.id: flaky})
    assert run_plan(store, plan, retries=0)[1] == 1
    assert _task(store, flaky.id).state == TaskState.FAILED
    with store.session() as session:
        assert reset_for_retry(session, [flaky.id]) == 1
    assert run_plan(store, plan, retries=0)[1] == 0
    assert _attempts(store, flaky.id) == [(1, "failed"), (2, "succeeded")]
    task = _task(store, flaky.id)
    assert task.state == TaskState.SUCCEEDED and task.attempts == 2 and task.failures == 0


def test_interruptions_do_not_use_up_the_retry_budget(store: Store) -> None:
    # attempts 1-3 are interrupted (Ctrl-C), attempt 4 fails on its own, attempt 5 succeeds
    task = TaskSpec("steps", 1, {"steps": 3, "step_s": 0.05, "fail_attempts": 4}, {}, "task")
    plan = Plan("budget", [], {task.id: task})
    record_plan(store, plan)

    def interrupt(c: Coordinator) -> None:
        if task.id in c.active:
            raise KeyboardInterrupt

    for _ in range(3):
        runner = LocalRunner(LocalProfile(cpus=1, gpus=0))
        try:
            outcome = Coordinator(store, runner, [task.id], retries=1, backoff_s=0.05,
                                  on_change=interrupt).run()
        finally:
            runner.close()
        assert outcome.interrupted
        assert _task(store, task.id).state == TaskState.INTERRUPTED
    assert run_plan(store, plan, retries=1)[1] == 0
    assert _attempts(store, task.id) == [(1, "interrupted"), (2, "interrupted"),
                                        (3, "interrupted"), (4, "failed"), (5, "succeeded")]
    assert _task(store, task.id).failures == 1


def test_store_of_the_first_schema_upgrades_and_retried_tasks_run(tmp_path: Path) -> None:
    store_dir = tmp_path / "store"
    old = Store.open(store_dir, check=False)
    cfg = old._alembic_config()
    with old.engine.begin() as conn:
        cfg.attributes["connection"] = conn
        command.upgrade(cfg, "0001")
    old.dispose()
    flaky = TaskSpec("steps", 1, {"steps": 1, "step_s": 0.0, "fail_attempts": 2}, {}, "old")
    with sqlite3.connect(store_dir / "cotrain.db") as db:  # retried by the old cotrainctl
        db.execute("INSERT INTO tasks (id, kind, version, params, label, state, attempts, "
                   "retry_after, lease_expires, events_offset, created_at, updated_at) VALUES "
                   "(?, 'steps', 1, ?, 'old', 'ready', 0, 0, 0, 0, 0, 0)",
                   (flaky.id, flaky.params_json))
        for number in (1, 2):
            db.execute("INSERT INTO attempts (task_id, number, coordinator, host, runner, "
                       "state, started_at, ended_at, log_path) VALUES "
                       "(?, ?, 'c', 'h', 'local', 'failed', 0, 0, '')", (flaky.id, number))
    upgraded = Store.open(store_dir, check=False)
    upgraded.upgrade()
    assert upgraded.current_revision() == upgraded._head()
    task = _task(upgraded, flaky.id)
    assert (task.attempts, task.failures, task.lease_epoch) == (2, 0, 0)
    assert run_plan(upgraded, Plan("old", [], {flaky.id: flaky}), retries=0)[1] == 0
    assert _attempts(upgraded, flaky.id) == [(1, "failed"), (2, "failed"), (3, "succeeded")]
    upgraded.dispose()
