"""Failed tasks of a plan a corrected recipe replaced: not the sweep's failures; gc removes them."""

from __future__ import annotations

from sqlalchemy import select

from cotrainctl.plan.builder import Cell, Plan
from cotrainctl.plan.spec import TaskSpec
from cotrainctl.store.db import Store
from cotrainctl.store.gc import REASON_SUPERSEDED, apply_gc, plan_gc, superseded_tasks
from cotrainctl.store.models import TaskModel, TaskState
from cotrainctl.store.queries import find_sweep, sweep_status
from tests.reliability.helpers import run_plan


def test_superseded_failures_are_not_the_sweeps_and_gc_removes_them(store: Store) -> None:
    data = TaskSpec("steps", 1, {"steps": 1, "step_s": 0.0, "tag": "data"}, {}, "data")
    bad = TaskSpec("steps", 1, {"steps": 5, "step_s": 0.0, "fail_attempts": 9}, {"x": data.id},
                   "bad eval")
    behind = TaskSpec("steps", 1, {"steps": 1, "tag": "behind"}, {"x": bad.id}, "behind")
    first = Plan("sw", [Cell(0, None, {"data": data.id, "eval": bad.id})],
                 {t.id: t for t in (data, bad, behind)})
    _, code = run_plan(store, first, retries=0)
    assert code == 1
    with store.session(readonly=True) as session:
        assert [t.label for t in sweep_status(session, find_sweep(session, "sw")).failed] == \
            ["bad eval"]
    # the recipe is corrected and run again: a new plan, the data task shared
    good = TaskSpec("steps", 1, {"steps": 1, "step_s": 0.0, "tag": "good"}, {"x": data.id},
                    "good eval")
    second = Plan("sw", [Cell(0, None, {"data": data.id, "eval": good.id})],
                  {t.id: t for t in (data, good)})
    _, code = run_plan(store, second)
    assert code == 0
    with store.session(readonly=True) as session:
        status = sweep_status(session, find_sweep(session, "sw"))
        assert status.failed == [] and TaskState.FAILED not in status.totals()
        assert superseded_tasks(session) == {bad.id: ("steps", TaskState.FAILED),
                                             behind.id: ("steps", TaskState.PENDING)}
        plan = plan_gc(session, store.layout)
    assert {i.task_id for i in plan.items if i.reason == REASON_SUPERSEDED} == {bad.id, behind.id}
    assert store.layout.workdir(bad.id).exists()
    result = apply_gc(store, plan)
    assert not result.skipped
    assert not store.layout.workdir(bad.id).exists()
    with store.session(readonly=True) as session:
        left = set(session.scalars(select(TaskModel.label)))
        assert left == {"data", "good eval"}
        assert superseded_tasks(session) == {}


def test_a_task_another_sweep_plans_is_not_superseded(store: Store) -> None:
    bad = TaskSpec("steps", 1, {"steps": 5, "step_s": 0.0, "fail_attempts": 9}, {}, "bad")
    run_plan(store, Plan("a", [], {bad.id: bad}), retries=0)
    run_plan(store, Plan("b", [], {bad.id: bad}), retries=0)
    other = TaskSpec("steps", 1, {"steps": 1, "step_s": 0.0}, {}, "other")
    run_plan(store, Plan("a", [], {other.id: other}))  # a no longer plans it; b still does
    with store.session(readonly=True) as session:
        assert superseded_tasks(session) == {}
        assert [t.label for t in sweep_status(session, find_sweep(session, "b")).failed] == ["bad"]
