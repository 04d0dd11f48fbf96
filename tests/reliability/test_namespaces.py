"""Coordinators whose pids mean nothing to each other: two PID namespaces on one host (two
containers with host networking share a hostname), and a pid reused by another process."""

from __future__ import annotations

import os
import shutil
import socket
import subprocess
import sys
from pathlib import Path

import pytest
from sqlalchemy import select

from cotrainctl.runners.process import coordinator_id, owner_alive, process_identity
from cotrainctl.store.db import Store
from cotrainctl.store.models import AttemptModel
from tests.runners.test_coordinator import _check_all_done_once, _wait_started

REPO = Path(__file__).resolve().parents[2]


def _can_unshare() -> bool:
    if shutil.which("unshare") is None:
        return False
    probe = subprocess.run(["unshare", "-p", "-f", "--mount-proc", "true"], capture_output=True)
    return probe.returncode == 0


def _coordinator(store_dir: Path, *, namespace: bool, n: int, steps: int, step_s: float
                 ) -> subprocess.Popen[str]:
    env = {**os.environ, "COTRAINCTL_PLUGINS": "cotrainctl.testing.kinds", "PYTHONPATH": str(REPO)}
    command = [sys.executable, "-m", "tests.coordinator_main", str(store_dir), str(n),
               str(steps), str(step_s), "60"]
    if namespace:
        command = ["unshare", "-p", "-f", "--mount-proc", *command]
    return subprocess.Popen(command, cwd=REPO, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)


def test_an_owner_is_judged_dead_only_in_its_own_namespace_and_start_time() -> None:
    me = coordinator_id()
    assert owner_alive(me)
    host = socket.gethostname()
    child = subprocess.Popen(["sleep", "30"])
    try:
        owner = f"{host}:{child.pid}:nonce:{process_identity(child.pid)}"
        assert owner_alive(owner)
        boot, namespace, ticks = process_identity(child.pid).split("/")
        reused = f"{host}:{child.pid}:nonce:{boot}/{namespace}/{int(ticks) + 1}"
        assert not owner_alive(reused)  # the pid now belongs to a process started later
        elsewhere = f"{host}:{child.pid + 10**6}:nonce:{boot}/{int(namespace) + 1}/{ticks}"
        assert owner_alive(elsewhere)  # another PID namespace: its lease is trusted
    finally:
        child.kill()
        child.wait()
    assert not owner_alive(owner)  # gone, in our namespace: dead
    assert owner_alive(f"{host}:{child.pid}:nonce")  # no identity recorded: trust the lease


@pytest.mark.skipif(not _can_unshare(), reason="creating PID namespaces is not permitted here")
def test_coordinators_in_two_pid_namespaces_never_take_each_others_tasks(tmp_path) -> None:
    store_dir = tmp_path / "store"
    Store.open(store_dir).dispose()
    first = _coordinator(store_dir, namespace=False, n=6, steps=12, step_s=0.05)
    _wait_started(store_dir, 2)
    second = _coordinator(store_dir, namespace=True, n=6, steps=12, step_s=0.05)
    out_a = first.communicate(timeout=180)[0]
    out_b = second.communicate(timeout=180)[0]
    assert first.returncode == 0 and second.returncode == 0, out_a + out_b
    assert "lost the lease" not in out_a + out_b
    _check_all_done_once(store_dir, 6, 12, 0.05)
    store = Store.open(store_dir)
    with store.session(readonly=True) as session:
        attempts = session.scalars(select(AttemptModel)).all()
    assert not [a for a in attempts if (a.log_tail or "").startswith("lease lost")]
    spans: dict[str, list[tuple[float, float]]] = {}
    for attempt in attempts:
        spans.setdefault(attempt.task_id, []).append((attempt.started_at, attempt.ended_at or 0))
    for intervals in spans.values():
        intervals.sort()
        assert all(b[0] >= a[1] for a, b in zip(intervals, intervals[1:], strict=False))
    assert all(len(intervals) == 1 for intervals in spans.values())  # nothing was taken over
