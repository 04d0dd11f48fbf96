"""The Slurm runner: each task is a Slurm job submitted through submitit.

* Items of one kind with the same resource request, submitted together, go out as one job array
  (``--array=0-N%P``, P = ``array_parallelism``).
* A job runs :func:`cotrainctl.tasks.execute.execute` and writes its outcome as JSON
  (``slurm-result.<attempt>.json`` in the task's workdir: the summary, or the error and its
  traceback); only the coordinator writes the store, from :meth:`SlurmRunner.poll`. The
  coordinator never unpickles what a job wrote (submitit's own result pickle is left unread):
  whoever can write the job folders could otherwise run code in the coordinator.
* The job's callable is :class:`SlurmWork`, a submitit ``Checkpointable``: on a time limit or
  preemption signal submitit requeues the same call, and the task resumes from the checkpoints
  in its own workdir (a published task is never run twice: ``execute`` returns its manifest).
* Handles carry the Slurm job id (``external_id``) and the submitit folder (``data``), so a new
  coordinator can :meth:`SlurmRunner.reattach` to jobs an earlier one submitted.
* ``poll`` reconciles with the scheduler on every call: squeue for live jobs, sacct for
  finished ones. A job cancelled through this runner is CANCELLED; one killed behind its back
  (an external ``scancel``, a node failure) is LOST, which the coordinator retries.
"""

from __future__ import annotations

import json
import os
import shlex
import socket
import sys
import time
import traceback
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import cloudpickle
import submitit

from cotrainctl.errors import RunnerError, RunnerUnavailable
from cotrainctl.fsutil import atomic_write_text
from cotrainctl.runners._slurm_commands import (
    FAILED_STATES,
    QUEUED_STATES,
    RUNNING_STATES,
    JobRecord,
    PartitionInfo,
    cancel_job,
    is_unreachable_message,
    is_unsatisfiable_message,
    query_jobs,
    query_partitions,
    run_command,
)
from cotrainctl.runners._slurm_profile import (
    JobRequest,
    SlurmProfile,
    load_profile,
    resolve_request,
)
from cotrainctl.runners.base import FINISHED, Handle, Phase, Runner, WorkItem, WorkState
from cotrainctl.tasks.base import Resources
from cotrainctl.tasks.execute import execute
from cotrainctl.tasks.registry import SHIPPED_KINDS, get_kind, register
from cotrainctl.workdir import SLURM_RESULT_FILE

__all__ = ["SlurmProfile", "SlurmRunner", "SlurmWork", "load_profile", "scancel_jobs"]

#: capacity reported for a cluster: large, the scheduler does the real accounting
CLUSTER_SLOTS = 1_000_000
PARTITION_CACHE_S = 300.0


class SlurmWork(submitit.helpers.Checkpointable):
    """The callable a Slurm job runs: one attempt of one task.

    ``kind_class`` carries a kind that is not shipped with cotrainctl (a notebook's or a test's
    own kind) into the job, where the registry would not otherwise know it.
    """

    def __init__(self, item: dict[str, Any], kind_class: type | None = None) -> None:
        self.item = item
        self.kind_class = kind_class

    def __call__(self) -> dict[str, Any]:
        if self.kind_class is not None:
            register(self.kind_class, self.item["kind"])
        item = WorkItem.model_validate(self.item)
        saved = _redirect_output(item.log_path)
        result = result_path(item.workdir, item.attempt)
        try:
            print(_job_header(item), flush=True)
            summary = execute(item)
            write_result(result, {"ok": True, "summary": summary})
            return summary
        except Exception:
            trace = traceback.format_exc()
            print(trace, end="", flush=True)  # into the task's log
            write_result(result, {"ok": False, "error": trace})
            raise
        finally:
            _restore_output(saved)


RESULT_FILE = SLURM_RESULT_FILE


def result_path(workdir: str | Path, attempt: int) -> Path:
    """Where a job writes the outcome of one attempt (JSON, read by the coordinator)."""
    return Path(workdir) / RESULT_FILE.format(attempt=attempt)


def write_result(path: Path, outcome: dict[str, Any]) -> None:
    """Write an attempt's outcome atomically (a reader never sees half a file)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(path, json.dumps(outcome, default=str))


def read_result(path: Path) -> dict[str, Any] | None:
    """An attempt's outcome, or None when the job has not written one (or it is unreadable)."""
    try:
        outcome = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return outcome if isinstance(outcome, dict) and isinstance(outcome.get("ok"), bool) else None


def _redirect_output(log_path: str) -> tuple[int, int]:
    """Point fds 1 and 2 at the task's log (C extensions included); returns the old fds."""
    Path(log_path).parent.mkdir(parents=True, exist_ok=True)
    sys.stdout.flush()
    sys.stderr.flush()
    saved = (os.dup(1), os.dup(2))
    fd = os.open(log_path, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
    os.dup2(fd, 1)
    os.dup2(fd, 2)
    os.close(fd)
    return saved


def _restore_output(saved: tuple[int, int]) -> None:
    sys.stdout.flush()
    sys.stderr.flush()
    for target, fd in zip((1, 2), saved, strict=True):
        os.dup2(fd, target)
        os.close(fd)


def _job_header(item: WorkItem) -> str:
    """The first line an attempt writes into the task's log: where and as which job it runs."""
    array_job = os.environ.get("SLURM_ARRAY_JOB_ID")
    job_id = (
        f"{array_job}_{os.environ.get('SLURM_ARRAY_TASK_ID')}"
        if array_job
        else os.environ.get("SLURM_JOB_ID", "?")
    )
    return (
        f"[{time.strftime('%Y-%m-%d %H:%M:%S')}] task {item.task_id} attempt {item.attempt}: "
        f"slurm job {job_id} on {socket.gethostname()} "
        f"(restart {os.environ.get('SLURM_RESTART_COUNT', '0')}), "
        f"job logs in {os.environ.get('SUBMITIT_FOLDER', '?')}"
    )


def scancel_jobs(job_ids: Sequence[str]) -> int:
    """scancel these jobs (or array elements) in one call; returns how many were asked.

    Raises:
        RunnerError: scancel is not installed or refused.
        RunnerUnavailable: the controller cannot be reached.
    """
    ids = sorted({job_id for job_id in job_ids if job_id})
    if ids:
        run_command(["scancel", *ids])
    return len(ids)


def _kind_payload(kind: str) -> type | None:
    """The kind class to ship with the job when the job's registry would not know the kind.

    Raises:
        UsageError: the kind is not registered here either.
    """
    if kind in SHIPPED_KINDS:
        return None
    target = type(get_kind(kind))
    module = sys.modules.get(target.__module__)
    if module is not None and target.__module__ != "__main__":
        # test and notebook modules are often not importable from the job's working directory
        cloudpickle.register_pickle_by_value(module)
    return target


class SlurmRunner(Runner):
    """Runs work items as Slurm jobs through submitit. See the module docstring for the behaviour.

    Args:
        profile: the validated profile.
        store_root: the store's root folder; a relative ``profile.folder`` lives under it. It
            must be on a filesystem that the compute nodes see at the same path.
    """

    name = "slurm"

    def __init__(self, profile: SlurmProfile, store_root: Path | str) -> None:
        self.profile = profile
        self.store_root = Path(store_root).absolute()
        self.folder = profile.folder_path(self.store_root).absolute()
        self._finished: dict[str, WorkState] = {}
        self._cancel_requested: set[str] = set()
        self._last_states: dict[str, WorkState] = {}
        self._last_poll = float("-inf")
        self._partitions: dict[str, PartitionInfo] | None = None
        self._partitions_at = 0.0

    @classmethod
    def from_profile(cls, fields: dict[str, Any], store_root: Path) -> SlurmRunner:
        """Build a runner from a profile's fields as read from YAML (``type: slurm`` allowed).

        Raises:
            UsageError: a field is unknown or has a bad value.
        """
        return cls(load_profile(dict(fields)), store_root)

    # -- resources ----------------------------------------------------------------------------
    def capacity(self) -> Resources:
        """A cluster's capacity is not the runner's concern: report a large one."""
        return Resources(
            cpus=CLUSTER_SLOTS,
            gpus=CLUSTER_SLOTS,
            memory_gb=float(CLUSTER_SLOTS),
            time_min=CLUSTER_SLOTS,
        )

    def partitions(self, refresh: bool = False) -> dict[str, PartitionInfo]:
        """The cluster's partitions (cached for a few minutes)."""
        stale = time.monotonic() - self._partitions_at > PARTITION_CACHE_S
        if self._partitions is None or refresh or stale:
            self._partitions = query_partitions()
            self._partitions_at = time.monotonic()
        return self._partitions

    def _partition_for(self, request: JobRequest) -> PartitionInfo:
        partitions = self.partitions()
        if request.partition is None:
            default = [p for p in partitions.values() if p.is_default]
            if not default:
                raise RunnerError(
                    "the cluster has no default partition; set `partition:` in the "
                    f"slurm runner profile (partitions: {', '.join(sorted(partitions))})"
                )
            return default[0]
        if request.partition not in partitions:
            raise RunnerError(
                f"partition '{request.partition}' (kind {request.kind}) does not exist "
                f"on this cluster; partitions: {', '.join(sorted(partitions)) or 'none'}"
            )
        return partitions[request.partition]

    def check_request(self, request: JobRequest) -> str | None:
        """None if some node of the request's partition can run it, else why not.

        Raises:
            RunnerError: the partition does not exist.
            RunnerUnavailable: sinfo cannot reach the controller.
        """
        part = self._partition_for(request)
        problems = []
        if request.cpus > part.max_cpus:
            problems.append(f"{request.cpus} cpus (largest node: {part.max_cpus})")
        if request.gpus > part.max_gpus:
            problems.append(f"{request.gpus} gpus (largest node: {part.max_gpus})")
        if request.memory_mb > part.max_memory_mb:
            problems.append(
                f"{request.memory_mb} MB memory (largest node: {part.max_memory_mb} MB)"
            )
        if part.max_time_min is not None and request.time_min > part.max_time_min:
            problems.append(f"{request.time_min} min (partition limit: {part.max_time_min} min)")
        if not problems:
            return None
        return (
            f"kind {request.kind} asks partition {part.name} for "
            + ", ".join(problems)
            + "; lower the request or override it under `kinds:` in the slurm profile"
        )

    def can_run(self, resources: Resources, kind: str = "") -> str | None:
        """None if the request fits a node of the partition, else a message saying why not.

        When the scheduler cannot be asked right now, says None and leaves it to ``submit``.
        """
        request = resolve_request(self.profile, kind, resources)
        try:
            return self.check_request(request)
        except RunnerUnavailable:
            return None
        except RunnerError as error:
            return str(error)

    # -- submission ---------------------------------------------------------------------------
    def _executor(self, request: JobRequest) -> Any:
        self.folder.mkdir(parents=True, exist_ok=True)
        try:
            executor = submitit.SlurmExecutor(
                folder=self.folder / "%j",
                max_num_timeout=self.profile.max_requeues,
                python=self.profile.python,
            )
        except RuntimeError as error:
            raise RunnerError(
                f"cannot use Slurm from this machine: {error} "
                "(the Slurm runner needs sbatch and srun on PATH)"
            ) from None
        params: dict[str, Any] = {
            "job_name": f"{self.profile.job_name}-{request.kind}",
            "time": request.time_min,
            "cpus_per_task": request.cpus,
            "mem": f"{request.memory_mb}M",
            "nodes": 1,
            "ntasks_per_node": 1,
            "signal_delay_s": self.profile.signal_delay_s,
            "array_parallelism": self.profile.array_parallelism,
            "use_srun": self.profile.use_srun,
            "wckey": "cotrainctl",
        }
        optional = {
            "partition": request.partition,
            "account": request.account,
            "qos": request.qos,
            "gres": request.gres(),
        }
        params.update({key: value for key, value in optional.items() if value is not None})
        setup = self.setup_lines()
        if setup:
            params["setup"] = setup
        extra = self.profile.sbatch_options()
        if extra:
            params["additional_parameters"] = extra
        executor.update_parameters(**params)
        return executor

    def setup_lines(self) -> list[str]:
        """The job script's first shell lines: :attr:`task_env` exported (sbatch passes the
        coordinator's environment on only where the cluster lets it), then the profile's
        ``setup``."""
        exports = [f"export {name}={shlex.quote(value)}"
                   for name, value in sorted(self.task_env.items())]
        return [*exports, *self.profile.setup]

    def _submission_error(self, error: Exception, request: JobRequest) -> RunnerError:
        text = str(error).strip()
        if is_unreachable_message(text):
            return RunnerUnavailable(f"Slurm is not reachable (sbatch): {text}")
        if "invalid partition" in text.lower():
            try:
                names = ", ".join(sorted(self.partitions(refresh=True))) or "none"
            except RunnerError:
                names = "unknown"
            return RunnerError(
                f"partition '{request.partition}' (kind {request.kind}) does not "
                f"exist on this cluster; partitions: {names}"
            )
        if is_unsatisfiable_message(text):
            return RunnerError(
                f"Slurm cannot satisfy the request of kind {request.kind} "
                f"({request.describe()}): {text}"
            )
        return RunnerError(f"sbatch refused kind {request.kind} ({request.describe()}): {text}")

    def _submit_group(self, request: JobRequest, items: Sequence[WorkItem]) -> list[Handle]:
        executor = self._executor(request)
        payload = _kind_payload(request.kind)
        works = [SlurmWork(item.model_dump(mode="json"), payload) for item in items]
        try:
            if len(works) == 1:
                jobs = [executor.submit(works[0])]
            else:
                with executor.batch():
                    jobs = [executor.submit(work) for work in works]
        except FileNotFoundError:
            raise RunnerError("Slurm client 'sbatch' not found on PATH") from None
        except Exception as error:  # submitit wraps sbatch's stderr in FailedJobError
            raise self._submission_error(error, request) from None
        now = time.time()
        return [
            Handle(
                task_id=item.task_id,
                attempt=item.attempt,
                external_id=str(job.job_id),
                data={
                    "folder": str(self.folder / "%j"),
                    "result": str(result_path(item.workdir, item.attempt)),
                    "kind": request.kind,
                    "submitted_at": now,
                    "request": request.describe(),
                },
            )
            for item, job in zip(items, jobs, strict=True)
        ]

    def submit(self, items: Sequence[WorkItem]) -> list[Handle]:
        """Submit the items; same kind and request → one job array. Handles keep item order.

        Raises:
            RunnerError: a partition does not exist or a request cannot be satisfied.
            RunnerUnavailable: the controller cannot be reached (nothing of that group was
                submitted; groups before it were).
        """
        groups: dict[JobRequest, list[int]] = {}
        for index, item in enumerate(items):
            request = resolve_request(self.profile, item.kind, item.resources)
            groups.setdefault(request, []).append(index)
        for request in groups:
            problem = self.check_request(request)
            if problem is not None:
                raise RunnerError(f"Slurm cannot satisfy the request: {problem}")
        handles: list[Handle | None] = [None] * len(items)
        size = self.profile.max_array_size
        for request, indices in groups.items():
            for start in range(0, len(indices), size):
                chunk = indices[start : start + size]
                for index, handle in zip(
                    chunk, self._submit_group(request, [items[i] for i in chunk]), strict=True
                ):
                    handles[index] = handle
        return [handle for handle in handles if handle is not None]

    # -- state --------------------------------------------------------------------------------
    def _job(self, handle: Handle) -> Any:
        folder = handle.data.get("folder") or str(self.folder / "%j")
        return submitit.SlurmJob(folder=folder, job_id=handle.external_id)

    def _log_tail(self, job: Any) -> str:
        lines: list[str] = []
        for path in (job.paths.stderr, job.paths.stdout):
            if path.exists():
                with open(path, errors="replace") as fh:
                    lines = fh.read().splitlines()[-self.profile.log_tail_lines :]
                if lines:
                    break
        return "\n".join(lines)

    def _result_path(self, handle: Handle) -> Path:
        """The attempt's JSON outcome (handles from before it was recorded: the default place)."""
        recorded = handle.data.get("result")
        if recorded:
            return Path(recorded)
        return result_path(self.store_root / "work" / handle.task_id, handle.attempt)

    def _from_result(self, handle: Handle, outcome: dict[str, Any]) -> WorkState:
        if outcome["ok"]:
            return WorkState(Phase.SUCCEEDED, exit_code=0, summary=dict(outcome.get("summary")
                                                                        or {}),
                             external_state="COMPLETED")
        trace = str(outcome.get("error", "")).strip().splitlines()[-self.profile.log_tail_lines :]
        return WorkState(
            Phase.FAILED,
            exit_code=1,
            external_state="FAILED",
            message=f"slurm job {handle.external_id} raised:\n" + "\n".join(trace),
        )

    def _from_record(self, handle: Handle, job: Any, record: JobRecord | None) -> WorkState:
        job_id = handle.external_id
        if record is None:
            age = time.time() - float(handle.data.get("submitted_at", 0.0))
            if age < self.profile.unknown_grace_s:  # accounting lags behind sbatch
                return WorkState(Phase.QUEUED, external_state="SUBMITTED")
            return WorkState(
                Phase.LOST,
                external_state="UNKNOWN",
                message=f"slurm job {job_id} is unknown to squeue and sacct",
            )
        state = record.base_state
        if state == "PREEMPTED" and record.source == "sacct":
            return WorkState(
                Phase.LOST,
                exit_code=record.exit_code,
                external_state=record.state,
                message=f"slurm job {job_id} was preempted and not requeued",
            )
        if state in QUEUED_STATES:
            return WorkState(Phase.QUEUED, external_state=record.state, message=record.reason)
        if state in RUNNING_STATES:
            return WorkState(Phase.RUNNING, external_state=record.state)
        exit_code = (
            record.exit_code
            if record.exit_code
            else (128 + record.signal if record.signal else record.exit_code)
        )
        tail = self._log_tail(job)
        detail = f"\n--- job log tail ---\n{tail}" if tail else ""
        if state == "CANCELLED":
            if job_id in self._cancel_requested or handle.data.get("cancel_requested"):
                return WorkState(
                    Phase.CANCELLED,
                    exit_code=exit_code,
                    external_state=record.state,
                    message=f"slurm job {job_id} cancelled",
                )
            return WorkState(
                Phase.LOST,
                exit_code=exit_code,
                external_state=record.state,
                message=f"slurm job {job_id} was killed outside cotrainctl "
                f"({record.state}){detail}",
            )
        if state == "COMPLETED":
            return WorkState(
                Phase.FAILED,
                exit_code=exit_code,
                external_state=record.state,
                message=f"slurm job {job_id} completed without a result file "
                f"({self._result_path(handle)}){detail}",
            )
        reason = f", reason {record.reason}" if record.reason and record.reason != "None" else ""
        phase = Phase.FAILED if state in FAILED_STATES else Phase.LOST
        return WorkState(
            phase,
            exit_code=exit_code,
            external_state=record.state,
            message=f"slurm job {job_id} ended {record.state} with exit code "
            f"{exit_code}{reason}{detail}",
        )

    def poll(self, handles: Sequence[Handle]) -> list[WorkState]:
        """The state of each handle, reconciled with squeue and sacct.

        Raises:
            RunnerUnavailable: squeue or sacct cannot reach the scheduler (nothing is known to
                have failed; poll again later).
        """
        now = time.monotonic()
        known = all(h.external_id in self._last_states for h in handles)
        if known and now - self._last_poll < self.profile.poll_interval_s:
            # the coordinator polls many times a second; the scheduler is asked less often
            return [self._last_states[h.external_id] for h in handles]
        self._last_poll = now
        jobs = {h.external_id: self._job(h) for h in handles if h.external_id not in self._finished}
        results = {h.external_id: self._result_path(h) for h in handles}
        records = self._records({job_id: results[job_id] for job_id in jobs})
        states = []
        for handle in handles:
            job_id = handle.external_id
            if job_id in self._finished:
                states.append(self._finished[job_id])
                continue
            job = jobs[job_id]
            outcome = read_result(self._result_path(handle))
            if outcome is not None:
                state = self._from_result(handle, outcome)
                self._drop_requeued_copy(job_id, records.get(job_id))
            else:
                state = self._from_record(handle, job, records.get(job_id))
            if state.phase in FINISHED and state.phase is not Phase.LOST:
                self._finished[job_id] = state
            self._last_states[job_id] = state
            states.append(state)
        return states

    def _records(self, results: dict[str, Path]) -> dict[str, JobRecord]:
        """The scheduler's records of these jobs (job id → its result file). Jobs that left a
        result are asked about once (a requeue may have raced the result), but only jobs
        without one need an answer."""
        if any(read_result(path) is None for path in results.values()):
            return query_jobs(list(results))
        try:
            return query_jobs(list(results))
        except RunnerError:
            return {}

    def _drop_requeued_copy(self, job_id: str, record: JobRecord | None) -> None:
        """Cancel a job that already returned its result but was requeued (preempted while
        finishing): running it again would only find the published task and exit."""
        if record is not None and record.source == "squeue" and record.base_state in QUEUED_STATES:
            try:
                cancel_job(job_id)
            except RunnerError:
                pass  # the copy would only find the published task and exit

    def cancel(self, handle: Handle) -> None:
        """scancel the job; a later poll reports CANCELLED (or SUCCEEDED if it finished first)."""
        if not handle.external_id:
            raise RunnerError(f"task {handle.task_id} has no slurm job id to cancel")
        self._cancel_requested.add(handle.external_id)
        handle.data["cancel_requested"] = True
        cancel_job(handle.external_id)

    def reattach(self, handle: Handle) -> bool:
        """Whether a job an earlier coordinator submitted is still known (queued, running or done).

        Raises:
            RunnerUnavailable: the scheduler cannot be asked right now (do not resubmit).
        """
        if not handle.external_id or "folder" not in handle.data:
            return False
        if read_result(self._result_path(handle)) is not None:
            return True
        record = query_jobs([handle.external_id]).get(handle.external_id)
        if record is None:
            return False
        if record.base_state == "CANCELLED" and not handle.data.get("cancel_requested"):
            return False
        return True

    def close(self) -> None:
        """Nothing to release: jobs keep running on the cluster after the coordinator exits."""
