"""Store faults: a write lock held by another process, a full disk.

The coordinator waits them out with backoff; past its patience it stops running work and ends
with exit code 4 (not 1, "a task failed"), and the same run started again finishes the sweep
with every result intact and no step run twice.
"""

from __future__ import annotations

import sqlite3
import subprocess
import threading
import time
from pathlib import Path

import pytest
from sqlalchemy import select

import cotrainctl.store.db as store_db
from cotrainctl.errors import EXIT_STORE_UNAVAILABLE
from cotrainctl.plan.builder import Plan
from cotrainctl.plan.spec import TaskSpec
from cotrainctl.runners.coordinator import Coordinator
from cotrainctl.runners.faults import store_fault_advice
from cotrainctl.runners.local import LocalProfile, LocalRunner
from cotrainctl.store.db import Store
from cotrainctl.store.models import TaskModel
from cotrainctl.store.queries import sweep_task_ids
from cotrainctl.store.writes import record_plan


def _plan(n: int = 3, steps: int = 20, step_s: float = 0.05) -> Plan:
    tasks = [TaskSpec("steps", 1, {"steps": steps, "step_s": step_s, "tag": str(i)}, {}, f"t{i}")
             for i in range(n)]
    return Plan("faults", [], {t.id: t for t in tasks})


def _coordinator(store: Store, ids: list[str], **kwargs) -> Coordinator:  # type: ignore[no-untyped-def]
    runner = LocalRunner(LocalProfile(cpus=2, gpus=0))
    return Coordinator(store, runner, ids, backoff_s=0.05, **kwargs)


def _run(coordinator: Coordinator):  # type: ignore[no-untyped-def]
    try:
        return coordinator.run()
    finally:
        coordinator.runner.close()


def _states(store: Store) -> set[str]:
    with store.session(readonly=True) as session:
        return set(session.scalars(select(TaskModel.state)))


def _executed_once(store: Store, ids: list[str], steps: int) -> None:
    for task_id in ids:
        lines = (store.layout.workdir(task_id) / "executed_steps").read_text().split()
        assert lines == [str(i) for i in range(1, steps + 1)], task_id


@pytest.fixture()
def quick_lock_timeout(monkeypatch):  # type: ignore[no-untyped-def]
    monkeypatch.setattr(store_db, "BUSY_TIMEOUT_MS", 200)


class _Lock:
    """Another process's write lock on the store (``BEGIN IMMEDIATE`` held open)."""

    def __init__(self, path: Path) -> None:
        self.conn = sqlite3.connect(path, isolation_level=None, check_same_thread=False)

    def take(self) -> None:
        self.conn.execute("BEGIN IMMEDIATE")

    def release(self) -> None:
        self.conn.execute("ROLLBACK")
        self.conn.close()


def test_a_lock_shorter_than_the_patience_is_waited_out(tmp_path, quick_lock_timeout) -> None:
    store = Store.open(tmp_path / "store")
    sweep_id, _ = record_plan(store, _plan())
    with store.session(readonly=True) as session:
        ids = sweep_task_ids(session, sweep_id)
    lock = _Lock(tmp_path / "store" / "cotrain.db")
    taken: list[float] = []

    def lock_for_two_seconds(coordinator: Coordinator) -> None:
        if not taken and coordinator.active:
            lock.take()
            taken.append(time.time())
            threading.Timer(2.0, lock.release).start()

    outcome = _run(_coordinator(store, ids, on_change=lock_for_two_seconds,
                                store_patience_s=30))
    assert taken and outcome.exit_code == 0 and outcome.store_error is None
    assert _states(store) == {"succeeded"}
    _executed_once(store, ids, 20)


def test_a_lock_longer_than_the_patience_stops_the_run_then_it_resumes(
        tmp_path, quick_lock_timeout) -> None:
    store = Store.open(tmp_path / "store")
    sweep_id, _ = record_plan(store, _plan(steps=40))
    with store.session(readonly=True) as session:
        ids = sweep_task_ids(session, sweep_id)
    lock = _Lock(tmp_path / "store" / "cotrain.db")
    taken: list[bool] = []

    def lock_after_start(coordinator: Coordinator) -> None:
        if not taken and coordinator.active:
            lock.take()
            taken.append(True)

    first = _coordinator(store, ids, on_change=lock_after_start, store_patience_s=1.5,
                         lease_s=1.0)
    started = time.monotonic()
    outcome = _run(first)
    assert time.monotonic() - started < 20
    assert outcome.exit_code == EXIT_STORE_UNAVAILABLE == 4
    assert outcome.store_error is not None and "locked" in outcome.store_error
    assert "write lock" in store_fault_advice(outcome.store_error)
    assert not first.active
    lock.release()
    time.sleep(1.2)  # the first run's leases (1 s) expire: its pid is this live test process
    second = _run(_coordinator(store, ids, lease_s=1.0))
    assert second.exit_code == 0
    assert _states(store) == {"succeeded"}
    _executed_once(store, ids, 40)


def _tmpfs(path: Path, size: str) -> bool:
    path.mkdir()
    result = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(path)],
                            capture_output=True)
    return result.returncode == 0


def test_a_full_disk_stops_the_run_with_its_cause_then_it_resumes(tmp_path) -> None:
    disk = tmp_path / "disk"
    if not _tmpfs(disk, "32m"):
        pytest.skip("mounting a small tmpfs is not permitted here")
    try:
        store = Store.open(disk / "store")
        sweep_id, _ = record_plan(store, _plan(steps=40))
        with store.session(readonly=True) as session:
            ids = sweep_task_ids(session, sweep_id)
        filler = disk / "filler"
        filled: list[bool] = []

        def fill_disk(coordinator: Coordinator) -> None:
            if not filled and coordinator.active:
                try:
                    with open(filler, "wb") as fh:
                        while True:
                            fh.write(b"\0" * 65536)
                            fh.flush()
                except OSError:  # full (the store's own writes may fill it first)
                    pass
                filled.append(True)

        outcome = _run(_coordinator(store, ids, on_change=fill_disk, store_patience_s=1.5,
                                    lease_s=1.0))
        assert filled
        assert outcome.exit_code == EXIT_STORE_UNAVAILABLE
        assert outcome.store_error is not None
        assert "full" in outcome.store_error.lower() or "space" in outcome.store_error.lower()
        assert "disk" in store_fault_advice(outcome.store_error)
        filler.unlink(missing_ok=True)
        time.sleep(1.2)
        second = _run(_coordinator(store, ids, lease_s=1.0))
        assert second.exit_code == 0
        assert _states(store) == {"succeeded"}
        _executed_once(store, ids, 40)
        store.dispose()
    finally:
        subprocess.run(["umount", "-l", str(disk)], capture_output=True)


def test_the_cli_names_a_locked_store_and_its_fix_with_exit_code_4(
        tmp_path, quick_lock_timeout, monkeypatch, capsys) -> None:
    from cotrainctl.cli.app import build_app
    from cotrainctl.cli.common import handle_errors

    store_dir = tmp_path / "store"
    Store.open(store_dir).dispose()
    lock = _Lock(store_dir / "cotrain.db")
    lock.take()
    try:
        recipe = Path(__file__).resolve().parents[2] / "recipes" / "quickstart.yaml"
        monkeypatch.setattr("sys.argv", ["cotrainctl", "run", str(recipe), "--store",
                                         str(store_dir)])
        code = handle_errors(build_app())
    finally:
        lock.release()
    assert code == EXIT_STORE_UNAVAILABLE
    stderr = capsys.readouterr().err
    assert "database is locked" in stderr and "fix: another process holds" in stderr
    with Store.open(store_dir).session(readonly=True) as session:
        assert session.scalar(select(TaskModel.id).limit(1)) is None  # nothing recorded


def test_a_run_stopped_by_the_store_prints_its_cause_and_fix(capsys) -> None:
    from cotrainctl.api import SweepOutcome
    from cotrainctl.cli.execution import print_outcome

    print_outcome(SweepOutcome("faults", Plan("faults", [], {}), counts={"succeeded": 1},
                               store_error="database is locked", store_patience_s=2.0,
                               exit_code=EXIT_STORE_UNAVAILABLE))
    stderr = " ".join(capsys.readouterr().err.split())
    assert "the store stayed unwritable for 2 s (database is locked)" in stderr
    assert f"fix: {store_fault_advice('database is locked')}" in stderr
