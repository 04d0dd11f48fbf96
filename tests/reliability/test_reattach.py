"""A restarted coordinator whose scheduler cannot be reached when it asks about the previous
owner's work: it waits and asks again instead of ending the run."""

from __future__ import annotations

from pathlib import Path

from cotrainctl.errors import RunnerUnavailable
from cotrainctl.runners.base import Handle
from cotrainctl.runners.coordinator import Coordinator
from cotrainctl.runners.local import LocalProfile, LocalRunner
from cotrainctl.store.db import Store
from cotrainctl.store.queries import sweep_task_ids
from cotrainctl.store.writes import record_plan
from tests.coordinator_main import make_plan
from tests.runners.test_coordinator import _check_all_done_once, _coordinator, _wait_started


class _UnreachableAtFirst(LocalRunner):
    """A local runner whose scheduler is 'down' for the first ``outages`` questions."""

    def __init__(self, outages: int) -> None:
        super().__init__(LocalProfile(cpus=2, gpus=0))
        self.outages = outages
        self.asked = 0

    def reattach(self, handle: Handle) -> bool:
        self.asked += 1
        if self.asked <= self.outages:
            raise RunnerUnavailable("slurmctld is not responding")
        return super().reattach(handle)


def test_runner_unavailable_while_reattaching_is_waited_out(tmp_path: Path) -> None:
    store_dir = tmp_path / "store"
    first = _coordinator(store_dir, 3, 30, 0.05)
    _wait_started(store_dir, 2)
    first.kill()  # leaves running tasks, their leases and open attempts behind
    first.wait(timeout=30)
    store = Store.open(store_dir)
    sweep_id, _ = record_plan(store, make_plan(3, 30, 0.05))
    with store.session(readonly=True) as session:
        ids = sweep_task_ids(session, sweep_id)
    runner = _UnreachableAtFirst(outages=3)
    try:
        coordinator = Coordinator(store, runner, ids, backoff_s=0.05)
        outcome = coordinator.run()
    finally:
        runner.close()
    assert outcome.exit_code == 0
    assert runner.asked > 3  # it asked again after the outages
    assert any("runner unavailable" in note for note in coordinator.events)
    _check_all_done_once(store_dir, 3, 30, 0.05)
