"""The Slurm runner against a real Slurm (``.ci/slurm/start.sh`` starts a one-node one).

Skipped with a reason when no Slurm is reachable. The cluster is found through ``SLURM_CONF``
or, failing that, the env file that ``.ci/slurm/start.sh`` writes into its state folder.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import time
from collections.abc import Sequence
from pathlib import Path

import pytest

from cotrainctl.errors import RunnerError, RunnerUnavailable
from cotrainctl.runners.base import FINISHED, Handle, Phase, WorkItem, WorkState
from cotrainctl.runners.slurm import SlurmRunner, scancel_jobs
from cotrainctl.tasks.base import MANIFEST_FILE, Resources, TaskContext, TaskKind, TaskParams
from cotrainctl.tasks.base import TaskResult as Result
from cotrainctl.tasks.registry import register
from cotrainctl.testing.conformance.runner import CHECKS

pytestmark = pytest.mark.slurm

KIND = "slurmtest"
DEFAULT_STATE = "/tmp/cotrainctl-slurm"


class CounterParams(TaskParams):
    value: int
    steps: int = 1
    step_s: float = 0.0


class CounterTask(TaskKind):
    """Counts to ``steps``, checkpointing the count in its workdir after every step."""

    name = KIND
    version = 1
    Params = CounterParams

    def run(self, params: CounterParams, ctx: TaskContext) -> Result:
        checkpoint = ctx.workdir / "counter.json"
        state = (
            json.loads(checkpoint.read_text()) if checkpoint.exists() else {"done": 0, "starts": 0}
        )
        state["starts"] += 1
        checkpoint.write_text(json.dumps(state))
        executed = 0
        while state["done"] < params.steps:
            time.sleep(params.step_s)
            state["done"] += 1
            executed += 1
            tmp = checkpoint.with_suffix(".tmp")
            tmp.write_text(json.dumps(state))
            os.replace(tmp, checkpoint)
            ctx.progress(state["done"], params.steps)
        (ctx.output_dir / "value.txt").write_text(str(params.value * 2))
        return Result(
            summary={
                "value": params.value * 2,
                "done": state["done"],
                "starts": state["starts"],
                "executed_last_start": executed,
                "cuda_visible_devices": os.environ.get("CUDA_VISIBLE_DEVICES", ""),
                "restart_count": int(os.environ.get("SLURM_RESTART_COUNT", "0")),
            }
        )


register(CounterTask)


def _slurm_environment() -> dict[str, str] | None:
    if os.environ.get("SLURM_CONF"):
        return {}
    env_file = Path(os.environ.get("COTRAINCTL_SLURM_STATE", DEFAULT_STATE)) / "env.sh"
    if not env_file.exists():
        return None
    values = {}
    for line in env_file.read_text().splitlines():
        if line.startswith("export ") and "=" in line:
            key, _, value = line[len("export ") :].partition("=")
            values[key.strip()] = value.strip()
    return values


@pytest.fixture(scope="module")
def slurm_env() -> dict[str, str]:
    """Point the Slurm clients at the test cluster, or skip when there is none."""
    if shutil.which("sinfo") is None or shutil.which("sbatch") is None:
        pytest.skip("no Slurm client on PATH (run .ci/slurm/install.sh and .ci/slurm/start.sh)")
    values = _slurm_environment()
    if values is None:
        pytest.skip("no Slurm configured: SLURM_CONF unset and no .ci/slurm/start.sh env file")
    saved = {key: os.environ.get(key) for key in values}
    os.environ.update(values)
    probe = subprocess.run(
        ["sinfo", "-h", "-o", "%P"], capture_output=True, text=True, timeout=30, check=False
    )
    if probe.returncode != 0:
        pytest.skip(f"Slurm not reachable: {probe.stderr.strip()}")
    yield {**values, "partition": os.environ.get("COTRAINCTL_SLURM_PARTITION", "ci")}
    for key, value in saved.items():
        if value is None:
            os.environ.pop(key, None)
        else:
            os.environ[key] = value


def make_runner(root: Path, partition: str, **fields: object) -> SlurmRunner:
    return SlurmRunner.from_profile(
        {
            "type": "slurm",
            "partition": partition,
            "signal_delay_s": 30,
            "poll_interval_s": 0.5,
            **fields,
        },
        root,
    )


def make_item(
    root: Path,
    task_id: str,
    value: int,
    *,
    steps: int = 1,
    step_s: float = 0.0,
    gpus: int = 0,
    time_min: int = 5,
) -> WorkItem:
    return WorkItem(
        task_id=task_id,
        kind=KIND,
        params={"value": value, "steps": steps, "step_s": step_s},
        inputs={},
        workdir=str(root / "work" / task_id),
        artifact_dir=str(root / "artifacts" / KIND / task_id),
        log_path=str(root / "logs" / f"{task_id}.log"),
        resources=Resources(cpus=1, gpus=gpus, memory_gb=0.5, time_min=time_min),
    )


def wait_for(
    runner: SlurmRunner, handles: Sequence[Handle], phases: set[Phase], timeout_s: float = 120.0
) -> list[WorkState]:
    deadline = time.monotonic() + timeout_s
    while True:
        states = runner.poll(handles)
        if all(state.phase in phases for state in states):
            return states
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {phases}: {states}")
        time.sleep(1.0)


def sacct_jobs(name: str, since: str, expected: list[str]) -> list[str]:
    """sacct's ids for jobs named ``name``, once it lists ``expected`` (accounting lags)."""
    deadline = time.monotonic() + 30
    while True:
        out = subprocess.run(
            ["sacct", "-n", "-X", "-P", "-S", since, "--name", name, "-o", "JobID"],
            capture_output=True,
            text=True,
            check=True,
            timeout=30,
        ).stdout
        ids = sorted(line for line in out.split() if line)
        if set(expected) <= set(ids) or time.monotonic() > deadline:
            return ids
        time.sleep(1.0)


@pytest.mark.parametrize("check", CHECKS, ids=lambda c: c.__name__)
def test_slurm_runner_conformance(check, slurm_env: dict[str, str], tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    runner = make_runner(tmp_path, slurm_env["partition"])
    try:
        check(runner, tmp_path)
    finally:
        runner.close()


def test_job_array_runs_to_completion(slurm_env: dict[str, str], tmp_path: Path) -> None:
    runner = make_runner(tmp_path, slurm_env["partition"], array_parallelism=2)
    items = [make_item(tmp_path, f"t{i}", i) for i in range(3)]
    handles = runner.submit(items)
    array_ids = {h.external_id.split("_")[0] for h in handles}
    assert len(array_ids) == 1, handles
    assert sorted(h.external_id.split("_")[1] for h in handles) == ["0", "1", "2"]
    states = wait_for(runner, handles, FINISHED)
    assert [s.phase for s in states] == [Phase.SUCCEEDED] * 3, states
    assert [s.summary["value"] for s in states] == [0, 2, 4]
    for item in items:
        assert (Path(item.artifact_dir) / MANIFEST_FILE).exists()
        assert (Path(item.artifact_dir) / "value.txt").read_text() == str(
            2 * int(item.params["value"])
        )
        assert "slurm job" in Path(item.log_path).read_text()
    array_id = array_ids.pop()
    script = Path(handles[0].data["folder"].replace("%j", array_id)) / f"{array_id}_submission.sh"
    assert "#SBATCH --array=0-2%2" in script.read_text()


def test_gpu_task_gets_cuda_visible_devices(slurm_env: dict[str, str], tmp_path: Path) -> None:
    runner = make_runner(tmp_path, slurm_env["partition"])
    handles = runner.submit([make_item(tmp_path, "one", 1, gpus=1)])
    handles += runner.submit([make_item(tmp_path, "two", 2, gpus=2)])
    handles += runner.submit([make_item(tmp_path, "none", 3, gpus=0)])
    states = wait_for(runner, handles, FINISHED)
    assert [s.phase for s in states] == [Phase.SUCCEEDED] * 3, states
    one, two, none = (s.summary["cuda_visible_devices"] for s in states)
    assert one in {"0", "1"}
    assert two == "0,1"
    assert none == ""


def test_scancel_outside_is_lost_and_cancel_is_cancelled(
    slurm_env: dict[str, str], tmp_path: Path
) -> None:
    runner = make_runner(tmp_path, slurm_env["partition"])
    handles = runner.submit(
        [make_item(tmp_path, f"long{i}", i, steps=120, step_s=1.0) for i in range(2)]
    )
    wait_for(runner, handles, {Phase.RUNNING}, timeout_s=60)
    subprocess.run(["scancel", handles[0].external_id], check=True, timeout=30)
    runner.cancel(handles[1])
    killed, cancelled = wait_for(runner, handles, FINISHED, timeout_s=60)
    assert killed.phase is Phase.LOST, killed
    assert "killed outside cotrainctl" in killed.message
    assert killed.external_state.startswith("CANCELLED")
    assert cancelled.phase is Phase.CANCELLED, cancelled


def test_scancel_jobs_stops_several_jobs(slurm_env: dict[str, str], tmp_path: Path) -> None:
    runner = make_runner(tmp_path, slurm_env["partition"])
    handles = runner.submit(
        [make_item(tmp_path, f"bulk{i}", i, steps=120, step_s=1.0) for i in range(3)]
    )
    wait_for(runner, handles, {Phase.RUNNING, Phase.QUEUED}, timeout_s=60)
    assert scancel_jobs([h.external_id for h in handles] + [""]) == 3
    states = wait_for(runner, handles, FINISHED, timeout_s=60)
    assert all(s.external_state.startswith("CANCELLED") for s in states), states
    assert scancel_jobs([]) == 0


def test_failing_task_reports_exit_code_and_trace(
    slurm_env: dict[str, str], tmp_path: Path
) -> None:
    runner = make_runner(tmp_path, slurm_env["partition"])
    item = make_item(tmp_path, "bad", 1).model_copy(update={"params": {"value": "not a number"}})
    (state,) = wait_for(runner, runner.submit([item]), FINISHED)
    assert state.phase is Phase.FAILED
    assert state.exit_code == 1
    assert "value" in state.message and "ValidationError" in state.message


def test_time_limit_requeues_and_resumes(slurm_env: dict[str, str], tmp_path: Path) -> None:
    # Slurm may send the warning signal up to a minute early: with a 2-minute limit and a 30-s
    # delay each run lasts 30-90 s (long enough to start Python and install submitit's handler),
    # so 100 s of work needs at least one requeue. CI's slurm.conf lets a requeued job start
    # again after 10 s (AuthInfo cred_expire) instead of the default two minutes.
    runner = make_runner(tmp_path, slurm_env["partition"], max_requeues=6)
    item = make_item(tmp_path, "limited", 5, steps=50, step_s=2.0, time_min=2)
    (handle,) = runner.submit([item])
    (state,) = wait_for(runner, [handle], FINISHED, timeout_s=480)
    assert state.phase is Phase.SUCCEEDED, state
    assert state.summary["done"] == 50
    assert state.summary["starts"] >= 2
    assert state.summary["restart_count"] >= 1
    # resumed from the checkpoint: the last start did only what was left
    assert state.summary["executed_last_start"] < 50
    log = Path(item.log_path).read_text()
    assert log.count(f"slurm job {handle.external_id} ") == state.summary["starts"]


def test_preempted_job_is_requeued_and_resumes(slurm_env: dict[str, str], tmp_path: Path) -> None:
    # the low-priority job takes the whole node; a job in the high-priority partition preempts it
    low = make_runner(tmp_path, slurm_env["partition"], cpus=2)
    high = make_runner(tmp_path, f"{slurm_env['partition']}-high", cpus=2)
    # preemption kills the victim KillWait (10 s) after SIGTERM: give it more work than that
    victim = make_item(tmp_path, "victim", 1, steps=30, step_s=1.0)
    (victim_handle,) = low.submit([victim])
    counter = Path(victim.workdir) / "counter.json"
    deadline = time.monotonic() + 60
    while not (counter.exists() and json.loads(counter.read_text())["done"] >= 2):
        assert time.monotonic() < deadline, "victim never made progress"
        time.sleep(0.5)
    (urgent_handle,) = high.submit([make_item(tmp_path, "urgent", 2, steps=2, step_s=0.5)])
    deadline = time.monotonic() + 300
    while True:
        victim_state, urgent_state = low.poll([victim_handle])[0], high.poll([urgent_handle])[0]
        if victim_state.phase in FINISHED and urgent_state.phase in FINISHED:
            break
        assert time.monotonic() < deadline, (victim_state, urgent_state)
        time.sleep(1.0)
    assert urgent_state.phase is Phase.SUCCEEDED, urgent_state
    assert victim_state.phase is Phase.SUCCEEDED, victim_state
    assert victim_state.summary["done"] == 30
    assert victim_state.summary["starts"] == 2
    assert victim_state.summary["restart_count"] == 1
    assert 0 < victim_state.summary["executed_last_start"] < 28  # resumed, not restarted


def test_reattach_from_fresh_runner_without_duplicates(
    slurm_env: dict[str, str], tmp_path: Path
) -> None:
    since = time.strftime("%Y-%m-%dT%H:%M:%S", time.localtime(time.time() - 60))
    job_name = f"reattach{os.getpid()}x{int(time.time())}"
    first = make_runner(tmp_path, slurm_env["partition"], job_name=job_name)
    items = [make_item(tmp_path, f"r{i}", i, steps=8, step_s=1.0) for i in range(2)]
    submitted = first.submit(items)
    wait_for(first, submitted, {Phase.RUNNING, Phase.QUEUED}, timeout_s=30)
    del first
    stored = [
        Handle(
            task_id=h.task_id,
            attempt=h.attempt,
            external_id=h.external_id,
            data=json.loads(json.dumps(h.data)),
        )
        for h in submitted
    ]
    second = make_runner(tmp_path, slurm_env["partition"], job_name=job_name)
    assert all(second.reattach(h) for h in stored)
    assert not second.reattach(
        Handle(task_id="x", attempt=1, external_id="99999999", data=stored[0].data)
    )
    states = wait_for(second, stored, FINISHED)
    assert [s.phase for s in states] == [Phase.SUCCEEDED] * 2
    assert [s.summary["starts"] for s in states] == [1, 1]
    expected = sorted(h.external_id for h in stored)
    jobs = sacct_jobs(f"{job_name}-{KIND}", since, expected)
    assert jobs == expected, jobs


def test_unknown_partition_is_a_clear_error(slurm_env: dict[str, str], tmp_path: Path) -> None:
    runner = make_runner(tmp_path, "no-such-partition")
    with pytest.raises(RunnerError, match="partition 'no-such-partition'.*does not exist.*ci"):
        runner.submit([make_item(tmp_path, "p", 1)])


def test_unsatisfiable_request_is_a_clear_error(slurm_env: dict[str, str], tmp_path: Path) -> None:
    runner = make_runner(tmp_path, slurm_env["partition"], kinds={KIND: {"cpus": 512}})
    assert "512 cpus" in (runner.can_run(Resources(), kind=KIND) or "")
    with pytest.raises(RunnerError, match="cannot satisfy.*512 cpus"):
        runner.submit([make_item(tmp_path, "big", 1)])
    # a request sinfo cannot judge (an unknown gres type) is refused by sbatch itself
    odd = make_runner(tmp_path, slurm_env["partition"], gpu_type="h900")
    with pytest.raises(RunnerError, match="cannot satisfy.*gpus=1"):
        odd.submit([make_item(tmp_path, "odd", 1, gpus=1)])


def test_unreachable_controller_is_unavailable(
    slurm_env: dict[str, str], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    conf = Path(os.environ["SLURM_CONF"])
    text = conf.read_text()
    text = "\n".join(
        line
        for line in text.splitlines()
        if not line.startswith(("SlurmctldPort=", "MessageTimeout="))
    )
    broken = tmp_path / "etc" / "slurm.conf"
    broken.parent.mkdir()
    broken.write_text(text + "\nSlurmctldPort=1\nMessageTimeout=2\n")
    for name in ("gres.conf",):
        shutil.copy(conf.parent / name, broken.parent / name)
    monkeypatch.setenv("SLURM_CONF", str(broken))
    runner = make_runner(tmp_path, slurm_env["partition"])
    handle = Handle(
        task_id="t",
        attempt=1,
        external_id="1",
        data={"folder": str(tmp_path / "slurm" / "%j"), "submitted_at": 0.0},
    )
    with pytest.raises(RunnerUnavailable, match="not reachable"):
        runner.poll([handle])
    with pytest.raises(RunnerUnavailable):
        runner.submit([make_item(tmp_path, "u", 1)])
