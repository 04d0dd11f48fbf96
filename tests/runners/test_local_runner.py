"""The local runner passes the conformance suite, and gives GPU tasks their own devices."""

from __future__ import annotations

from pathlib import Path

import pytest

from cotrainctl.runners.base import Phase
from cotrainctl.runners.local import LocalProfile, LocalRunner
from cotrainctl.tasks.base import Resources
from cotrainctl.testing.conformance.runner import CHECKS, make_item, wait_all


@pytest.mark.parametrize("check", CHECKS, ids=lambda c: c.__name__)
def test_local_runner_conformance(check, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    runner = LocalRunner(LocalProfile(cpus=2, gpus=0))
    try:
        check(runner, tmp_path)
    finally:
        runner.close()


def test_gpu_slots_set_cuda_visible_devices(tmp_path: Path) -> None:
    runner = LocalRunner(LocalProfile(cpus=2, gpus=2))
    try:
        items = [make_item(tmp_path, f"g{i}", params={"steps": 1, "step_s": 0.2, "gpus": 1},
                           resources=Resources(gpus=1)) for i in range(2)]
        cpu = make_item(tmp_path, "c0", params={"steps": 1, "step_s": 0.01})
        states = wait_all(runner, runner.submit([*items, cpu]))
        assert all(s.phase == Phase.SUCCEEDED for s in states)
        devices = sorted(s.summary["cuda_visible_devices"] for s in states[:2] if s.summary)
        assert devices == ["0", "1"]
        assert states[2].summary is not None and states[2].summary["cuda_visible_devices"] == ""
    finally:
        runner.close()


def test_killed_worker_is_reported_lost(tmp_path: Path) -> None:
    runner = LocalRunner(LocalProfile(cpus=1, gpus=0))
    try:
        item = make_item(tmp_path, "k1", params={"steps": 200, "step_s": 0.05})
        [handle] = runner.submit([item])
        counter = Path(item.workdir) / "count"
        while not counter.exists():
            pass
        runner.kill_worker("k1", 1)
        [state] = wait_all(runner, [handle])
        assert state.phase == Phase.LOST and "died" in state.message
    finally:
        runner.close()
