"""Fault 1 and 3: one execution of a task at a time, whatever happens to its coordinator.

A coordinator whose lease was taken over (it was paused past the lease) learns it at its next
write, stops its worker and writes neither the task nor the new owner's attempt; a superseded
worker stops itself and never publishes; a coordinator that is pid 1 keeps its workers.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import time
from pathlib import Path

import pytest
from sqlalchemy import func, insert, select, update

from cotrainctl.plan.builder import Plan
from cotrainctl.plan.spec import TaskSpec
from cotrainctl.runners.coordinator import Coordinator
from cotrainctl.runners.local import LocalProfile, LocalRunner
from cotrainctl.runners.worker import parent_gone
from cotrainctl.store.db import Store
from cotrainctl.store.models import AttemptModel, TaskModel, TaskState
from cotrainctl.store.writes import record_plan
from cotrainctl.tasks.execute import SupersededError, execute, write_fence
from cotrainctl.testing.conformance.runner import make_item
from tests.reliability.helpers import (
    assert_done_once,
    assert_never_twice_at_once,
    coordinator,
    traces,
    wait_for,
)

OTHER = "elsewhere:4242:othernonce"


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:  # a zombie is dead too
        return Path(f"/proc/{pid}/stat").read_text().split()[2] != "Z"
    except OSError:
        return False


def test_lost_lease_stops_the_worker_and_leaves_the_new_owner_alone(store: Store) -> None:
    task = TaskSpec("steps", 1, {"steps": 300, "step_s": 0.02, "tag": "stolen"}, {}, "stolen")
    record_plan(store, Plan("steal", [], {task.id: task}))
    runner = LocalRunner(LocalProfile(cpus=1, gpus=0))
    seen: dict[str, float] = {}

    def take_over(c: Coordinator) -> None:
        counter = store.layout.workdir(task.id) / "count"
        if "stolen" not in seen and task.id in c.active and counter.exists():
            seen["pid"] = c.active[task.id].handle.data["pid"]
            with store.session() as session:  # another coordinator claims it, as after expiry
                session.execute(update(TaskModel).where(TaskModel.id == task.id).values(
                    lease_owner=OTHER, lease_epoch=TaskModel.lease_epoch + 1,
                    lease_expires=time.time() + 60, attempts=TaskModel.attempts + 1))
                session.execute(insert(AttemptModel).values(
                    task_id=task.id, number=2, coordinator=OTHER, state=TaskState.RUNNING,
                    started_at=time.time(), log_path=""))
            seen["stolen"] = time.time()
        elif "stolen" in seen and "noticed" not in seen and task.id not in c.active:
            seen["noticed"] = time.time()
            seen["worker_alive"] = float(_alive(int(seen["pid"])))
            with store.session() as session:  # ... and finishes it
                session.execute(update(TaskModel).where(TaskModel.id == task.id).values(
                    state=TaskState.SUCCEEDED, lease_owner=None))
                session.execute(update(AttemptModel).where(AttemptModel.number == 2).values(
                    state=TaskState.SUCCEEDED, ended_at=time.time()))

    try:
        outcome = Coordinator(store, runner, [task.id], lease_s=0.6, backoff_s=0.05,
                              on_change=take_over).run()
    finally:
        runner.close()
    assert "noticed" in seen, "the coordinator never learnt that it lost the lease"
    assert seen["noticed"] - seen["stolen"] < 2.0
    assert seen["worker_alive"] == 0.0, "the worker of a lost lease kept running"
    executed = (store.layout.workdir(task.id) / "executed_steps").read_text().split()
    assert len(executed) < 300
    assert outcome.exit_code == 0
    with store.session(readonly=True) as session:
        ours, theirs = session.scalars(select(AttemptModel).where(
            AttemptModel.task_id == task.id).order_by(AttemptModel.number)).all()
        row = session.get(TaskModel, task.id)
    assert ours.state == TaskState.INTERRUPTED and ours.ended_at is not None
    assert theirs.state == TaskState.SUCCEEDED and theirs.coordinator == OTHER
    assert row is not None and row.state == TaskState.SUCCEEDED and row.failures == 0


def test_superseded_attempt_neither_runs_nor_publishes(tmp_path: Path) -> None:
    item = make_item(tmp_path, "sup1", params={"steps": 2, "step_s": 0.0}, attempt=1)
    write_fence(Path(item.workdir), attempt=2, epoch=2, owner=OTHER)
    with pytest.raises(SupersededError, match="superseded by attempt 2"):
        execute(item)
    assert not Path(item.artifact_dir).exists()
    assert not (Path(item.workdir) / "count").exists()


def test_superseded_worker_stops_itself_mid_task(tmp_path: Path) -> None:
    runner = LocalRunner(LocalProfile(cpus=1, gpus=0))
    try:
        item = make_item(tmp_path, "sup2", params={"steps": 400, "step_s": 0.02}, attempt=1)
        write_fence(Path(item.workdir), attempt=1, epoch=1, owner="me")
        [handle] = runner.submit([item])
        counter = Path(item.workdir) / "count"
        wait_for(counter.exists, "the first step")
        write_fence(Path(item.workdir), attempt=2, epoch=2, owner=OTHER)
        t0 = time.time()
        wait_for(lambda: runner.poll([handle])[0].phase.value == "lost", "the worker to stop",
                 timeout=10)
        assert time.time() - t0 < 3.0
        steps = int(counter.read_text())
        time.sleep(0.3)
        assert int(counter.read_text()) == steps < 400
        assert not Path(item.artifact_dir).exists()
    finally:
        runner.close()


def test_paused_coordinator_past_its_lease_never_runs_a_task_twice_at_once(
        tmp_path: Path) -> None:
    store_dir, steps = tmp_path / "store", 120
    Store.open(store_dir).dispose()
    first = coordinator(store_dir, 2, steps, 0.05, lease_s=1.0)
    second = None
    try:
        wait_for(lambda: len(traces(store_dir)) == 2, "both leaves to start")
        store = Store.open(store_dir)

        def taken_over() -> bool:
            with store.session(readonly=True) as session:
                return session.scalar(select(func.count()).where(
                    AttemptModel.number == 2)) == 2

        try:
            for _ in range(3):
                first.send_signal(signal.SIGSTOP)  # a Ctrl-Z'd, suspended or GC-bound coordinator
                if second is None:
                    time.sleep(1.5)  # past its lease; its workers keep running
                    second = coordinator(store_dir, 2, steps, 0.05, lease_s=1.0)
                try:
                    wait_for(taken_over, "the second coordinator to take both leaves over",
                             timeout=15)
                    break
                except AssertionError:  # paused inside a write transaction: pause again
                    first.send_signal(signal.SIGCONT)
                    time.sleep(0.3)
            else:
                raise AssertionError("the leases were never taken over")
        finally:
            store.dispose()
        time.sleep(1.0)
        first.send_signal(signal.SIGCONT)
        out_second = second.communicate(timeout=120)[0]
        out_first = first.communicate(timeout=120)[0]
    finally:
        for proc in (first, second):
            if proc is not None and proc.poll() is None:
                proc.send_signal(signal.SIGCONT)
                proc.kill()
                proc.wait()
    assert second.returncode == 0, out_second
    assert first.returncode == 0, out_first
    assert "lost the lease" in out_first, out_first
    for trace in traces(store_dir).values():
        if len(trace) > 1:
            assert_never_twice_at_once(trace, steps)
    assert_done_once(store_dir)
    with Store.open(store_dir).session(readonly=True) as session:
        assert not session.scalar(select(func.count()).where(
            AttemptModel.state == TaskState.FAILED))
        assert set(session.scalars(select(TaskModel.failures))) == {0}


def test_parent_check_tells_pid_1_from_a_dead_parent() -> None:
    assert not parent_gone(1, 1)  # a coordinator that is pid 1 (a container's entrypoint)
    assert parent_gone(4242, 1)  # re-parented to init: the coordinator died
    assert not parent_gone(4242, 4242)
    assert not parent_gone(None, 1)


def _unshare_prefix() -> tuple[str, ...] | None:
    if shutil.which("unshare") is None:
        return None
    for prefix in (("unshare", "--pid", "--fork", "--mount-proc"),
                   ("unshare", "--map-root-user", "--pid", "--fork", "--mount-proc")):
        probe = subprocess.run([*prefix, "true"], capture_output=True)
        if probe.returncode == 0:
            return prefix
    return None


def test_coordinator_running_as_pid_1_runs_its_tasks(tmp_path: Path) -> None:
    prefix = _unshare_prefix()
    if prefix is None:
        pytest.skip("unshare cannot make a PID namespace here")
    store_dir = tmp_path / "store"
    proc = coordinator(store_dir, 2, 3, 0.01, prefix=prefix)
    output = proc.communicate(timeout=120)[0]
    assert "coordinator pid 1\n" in output, output
    assert proc.returncode == 0, output
    assert_done_once(store_dir)
    final = next(p for p in (store_dir / "artifacts" / "fsteps").glob("*/out.json")
                 if json.loads(p.read_text())["tag"] == "final")
    assert json.loads(final.read_text())["total"] == 1 + 2 * 3
