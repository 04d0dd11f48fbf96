"""The coordinator on the Slurm runner: a plan runs through job arrays, and a coordinator
killed mid-sweep is restarted and re-attaches to its jobs without submitting them again.

Also a coordinator process for the kill test:

    python -m tests.runners.test_slurm_coordinator STORE_DIR PROFILE N_TASKS STEPS STEP_S
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from sqlalchemy import select

os.environ.setdefault("COTRAINCTL_PLUGINS", "cotrainctl.testing.kinds")

from cotrainctl.runners.coordinator import Coordinator  # noqa: E402
from cotrainctl.runners.profile import load_runner  # noqa: E402
from cotrainctl.runners.worker import PARENT_PID_ENV  # noqa: E402
from cotrainctl.store.db import Store  # noqa: E402
from cotrainctl.store.models import AttemptModel, TaskModel, TaskState  # noqa: E402
from cotrainctl.store.queries import sweep_task_ids  # noqa: E402
from cotrainctl.store.writes import record_plan  # noqa: E402
from tests.coordinator_main import make_plan  # noqa: E402

REPO = Path(__file__).resolve().parents[2]


def run_coordinator(store_dir: Path, profile: Path, n_tasks: int, steps: int, step_s: float) -> int:
    """Record the plan of ``tests.coordinator_main`` and run it on the profile's runner."""
    store = Store.open(store_dir)
    sweep_id, _ = record_plan(store, make_plan(n_tasks, steps, step_s))
    with store.session(readonly=True) as session:
        ids = sweep_task_ids(session, sweep_id)
    runner, lease_s = load_runner(profile, store_dir)
    try:
        outcome = Coordinator(
            store, runner, ids, retries=1, backoff_s=0.5, lease_s=lease_s, poll_s=0.05
        ).run()
    finally:
        runner.close()
        store.dispose()
    print(outcome.counts, flush=True)
    return outcome.exit_code


def write_profile(path: Path, partition: str, job_name: str) -> Path:
    path.write_text(
        f"type: slurm\npartition: {partition}\njob_name: {job_name}\n"
        "poll_interval_s: 0.5\nlease_s: 30\nsignal_delay_s: 30\n"
    )
    return path


def attempts(store_dir: Path) -> list[AttemptModel]:
    store = Store.open(store_dir)
    try:
        with store.session(readonly=True) as session:
            rows = session.scalars(select(AttemptModel).order_by(AttemptModel.id)).all()
            session.expunge_all()
            return list(rows)
    finally:
        store.dispose()


def task_states(store_dir: Path) -> dict[str, str]:
    store = Store.open(store_dir)
    try:
        with store.session(readonly=True) as session:
            return dict(session.execute(select(TaskModel.label, TaskModel.state)).all())
    finally:
        store.dispose()


def sacct_job_ids(job_name: str, expected: list[str]) -> list[str]:
    """The ids sacct lists under ``job_name``, once it lists at least ``expected`` (accounting
    reaches slurmdbd a moment after the controller)."""
    deadline = time.monotonic() + 30
    while True:
        out = subprocess.run(
            ["sacct", "-n", "-X", "-P", "-S", "now-1days", "--name", job_name, "-o", "JobID"],
            capture_output=True,
            text=True,
            check=True,
            timeout=30,
        ).stdout
        ids = sorted(line for line in out.split() if line)
        if set(expected) <= set(ids) or time.monotonic() > deadline:
            return ids
        time.sleep(1.0)


def unique_name(stem: str) -> str:
    return f"{stem}{os.getpid()}x{int(time.time() * 1000) % 10**8}"


@pytest.fixture(scope="module")
def partition() -> str:
    from tests.runners.test_slurm import _slurm_environment

    values = _slurm_environment()
    if values is None or subprocess.run(["which", "sbatch"], capture_output=True).returncode:
        pytest.skip("no Slurm configured: SLURM_CONF unset and no .ci/slurm/start.sh env file")
    os.environ.update(values)
    probe = subprocess.run(["sinfo", "-h"], capture_output=True, text=True, timeout=30)
    if probe.returncode != 0:
        pytest.skip(f"Slurm not reachable: {probe.stderr.strip()}")
    return os.environ.get("COTRAINCTL_SLURM_PARTITION", "ci")


@pytest.mark.slurm
def test_plan_runs_through_job_arrays(partition: str, tmp_path: Path) -> None:
    name = unique_name("plan")
    profile = write_profile(tmp_path / "slurm.yaml", partition, name)
    store_dir = tmp_path / "store"
    assert run_coordinator(store_dir, profile, 3, 3, 0.1) == 0
    assert set(task_states(store_dir).values()) == {TaskState.SUCCEEDED}
    rows = attempts(store_dir)
    assert len(rows) == 4 and all(r.runner == "slurm" and r.external_id for r in rows)
    leaves = [r.external_id for r in rows[:3]]
    assert len({job_id.split("_")[0] for job_id in leaves}) == 1, leaves  # one array
    expected = sorted(r.external_id for r in rows)
    assert sacct_job_ids(f"{name}-steps", expected) == expected


@pytest.mark.slurm
def test_killed_coordinator_reattaches_without_resubmitting(partition: str, tmp_path: Path) -> None:
    name = unique_name("kill")
    profile = write_profile(tmp_path / "slurm.yaml", partition, name)
    store_dir = tmp_path / "store"
    args = [
        sys.executable,
        "-m",
        "tests.runners.test_slurm_coordinator",
        str(store_dir),
        str(profile),
        "2",
        "24",
        "0.5",
    ]
    first = subprocess.Popen(
        args, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
    )
    deadline = time.monotonic() + 60
    counters = [store_dir / "work"]
    while True:  # wait until both leaves run as Slurm jobs and have made progress
        rows = [r for r in attempts(store_dir) if r.external_id] if store_dir.exists() else []
        counters = list((store_dir / "work").glob("*/count")) if store_dir.exists() else []
        if len(rows) == 2 and len(counters) == 2:
            break
        assert first.poll() is None, first.communicate()[0]
        assert time.monotonic() < deadline, "leaves never started"
        time.sleep(0.5)
    first.send_signal(signal.SIGKILL)
    first.wait(timeout=30)
    submitted = sorted(r.external_id for r in rows)

    second = subprocess.run(args, cwd=REPO, capture_output=True, text=True, timeout=300)
    assert second.returncode == 0, second.stdout + second.stderr
    assert set(task_states(store_dir).values()) == {TaskState.SUCCEEDED}
    rows = attempts(store_dir)
    leaf_rows = [r for r in rows if r.external_id in submitted]
    assert len(leaf_rows) == 2, [(r.task_id[:8], r.number, r.external_id) for r in rows]
    assert all(r.number == 1 and r.state == TaskState.SUCCEEDED for r in leaf_rows)
    assert len(rows) == 3  # two leaves, re-attached, and the final task
    expected = sorted(r.external_id for r in rows)
    jobs = sacct_job_ids(f"{name}-steps", expected)
    assert jobs == expected, jobs  # no duplicate submission
    for counter in counters:  # every step ran exactly once
        executed = (counter.parent / "executed_steps").read_text().split()
        assert executed == [str(i) for i in range(1, 25)]


@pytest.mark.slurm
def test_paused_coordinator_leaves_its_jobs_to_the_new_lease_holder(
    partition: str, tmp_path: Path
) -> None:
    """A coordinator paused past its lease (Ctrl-Z) while its jobs run: a second one takes the
    leases over under a new epoch and re-attaches to the same jobs; the first, resumed, learns
    it lost them and leaves the jobs alone (no scancel, no resubmission, no second run).

    The coordinators' environment names a parent pid that is not the jobs' parent: sbatch
    exports it into the jobs, where it must not matter (the parent check is the local
    worker's)."""
    name = unique_name("pause")
    profile = tmp_path / "slurm.yaml"
    profile.write_text(
        f"type: slurm\npartition: {partition}\njob_name: {name}\n"
        "poll_interval_s: 0.5\nlease_s: 5\nsignal_delay_s: 30\n"
    )
    store_dir, steps = tmp_path / "store", 60
    args = [
        sys.executable,
        "-m",
        "tests.runners.test_slurm_coordinator",
        str(store_dir),
        str(profile),
        "2",
        str(steps),
        "0.5",
    ]
    env = {**os.environ, PARENT_PID_ENV: "999999"}

    def start() -> subprocess.Popen[str]:
        return subprocess.Popen(
            args, cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
        )

    def adopted(job_ids: list[str], owner: str) -> bool:
        rows = [r for r in attempts(store_dir) if r.external_id in job_ids]
        return len(rows) == 2 and all(r.coordinator != owner for r in rows)

    first, second = start(), None
    try:
        rows = wait_for_jobs(store_dir, 2, first)
        job_ids, owner = sorted(r.external_id for r in rows), rows[0].coordinator
        for _ in range(3):
            first.send_signal(signal.SIGSTOP)
            if second is None:
                time.sleep(6.0)  # past its lease; its jobs keep running
                second = start()
            deadline = time.monotonic() + 30
            while not adopted(job_ids, owner) and time.monotonic() < deadline:
                assert second.poll() is None, second.communicate()[0]
                time.sleep(0.5)
            if adopted(job_ids, owner):
                break
            first.send_signal(signal.SIGCONT)  # paused inside a write transaction: again
            time.sleep(0.3)
        else:
            raise AssertionError("the second coordinator never took the leases over")
        time.sleep(1.0)
        first.send_signal(signal.SIGCONT)
        out_first = first.communicate(timeout=180)[0]
        out_second = second.communicate(timeout=180)[0]
    finally:
        for proc in (first, second):
            if proc is not None and proc.poll() is None:
                proc.send_signal(signal.SIGCONT)
                proc.kill()
                proc.wait()
    assert second.returncode == 0, out_second
    assert first.returncode == 0, out_first
    assert set(task_states(store_dir).values()) == {TaskState.SUCCEEDED}
    rows = attempts(store_dir)
    leaves = [r for r in rows if r.external_id in job_ids]
    assert len(rows) == 3 and len(leaves) == 2, [(r.number, r.state, r.external_id) for r in rows]
    assert all(r.number == 1 and r.state == TaskState.SUCCEEDED for r in leaves)
    assert all(r.coordinator != owner and r.epoch == 2 for r in leaves)
    expected = sorted(r.external_id for r in rows)
    assert sacct_job_ids(f"{name}-steps", expected) == expected  # nothing resubmitted
    for workdir in (store_dir / "work").iterdir():  # every step ran exactly once
        executed = (workdir / "executed_steps").read_text().split()
        if len(executed) > 1:
            assert executed == [str(i) for i in range(1, steps + 1)], workdir


def cotrainctl(*args: str) -> subprocess.CompletedProcess[str]:
    executable = Path(sys.executable).parent / "cotrainctl"
    return subprocess.run(
        [str(executable), *args], cwd=REPO, capture_output=True, text=True, timeout=120
    )


def wait_for_jobs(store_dir: Path, count: int, proc: subprocess.Popen[str]) -> list[AttemptModel]:
    """Attempts once ``count`` of them run as Slurm jobs that have started counting."""
    deadline = time.monotonic() + 60
    while True:
        rows = [r for r in attempts(store_dir) if r.external_id] if store_dir.exists() else []
        counters = list((store_dir / "work").glob("*/count")) if store_dir.exists() else []
        if len(rows) == count and len(counters) == count:
            return rows
        assert proc.poll() is None, proc.communicate()[0]
        assert time.monotonic() < deadline, "jobs never started"
        time.sleep(0.5)


@pytest.mark.slurm
def test_status_shows_job_ids_and_cancel_cancels_jobs(partition: str, tmp_path: Path) -> None:
    name = unique_name("cancel")
    profile = write_profile(tmp_path / "slurm.yaml", partition, name)
    store_dir = tmp_path / "store"
    args = [
        sys.executable,
        "-m",
        "tests.runners.test_slurm_coordinator",
        str(store_dir),
        str(profile),
        "2",
        "400",
        "0.5",
    ]
    coordinator = subprocess.Popen(
        args, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
    )
    try:
        rows = wait_for_jobs(store_dir, 2, coordinator)
        job_ids = sorted(r.external_id for r in rows)
        status = cotrainctl("status", "interrupt", "--store", str(store_dir))
        assert status.returncode == 0, status.stderr
        for job_id in job_ids:
            assert job_id in status.stdout, status.stdout
        cancel = cotrainctl("cancel", "interrupt", "--store", str(store_dir))
        assert cancel.returncode == 0, cancel.stderr
        assert "and 2 Slurm job(s)" in cancel.stdout, cancel.stdout
        coordinator.wait(timeout=120)
    finally:
        if coordinator.poll() is None:
            coordinator.kill()
    assert set(task_states(store_dir).values()) == {TaskState.CANCELLED}
    out = subprocess.run(
        ["sacct", "-n", "-X", "-P", "-j", ",".join(job_ids), "-o", "JobID,State"],
        capture_output=True,
        text=True,
        timeout=30,
    ).stdout
    assert all("CANCELLED" in line for line in out.splitlines() if line), out
    assert sacct_job_ids(f"{name}-steps", job_ids) == job_ids  # nothing resubmitted


@pytest.mark.slurm
def test_scheduler_outage_fails_nothing(partition: str, tmp_path: Path) -> None:
    state_dir = Path(os.environ.get("COTRAINCTL_SLURM_STATE", "/tmp/cotrainctl-slurm"))
    pid_file = state_dir / "run" / "slurmctld.pid"
    if not pid_file.exists() or os.geteuid() != 0:
        pytest.skip("needs the CI cluster of .ci/slurm/start.sh (as root) to restart slurmctld")
    name = unique_name("outage")
    profile = write_profile(tmp_path / "slurm.yaml", partition, name)
    store_dir = tmp_path / "store"
    args = [
        sys.executable,
        "-m",
        "tests.runners.test_slurm_coordinator",
        str(store_dir),
        str(profile),
        "2",
        "20",
        "0.5",
    ]
    coordinator = subprocess.Popen(
        args, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
    )
    try:
        rows = wait_for_jobs(store_dir, 2, coordinator)
        os.kill(int(pid_file.read_text()), signal.SIGTERM)  # the controller goes away
        deadline = time.monotonic() + 30
        while subprocess.run(["scontrol", "ping"], capture_output=True).returncode == 0:
            assert time.monotonic() < deadline, "slurmctld did not stop"
            time.sleep(0.5)
        time.sleep(5.0)  # the coordinator polls into the outage
        assert coordinator.poll() is None, coordinator.communicate()[0]
        restart = subprocess.run(
            [str(REPO / ".ci" / "slurm" / "start.sh")], capture_output=True, text=True, timeout=180
        )
        assert restart.returncode == 0, restart.stderr
        output, _ = coordinator.communicate(timeout=300)
    finally:
        if coordinator.poll() is None:
            coordinator.kill()
    assert coordinator.returncode == 0, output
    assert set(task_states(store_dir).values()) == {TaskState.SUCCEEDED}
    after = attempts(store_dir)
    assert len(after) == 3 and all(r.number == 1 for r in after)  # nothing failed or retried
    assert {r.external_id for r in rows} <= {r.external_id for r in after}


if __name__ == "__main__":
    store_arg, profile_arg, n_arg, steps_arg, step_s_arg = sys.argv[1:6]
    sys.exit(
        run_coordinator(
            Path(store_arg), Path(profile_arg), int(n_arg), int(steps_arg), float(step_s_arg)
        )
    )
