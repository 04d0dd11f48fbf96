"""kill -9 of the coordinator at 20 random moments of one sweep (``-m slow``, about a minute).

Each kill leaves leases, open attempts and half-written checkpoints behind; the next
coordinator on the same host takes the tasks over at once. In the end every task succeeded
exactly once, every result reached the final task, and no step ran twice beyond the one in
flight at each kill.
"""

from __future__ import annotations

import random
import time
from pathlib import Path

import pytest
from sqlalchemy import func, select

from cotrainctl.store.db import Store
from cotrainctl.store.integrity import verify_tasks
from cotrainctl.store.models import AttemptModel, TaskModel
from tests.runners.test_coordinator import _check_all_done_once, _coordinator

KILLS = 20
N, STEPS, STEP_S = 10, 80, 0.05


@pytest.mark.slow
def test_twenty_kill_9s_at_random_moments_lose_and_duplicate_nothing(tmp_path: Path) -> None:
    store_dir = tmp_path / "store"
    Store.open(store_dir).dispose()
    rng = random.Random(20261215)
    kills = 0
    while kills < KILLS:
        proc = _coordinator(store_dir, N, STEPS, STEP_S)
        time.sleep(rng.uniform(0.3, 2.5))  # during start-up, claims, steps, publishing, ends
        if proc.poll() is not None:  # it finished the sweep before this kill
            break
        proc.kill()
        proc.wait(timeout=30)
        kills += 1
    final = _coordinator(store_dir, N, STEPS, STEP_S)
    output = final.communicate(timeout=300)[0]
    assert final.returncode == 0, output
    assert kills >= KILLS - 5, f"the sweep finished after only {kills} kills: make it longer"
    _check_all_done_once(store_dir, N, STEPS, STEP_S)
    store = Store.open(store_dir)
    with store.session(readonly=True) as session:
        open_attempts = session.scalar(select(func.count()).select_from(AttemptModel).where(
            AttemptModel.ended_at.is_(None)))
        leased = session.scalar(select(func.count()).select_from(TaskModel).where(
            TaskModel.lease_owner.is_not(None)))
        checked, corrupt = verify_tasks(session, store.layout, None)
    assert open_attempts == 0 and leased == 0
    assert checked == N + 1 and corrupt == []  # every published result matches its checksums
