"""What the fault tests share: coordinator processes, waiting, and the invariants they check."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from sqlalchemy import func, select

from cotrainctl.plan.builder import Plan
from cotrainctl.runners.coordinator import Coordinator
from cotrainctl.runners.local import LocalProfile, LocalRunner
from cotrainctl.store.db import Store
from cotrainctl.store.models import AttemptModel, TaskModel, TaskState
from cotrainctl.store.queries import sweep_task_ids
from cotrainctl.store.writes import record_plan
from cotrainctl.testing.kinds import PLUGINS

REPO = Path(__file__).resolve().parents[2]


def coordinator(store_dir: Path, n: int, steps: int, step_s: float, lease_s: float = 60.0,
                *, prefix: tuple[str, ...] = ()) -> subprocess.Popen[str]:
    """Start ``tests.reliability.coordinator_proc`` (optionally under ``prefix``, e.g. unshare)."""
    env = {**os.environ, "COTRAINCTL_PLUGINS": PLUGINS, "PYTHONPATH": str(REPO)}
    return subprocess.Popen([*prefix, sys.executable, "-m", "tests.reliability.coordinator_proc",
                             str(store_dir), str(n), str(steps), str(step_s), str(lease_s)],
                            cwd=REPO, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)


def wait_for(condition: Callable[[], bool], what: str, timeout: float = 60.0) -> None:
    deadline = time.time() + timeout
    while time.time() < deadline:
        if condition():
            return
        time.sleep(0.05)
    raise AssertionError(f"timed out waiting for {what}")


def traces(store_dir: Path) -> dict[str, list[tuple[int, int, int]]]:
    """task id → (pid, attempt, step) lines of its ``fsteps`` trace."""
    result = {}
    for path in (store_dir / "work").glob("*/trace"):
        result[path.parent.name] = [tuple(map(int, line.split()))  # type: ignore[misc]
                                    for line in path.read_text().splitlines() if line.strip()]
    return result


def assert_never_twice_at_once(trace: list[tuple[int, int, int]], steps: int) -> None:
    """One execution at a time: each process's lines are one block, steps never go back."""
    pids = [pid for pid, _, _ in trace]
    blocks = [p for i, p in enumerate(pids) if i == 0 or pids[i - 1] != p]
    assert len(blocks) == len(set(blocks)), f"executions interleaved: {blocks}"
    done = [step for _, _, step in trace]
    assert done == sorted(done), f"a step went back: {done}"
    assert sorted(set(done)) == list(range(1, steps + 1))
    assert len(done) <= steps + len(blocks) - 1  # at most the step in flight is redone


def assert_done_once(store_dir: Path) -> None:
    """Every task succeeded with exactly one succeeded attempt; attempts of a task never overlap."""
    store = Store.open(store_dir)
    try:
        with store.session(readonly=True) as session:
            rows = session.execute(select(TaskModel.id, TaskModel.state)).all()
            assert {state for _, state in rows} == {TaskState.SUCCEEDED}, rows
            for task_id, _ in rows:
                assert session.scalar(select(func.count()).where(
                    AttemptModel.task_id == task_id,
                    AttemptModel.state == TaskState.SUCCEEDED)) == 1
                spans = sorted(session.execute(
                    select(AttemptModel.started_at, AttemptModel.ended_at)
                    .where(AttemptModel.task_id == task_id)).all())
                assert all(end is not None for _, end in spans)
                assert all(b[0] >= a[1] for a, b in zip(spans, spans[1:], strict=False)), spans
    finally:
        store.dispose()


def run_plan(store: Store, plan: Plan, **kwargs: Any) -> tuple[Coordinator, int]:
    """Record ``plan`` and run it in this process on a two-slot local runner."""
    sweep_id, _ = record_plan(store, plan)
    with store.session(readonly=True) as session:
        ids = sweep_task_ids(session, sweep_id)
    runner = kwargs.pop("runner", None) or LocalRunner(LocalProfile(cpus=2, gpus=0))
    try:
        coordinator = Coordinator(store, runner, ids, backoff_s=0.05, **kwargs)
        return coordinator, coordinator.run().exit_code
    finally:
        runner.close()
