"""Worker faults the local runner must survive: an idle worker that died, a task past its time
limit, a task whose heartbeat stopped."""

from __future__ import annotations

import os
import signal
from pathlib import Path

from sqlalchemy import select

from cotrainctl.plan.builder import Plan
from cotrainctl.plan.spec import TaskSpec
from cotrainctl.runners.base import Phase
from cotrainctl.runners.local import LocalProfile, LocalRunner
from cotrainctl.store.db import Store
from cotrainctl.store.models import AttemptModel, TaskModel
from cotrainctl.tasks.base import Resources
from cotrainctl.testing.conformance.runner import make_item, wait_all
from tests.reliability.helpers import run_plan


def _kill_idle_workers(runner: LocalRunner) -> list[int]:
    pids = [worker.proc.pid for worker in runner._idle]
    for pid in pids:
        os.kill(pid, signal.SIGKILL)
    for worker in runner._idle:
        worker.proc.wait()
    return pids


def test_an_idle_worker_that_died_is_replaced_before_it_gets_work(tmp_path: Path) -> None:
    runner = LocalRunner(LocalProfile(cpus=2, gpus=0))
    try:
        runner.warm_up(2)
        dead = _kill_idle_workers(runner)
        items = [make_item(tmp_path, f"after{i}", params={"steps": 2, "step_s": 0.01})
                 for i in range(2)]
        handles = runner.submit(items)
        assert not {int(h.external_id or 0) for h in handles} & set(dead)
        states = wait_all(runner, handles)
        assert [s.phase for s in states] == [Phase.SUCCEEDED] * 2
        assert runner.replaced_workers == 2
    finally:
        runner.close()


def test_a_sweep_goes_on_when_its_idle_workers_are_killed(store: Store) -> None:
    tasks = [TaskSpec("steps", 1, {"steps": 2, "step_s": 0.01, "tag": str(i)}, {}, f"t{i}")
             for i in range(4)]
    runner = LocalRunner(LocalProfile(cpus=1, gpus=0))
    killed: list[int] = []

    def kill_idle(coordinator) -> None:  # type: ignore[no-untyped-def]
        if runner._idle and len(killed) < 3:
            killed.extend(_kill_idle_workers(runner))

    _, code = run_plan(store, Plan("idle-deaths", [], {t.id: t for t in tasks}), runner=runner,
                       on_change=kill_idle)
    assert code == 0 and killed
    with store.session(readonly=True) as session:
        assert set(session.scalars(select(TaskModel.state))) == {"succeeded"}
        assert set(session.scalars(select(AttemptModel.state))) == {"succeeded"}  # none lost


def test_a_task_past_its_time_limit_is_stopped_and_failed(tmp_path: Path) -> None:
    # time_min 1 × factor 0.02 = a 1.2 s limit for a task that needs 10 s
    runner = LocalRunner(LocalProfile(cpus=1, gpus=0, time_limit_factor=0.02))
    try:
        item = make_item(tmp_path, "slow", params={"steps": 200, "step_s": 0.05},
                         resources=Resources(time_min=1))
        [state] = wait_all(runner, runner.submit([item]), timeout=30)
        assert state.phase == Phase.FAILED
        assert "exceeded its time limit" in state.message and "time_min" in state.message
        done = int((Path(item.workdir) / "count").read_text())
        assert 5 < done < 200  # it ran, then was stopped long before the end
    finally:
        runner.close()


def test_a_task_whose_heartbeat_stops_is_stopped_and_failed(tmp_path: Path) -> None:
    # one step takes 20 s, so the first heartbeat never comes within stall_min = 1.2 s
    runner = LocalRunner(LocalProfile(cpus=1, gpus=0, stall_min=0.02))
    try:
        item = make_item(tmp_path, "stuck", params={"steps": 2, "step_s": 20.0})
        [state] = wait_all(runner, runner.submit([item]), timeout=30)
        assert state.phase == Phase.FAILED
        assert state.message.startswith("stalled: no heartbeat for")
    finally:
        runner.close()


def test_a_task_with_a_steady_heartbeat_is_left_alone(tmp_path: Path) -> None:
    runner = LocalRunner(LocalProfile(cpus=1, gpus=0, stall_min=0.02))
    try:
        item = make_item(tmp_path, "steady", params={"steps": 12, "step_s": 0.25})
        [state] = wait_all(runner, runner.submit([item]), timeout=30)
        assert state.phase == Phase.SUCCEEDED, state
    finally:
        runner.close()
