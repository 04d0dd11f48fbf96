"""The runner conformance suite: every runner (local, Slurm, a plugin's) must pass these checks.

Each check takes a runner and a scratch folder (visible to wherever the runner runs work) and
uses the test-only kinds of :mod:`cotrainctl.testing.kinds`. Importing this module names them in
this process's ``$COTRAINCTL_PLUGINS`` (:func:`~cotrainctl.testing.kinds.use_test_kinds`), so
workers that inherit its environment find them; a runner whose work runs elsewhere must pass
that variable on. A runner's test module parametrizes over ``CHECKS``::

    import pytest
    from cotrainctl.testing.conformance.runner import CHECKS

    @pytest.mark.parametrize("check", CHECKS, ids=lambda c: c.__name__)
    def test_my_runner(check, tmp_path):
        runner = MyRunner(...)
        try:
            check(runner, tmp_path)
        finally:
            runner.close()

``make_item`` and ``wait_all`` help a runner's own tests build work items and wait for them.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from cotrainctl.runners.base import FINISHED, Handle, Phase, Runner, WorkItem, WorkState
from cotrainctl.tasks.base import Resources
from cotrainctl.testing.kinds import use_test_kinds

use_test_kinds()

TIMEOUT_S = 120.0


def make_item(root: Path, task_id: str, kind: str = "steps", params: dict[str, Any] | None = None,
              *, attempt: int = 1, resources: Resources | None = None,
              inputs: dict[str, dict[str, Any]] | None = None) -> WorkItem:
    """A work item of ``kind`` whose workdir, artifact folder and log lie under ``root``."""
    return WorkItem(task_id=task_id, kind=kind, params=params or {}, inputs=inputs or {},
                    workdir=str(root / "work" / task_id),
                    artifact_dir=str(root / "artifacts" / kind / task_id),
                    log_path=str(root / "logs" / f"{task_id}.{attempt}.log"),
                    resources=resources or Resources(), attempt=attempt)


def wait_all(runner: Runner, handles: Sequence[Handle], timeout: float = TIMEOUT_S,
             on_poll: Callable[[list[WorkState]], None] | None = None) -> list[WorkState]:
    """Poll ``handles`` until all finished (``on_poll`` sees every poll); fail after ``timeout``."""
    deadline = time.time() + timeout
    while True:
        states = runner.poll(handles)
        if on_poll is not None:
            on_poll(states)
        if all(s.phase in FINISHED for s in states):
            return states
        if time.time() > deadline:
            raise AssertionError(f"work did not finish in {timeout} s: {states}")
        time.sleep(0.2)


def check_runs_to_success(runner: Runner, root: Path) -> None:
    """A task runs to success: its summary, output, manifest and log."""
    item = make_item(root, "ok1", params={"steps": 3, "step_s": 0.01, "tag": "hello"})
    [state] = wait_all(runner, runner.submit([item]))
    assert state.phase == Phase.SUCCEEDED, state
    assert state.summary is not None and state.summary["total"] == 3
    out = json.loads((Path(item.artifact_dir) / "out.json").read_text())
    assert out["tag"] == "hello"
    assert (Path(item.artifact_dir) / "MANIFEST.json").exists()
    assert "task ok1" in Path(item.log_path).read_text()


def check_reports_failure_with_log(runner: Runner, root: Path) -> None:
    """A failing task is reported failed with its error (state and log); nothing is published."""
    item = make_item(root, "bad1", params={"steps": 3, "step_s": 0.01, "fail_attempts": 1})
    [state] = wait_all(runner, runner.submit([item]))
    assert state.phase == Phase.FAILED, state
    assert "planned failure" in state.message
    assert "planned failure on attempt 1" in Path(item.log_path).read_text()
    assert not Path(item.artifact_dir).exists()


def check_many_items_complete(runner: Runner, root: Path) -> None:
    """Several items submitted at once all succeed, each with its own summary."""
    items = [make_item(root, f"many{i}", params={"steps": 2, "step_s": 0.01, "tag": str(i)})
             for i in range(6)]
    states = wait_all(runner, runner.submit(items))
    assert [s.phase for s in states] == [Phase.SUCCEEDED] * 6
    assert [s.summary["tag"] for s in states if s.summary] == [str(i) for i in range(6)]


def check_cancel_stops_work(runner: Runner, root: Path) -> None:
    """Cancelling a started task stops its work (its step counter stands still)."""
    item = make_item(root, "long1", params={"steps": 400, "step_s": 0.25})
    [handle] = runner.submit([item])
    counter = Path(item.workdir) / "count"
    deadline = time.time() + TIMEOUT_S
    while not counter.exists():  # started for real
        assert time.time() < deadline, "task never started"
        time.sleep(0.2)
    runner.cancel(handle)
    [state] = wait_all(runner, [handle])
    assert state.phase in (Phase.CANCELLED, Phase.FAILED, Phase.LOST), state
    seen = int(counter.read_text())
    time.sleep(1.0)
    assert int(counter.read_text()) == seen, "work went on after cancel"


def check_resumes_from_workdir(runner: Runner, root: Path) -> None:
    """A second attempt of the same task continues from the first one's checkpoint."""
    first = make_item(root, "resume1", params={"steps": 4, "step_s": 0.01, "fail_attempts": 1})
    [state] = wait_all(runner, runner.submit([first]))
    assert state.phase == Phase.FAILED
    second = make_item(root, "resume1", params={"steps": 4, "step_s": 0.01, "fail_attempts": 1},
                       attempt=2)
    [state] = wait_all(runner, runner.submit([second]))
    assert state.phase == Phase.SUCCEEDED, state
    executed = (Path(second.workdir) / "executed_steps").read_text().split()
    assert executed == ["1", "2", "3", "4"]  # step 1 was not redone


CHECKS = [check_runs_to_success, check_reports_failure_with_log, check_many_items_complete,
          check_cancel_stops_work, check_resumes_from_workdir]
