"""The coordinator: dependencies, retries, failures, and every kind of interruption."""

from __future__ import annotations

import json
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

from sqlalchemy import func, select

from cotrainctl.plan.builder import Cell, Plan
from cotrainctl.plan.spec import TaskSpec
from cotrainctl.runners.coordinator import Coordinator
from cotrainctl.runners.local import LocalProfile, LocalRunner
from cotrainctl.store.db import Store
from cotrainctl.store.models import AttemptModel, MetricModel, TaskModel, TaskState, TrialModel
from cotrainctl.store.writes import record_plan
from tests.coordinator_main import make_plan
from tests.reliability.helpers import run_plan

REPO = Path(__file__).resolve().parents[2]


def states(store: Store) -> dict[str, str]:
    with store.session(readonly=True) as session:
        return dict(session.execute(select(TaskModel.label, TaskModel.state)).all())


def test_dag_runs_in_order_and_records_results(store: Store) -> None:
    a = TaskSpec("steps", 1, {"steps": 2, "step_s": 0.01, "tag": "a"}, {}, "a")
    b = TaskSpec("steps", 1, {"steps": 3, "step_s": 0.01, "tag": "b"}, {"x": a.id}, "b")
    plan = Plan("dag", [Cell(0, None, {"b": b.id})], {a.id: a, b.id: b})
    _, code = run_plan(store, plan)
    assert code == 0
    with store.session(readonly=True) as session:
        task_b = session.get(TaskModel, b.id)
        assert task_b is not None and task_b.state == TaskState.SUCCEEDED
        assert task_b.summary is not None and task_b.summary["total"] == 5  # 3 + a's 2
        metrics = session.scalars(select(MetricModel.value).where(MetricModel.task_id == b.id)
                                  .order_by(MetricModel.step)).all()
        assert metrics == [1.5, 3.0, 4.5]
        assert session.scalar(select(func.count()).select_from(TrialModel)) == 2
    artifact = store.layout.artifact_dir("steps", b.id) / "out.json"
    assert json.loads(artifact.read_text())["total"] == 5


def test_retry_with_backoff_then_success(store: Store) -> None:
    flaky = TaskSpec("steps", 1, {"steps": 2, "step_s": 0.01, "fail_attempts": 2}, {}, "flaky")
    _, code = run_plan(store, Plan("retry", [], {flaky.id: flaky}), retries=2)
    assert code == 0
    with store.session(readonly=True) as session:
        attempts = session.scalars(select(AttemptModel).where(AttemptModel.task_id == flaky.id)
                                   .order_by(AttemptModel.number)).all()
        assert [a.state for a in attempts] == ["failed", "failed", "succeeded"]
        assert "planned failure on attempt 1" in (attempts[0].log_tail or "")
        # backoff: each retry starts after the previous attempt ended plus a growing delay
        assert attempts[2].started_at - attempts[1].ended_at >= 0.1 - 1e-3


def test_failure_after_retries_keeps_log_tail_and_blocks_dependents(store: Store) -> None:
    bad = TaskSpec("steps", 1, {"steps": 5, "step_s": 0.0, "fail_attempts": 9}, {}, "bad")
    after = TaskSpec("steps", 1, {"steps": 1, "tag": "after"}, {"x": bad.id}, "after")
    _, code = run_plan(store, Plan("fail", [], {bad.id: bad, after.id: after}), retries=1)
    assert code == 1
    assert states(store) == {"bad": "failed", "after": "pending"}
    with store.session(readonly=True) as session:
        task = session.get(TaskModel, bad.id)
        assert task is not None and task.attempts == 2
        assert "planned failure on attempt 2" in (task.error or "")


def test_worker_killed_mid_task_is_retried(store: Store) -> None:
    task = TaskSpec("steps", 1, {"steps": 30, "step_s": 0.05}, {}, "victim")
    runner = LocalRunner(LocalProfile(cpus=2, gpus=0))
    killed: list[int] = []

    def kill_once(coordinator: Coordinator) -> None:
        counter = store.layout.workdir(task.id) / "count"
        if not killed and task.id in coordinator.active and counter.exists():
            killed.append(runner.kill_worker(task.id, 1))

    _, code = run_plan(store, Plan("kill", [], {task.id: task}), runner=runner,
                       on_change=kill_once)
    assert code == 0 and killed
    with store.session(readonly=True) as session:
        attempts = session.scalars(select(AttemptModel.state).where(
            AttemptModel.task_id == task.id).order_by(AttemptModel.number)).all()
    assert attempts == ["failed", "succeeded"]
    executed = (store.layout.workdir(task.id) / "executed_steps").read_text().split()
    assert executed == [str(i) for i in range(1, 31)]  # resumed, nothing redone


def _coordinator(store_dir: Path, n: int, steps: int, step_s: float,
                 lease_s: float = 60.0) -> subprocess.Popen[str]:
    env = {**os.environ, "COTRAINCTL_PLUGINS": "cotrainctl.testing.kinds", "PYTHONPATH": str(REPO)}
    return subprocess.Popen([sys.executable, "-m", "tests.coordinator_main", str(store_dir),
                             str(n), str(steps), str(step_s), str(lease_s)], cwd=REPO, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def _wait_started(store_dir: Path, at_least: int = 1, timeout: float = 60.0) -> None:
    deadline = time.time() + timeout
    while time.time() < deadline:
        work = store_dir / "work"
        if work.exists() and sum(1 for p in work.glob("*/count")) >= at_least:
            return
        time.sleep(0.1)
    raise AssertionError("no task started")


def _check_all_done_once(store_dir: Path, n: int, steps: int, step_s: float) -> None:
    store = Store.open(store_dir)
    plan = make_plan(n, steps, step_s)
    with store.session(readonly=True) as session:
        rows = session.execute(select(TaskModel.id, TaskModel.state)).all()
        assert {state for _, state in rows} == {TaskState.SUCCEEDED}
        for task_id, _ in rows:
            succeeded = session.scalar(select(func.count()).where(
                AttemptModel.task_id == task_id, AttemptModel.state == TaskState.SUCCEEDED))
            assert succeeded == 1
    final = next(t for t in plan.tasks.values() if t.label == "final")
    out = json.loads((store.layout.artifact_dir("steps", final.id) / "out.json").read_text())
    assert out["total"] == 1 + n * steps  # every leaf's result reached the final task
    for leaf in (t for t in plan.tasks.values() if t.label != "final"):
        executed = (store.layout.workdir(leaf.id) / "executed_steps").read_text().split()
        assert sorted(set(executed), key=int) == [str(i) for i in range(1, steps + 1)]
        assert len(executed) <= steps + 1  # at most the step in flight is redone


def test_ctrl_c_marks_interrupted_and_rerun_resumes(tmp_path: Path) -> None:
    store_dir = tmp_path / "store"
    proc = _coordinator(store_dir, 4, 20, 0.05)
    _wait_started(store_dir, 2)
    proc.send_signal(signal.SIGINT)
    output = proc.communicate(timeout=120)[0]
    assert proc.returncode == 130, output
    store = Store.open(store_dir)
    with store.session(readonly=True) as session:
        interrupted = session.scalar(select(func.count()).where(
            TaskModel.state == TaskState.INTERRUPTED))
        assert interrupted and interrupted >= 1
        assert session.scalar(select(func.count()).where(
            TaskModel.state == TaskState.RUNNING)) == 0
    again = _coordinator(store_dir, 4, 20, 0.05)
    output = again.communicate(timeout=240)[0]
    assert again.returncode == 0, output
    _check_all_done_once(store_dir, 4, 20, 0.05)


def test_kill_9_of_coordinator_then_restart(tmp_path: Path) -> None:
    store_dir = tmp_path / "store"
    proc = _coordinator(store_dir, 5, 15, 0.05)
    _wait_started(store_dir, 1)
    time.sleep(random.uniform(0.0, 1.5))
    proc.kill()  # SIGKILL: no cleanup, leases stay behind
    proc.wait(timeout=30)
    again = _coordinator(store_dir, 5, 15, 0.05)  # same host, dead owner: reclaimed at once
    output = again.communicate(timeout=180)[0]
    assert again.returncode == 0, output
    _check_all_done_once(store_dir, 5, 15, 0.05)


def test_two_coordinators_share_one_store(tmp_path: Path) -> None:
    store_dir = tmp_path / "store"
    Store.open(store_dir).dispose()  # create the schema once, before the race
    first = _coordinator(store_dir, 8, 6, 0.03)
    second = _coordinator(store_dir, 8, 6, 0.03)
    out_a = first.communicate(timeout=180)[0]
    out_b = second.communicate(timeout=180)[0]
    assert first.returncode == 0 and second.returncode == 0, out_a + out_b
    assert "locked" not in out_a + out_b
    _check_all_done_once(store_dir, 8, 6, 0.03)
    store = Store.open(store_dir)
    with store.session(readonly=True) as session:
        spans: dict[str, list[tuple[float, float]]] = {}
        for attempt in session.scalars(select(AttemptModel)):
            spans.setdefault(attempt.task_id, []).append((attempt.started_at,
                                                          attempt.ended_at or 0.0))
        coordinators = set(session.scalars(select(AttemptModel.coordinator)))
    for intervals in spans.values():  # never two attempts of one task at once
        intervals.sort()
        assert all(b[0] >= a[1] for a, b in zip(intervals, intervals[1:], strict=False))
    assert len(coordinators) == 2  # both did work


def test_tasks_heading_longer_chains_start_first(store: Store) -> None:
    # given in the order train1, eval1, train2, eval2: on one slot both trainings go first
    def spec(tag: str, inputs: dict[str, str]) -> TaskSpec:
        return TaskSpec("steps", 1, {"steps": 1, "step_s": 0.0, "tag": tag}, inputs, tag)

    train1, train2 = spec("train1", {}), spec("train2", {})
    eval1, eval2 = spec("eval1", {"p": train1.id}), spec("eval2", {"p": train2.id})
    order = [train1, eval1, train2, eval2]
    plan = Plan("order", [Cell(0, None, {"eval": eval1.id}), Cell(1, None, {"eval": eval2.id})],
                {t.id: t for t in order})
    record_plan(store, plan)
    runner = LocalRunner(LocalProfile(cpus=1, gpus=0))
    try:
        outcome = Coordinator(store, runner, [t.id for t in order], backoff_s=0.05).run()
    finally:
        runner.close()
    assert outcome.exit_code == 0
    with store.session(readonly=True) as session:
        started = session.execute(select(TaskModel.label).join(
            AttemptModel, AttemptModel.task_id == TaskModel.id).order_by(
            AttemptModel.started_at)).scalars().all()
    assert started == ["train1", "train2", "eval1", "eval2"]
