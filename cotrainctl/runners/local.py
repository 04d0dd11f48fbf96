"""The local runner: a pool of worker processes with CPU and GPU slots.

CPU tasks go to long-lived pooled workers (no start-up cost per task) that see no GPU
(``CUDA_VISIBLE_DEVICES=""``). A GPU task gets a fresh worker whose ``CUDA_VISIBLE_DEVICES``
lists the GPU slots it was given; that worker exits after the task. A worker that dies
mid-task (killed, out of memory) is reported as LOST and replaced; an idle one that died is
replaced before it is given work.

Two watchdogs end attempts that would otherwise hold a slot forever: a task past its time
limit (``time_min`` of its resources × ``time_limit_factor``) and a task whose heartbeat (its
``progress.json``) has not moved for ``stall_min`` minutes. Both kill the worker and report the
attempt FAILED with the reason, so it counts against the task's retries like any failure.
"""

from __future__ import annotations

import json
import os
import select
import subprocess
import sys
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator

from cotrainctl.runners.base import Handle, Phase, Runner, WorkItem, WorkState
from cotrainctl.runners.worker import PARENT_PID_ENV
from cotrainctl.tasks.base import Resources
from cotrainctl.train.trackers import TrackerError, parse_trackers
from cotrainctl.workdir import PROGRESS_FILE

#: how often the watchdogs (time limit, heartbeat) look at the busy tasks
WATCH_INTERVAL_S = 1.0


class LocalProfile(BaseModel):
    """``runners/local.yaml``."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    type: Literal["local"] = "local"
    cpus: int | Literal["auto"] = Field("auto", description="CPU slots (auto: all cores).")
    gpus: int | Literal["auto"] = Field("auto", description="GPU slots (auto: count devices).")
    memory_gb: float | Literal["auto"] = "auto"
    lease_s: float = Field(60.0, gt=0, description="Coordinator lease length.")
    overrides: dict[str, dict[str, float]] = Field(
        default_factory=dict, description="Per-kind resource overrides, e.g. train: {cpus: 2}.")
    time_limit_factor: float = Field(
        2.0, ge=0, description="Kill a task after this many times its time_min (0: never). "
                               "Task kinds estimate time_min; the factor leaves room for a "
                               "busy machine.")
    stall_min: float = Field(
        30.0, ge=0, description="Kill a task whose heartbeat has not moved for this many "
                                "minutes (0: never).")
    trackers: tuple[str, ...] | None = Field(
        None, description="Experiment trackers of the trainings (tensorboard, mlflow, wandb) "
                          "when neither --tracker nor COTRAINCTL_TRACKERS says.")

    @field_validator("trackers", mode="before")
    @classmethod
    def _trackers(cls, value: Any) -> Any:
        return profile_trackers(value)


def profile_trackers(value: Any) -> tuple[str, ...] | None:
    """A profile's ``trackers:`` (a list or ``"a,b"``) as known names; None when not given."""
    if value is None:
        return None
    if not isinstance(value, (str, list, tuple)):
        raise ValueError(f"trackers: give a list of names, got {value!r}")
    try:
        return tuple(parse_trackers(value))
    except TrackerError as error:
        raise ValueError(str(error)) from None


def count_gpus() -> int:
    """Visible NVIDIA GPUs, without importing torch."""
    visible = os.environ.get("CUDA_VISIBLE_DEVICES")
    if visible is not None:
        return len([v for v in visible.split(",") if v.strip()])
    return len([p for p in Path("/dev").glob("nvidia[0-9]*")])


def _memory_gb() -> float:
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") / 2**30
    except (ValueError, OSError):
        return 8.0


@dataclass
class _Worker:
    proc: subprocess.Popen[str]
    gpu_ids: tuple[int, ...] = ()
    buffer: str = ""
    current: tuple[str, int] | None = None  # (task id, attempt)
    answers: list[dict] = field(default_factory=list)
    started: float = 0.0  # monotonic time the current task was handed over
    item: WorkItem | None = None

    def read(self) -> None:
        assert self.proc.stdout is not None
        fd = self.proc.stdout.fileno()
        while True:
            try:
                chunk = os.read(fd, 65536)
            except BlockingIOError:
                break
            if not chunk:
                break
            self.buffer += chunk.decode()
        *lines, self.buffer = self.buffer.split("\n")
        for line in lines:
            if line.strip():
                self.answers.append(json.loads(line))


class LocalRunner(Runner):
    name = "local"

    def __init__(self, profile: LocalProfile | None = None) -> None:
        self.profile = profile or LocalProfile()
        auto_cpus = os.cpu_count() or 1
        self._cpus = auto_cpus if self.profile.cpus == "auto" else int(self.profile.cpus)
        self._gpus = count_gpus() if self.profile.gpus == "auto" else int(self.profile.gpus)
        self._memory = _memory_gb() if self.profile.memory_gb == "auto" else self.profile.memory_gb
        self._idle: list[_Worker] = []
        self._busy: dict[tuple[str, int], _Worker] = {}
        self._free_gpus = list(range(self._gpus))
        self._finished: dict[tuple[str, int], WorkState] = {}
        #: idle workers found dead and replaced (killed, out of memory) since start
        self.replaced_workers = 0
        self._last_watch = 0.0

    def capacity(self) -> Resources:
        return Resources(cpus=self._cpus, gpus=self._gpus, memory_gb=self._memory)

    # -- workers ---------------------------------------------------------------------------------
    def set_task_env(self, env: Mapping[str, str]) -> None:
        """Tasks get ``env`` from now on; idle pooled workers started with another one are
        retired (a worker's environment is fixed when it starts)."""
        if dict(env) != dict(self.task_env):
            for worker in self._idle:
                self._stop(worker)
            self._idle.clear()
        super().set_task_env(env)

    def _spawn(self, gpu_ids: tuple[int, ...] = ()) -> _Worker:
        env = {**os.environ, **self.task_env,
               "CUDA_VISIBLE_DEVICES": ",".join(str(g) for g in gpu_ids),
               PARENT_PID_ENV: str(os.getpid())}
        proc = subprocess.Popen([sys.executable, "-m", "cotrainctl.runners.worker"],
                                stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
                                env=env, start_new_session=False)
        assert proc.stdout is not None
        os.set_blocking(proc.stdout.fileno(), False)
        return _Worker(proc, gpu_ids)

    def warm_up(self, n: int | None = None) -> None:
        """Start ``n`` pooled workers now (default: one per CPU slot)."""
        while len(self._idle) + len(self._busy) < (n or self._cpus):
            self._idle.append(self._spawn())

    def submit(self, items: Sequence[WorkItem]) -> list[Handle]:
        handles = []
        for item in items:
            if item.resources.gpus > 0:
                gpus = tuple(self._free_gpus[: item.resources.gpus])
                del self._free_gpus[: item.resources.gpus]
                worker = self._spawn(gpus)
                self._hand_over(worker, item)
            else:
                worker = self._pooled_worker(item)
            key = (item.task_id, item.attempt)
            self._busy[key] = worker
            handles.append(Handle(item.task_id, item.attempt, external_id=str(worker.proc.pid),
                                  data={"pid": worker.proc.pid}))
        return handles

    @staticmethod
    def _hand_over(worker: _Worker, item: WorkItem) -> None:
        """Send ``item`` to ``worker``; BrokenPipeError if the worker is gone."""
        assert worker.proc.stdin is not None
        worker.proc.stdin.write(item.model_dump_json() + "\n")
        worker.proc.stdin.flush()
        worker.current = (item.task_id, item.attempt)
        worker.item = item
        worker.started = time.monotonic()

    def _pooled_worker(self, item: WorkItem) -> _Worker:
        """An idle worker that took ``item``: dead idle workers (killed, out of memory) are
        discarded and replaced, so their death costs no task."""
        while self._idle:
            worker = self._idle.pop()
            if worker.proc.poll() is None:
                try:
                    self._hand_over(worker, item)
                    return worker
                except (BrokenPipeError, OSError):
                    pass
            self.replaced_workers += 1
            self._stop(worker)
        worker = self._spawn()
        self._hand_over(worker, item)
        return worker

    def _overdue(self, worker: _Worker, now: float) -> str | None:
        """Why the worker's task must be stopped (time limit, stalled heartbeat), or None."""
        item = worker.item
        if item is None:
            return None
        elapsed = now - worker.started
        factor = self.profile.time_limit_factor
        if factor > 0 and elapsed > item.resources.time_min * 60 * factor:
            return (f"exceeded its time limit: ran {elapsed / 60:.1f} min, limit "
                    f"{item.resources.time_min} min × time_limit_factor {factor:g} (raise "
                    "time_min in the runner profile's overrides, or time_limit_factor)")
        if self.profile.stall_min > 0:
            try:
                beat = os.stat(Path(item.workdir) / PROGRESS_FILE).st_mtime
                silent = max(0.0, time.time() - beat)
            except OSError:
                silent = elapsed  # no heartbeat yet: silent since the start
            silent = min(silent, elapsed)  # a heartbeat of an earlier attempt does not count
            if silent > self.profile.stall_min * 60:
                return (f"stalled: no heartbeat for {silent / 60:.1f} min (stall_min "
                        f"{self.profile.stall_min:g} in the runner profile)")
        return None

    def _collect(self) -> None:
        now = time.monotonic()
        # the watchdogs stat each busy task's heartbeat file: once a second is enough
        watch = now - self._last_watch >= WATCH_INTERVAL_S
        if watch:
            self._last_watch = now
        for key, worker in list(self._busy.items()):
            worker.read()
            answer = next((a for a in worker.answers
                           if (a.get("task_id"), a.get("attempt")) == key), None)
            if answer is not None:
                worker.answers.clear()
                state = (WorkState(Phase.SUCCEEDED, 0, summary=answer["summary"]) if answer["ok"]
                         else WorkState(Phase.FAILED, 1, message=answer["error"]))
                self._finish(key, worker, state, reuse=not worker.gpu_ids)
            elif worker.proc.poll() is not None:
                code = worker.proc.returncode
                self._finish(key, worker, WorkState(
                    Phase.LOST, code, message=f"worker process {worker.proc.pid} died "
                                              f"(exit code {code})"), reuse=False)
            elif watch and (reason := self._overdue(worker, now)) is not None:
                worker.proc.kill()
                worker.proc.wait()
                self._finish(key, worker, WorkState(Phase.FAILED, worker.proc.returncode,
                                                    message=reason), reuse=False)

    def _finish(self, key: tuple[str, int], worker: _Worker, state: WorkState, *,
                reuse: bool) -> None:
        del self._busy[key]
        self._finished[key] = state
        self._free_gpus.extend(worker.gpu_ids)
        worker.current = None
        worker.item = None
        if reuse:
            self._idle.append(worker)
        else:
            self._stop(worker)

    def poll(self, handles: Sequence[Handle]) -> list[WorkState]:
        self._collect()
        states = []
        for h in handles:
            key = (h.task_id, h.attempt)
            if key in self._finished:
                states.append(self._finished[key])
            elif key in self._busy:
                states.append(WorkState(Phase.RUNNING))
            else:
                states.append(WorkState(Phase.LOST, message="unknown to this runner"))
        return states

    def wait(self, timeout: float) -> None:
        """Return as soon as a busy worker writes an answer (or exits), else after ``timeout``."""
        fds = [w.proc.stdout.fileno() for w in self._busy.values() if w.proc.stdout is not None]
        if not fds:
            time.sleep(timeout)
            return
        select.select(fds, [], [], timeout)

    def cancel(self, handle: Handle) -> None:
        key = (handle.task_id, handle.attempt)
        worker = self._busy.get(key)
        if worker is None:
            return
        worker.proc.kill()
        worker.proc.wait()
        self._finish(key, worker, WorkState(Phase.CANCELLED, worker.proc.returncode,
                                            message="cancelled"), reuse=False)

    @staticmethod
    def _stop(worker: _Worker) -> None:
        if worker.proc.poll() is None:
            if worker.proc.stdin is not None:
                try:
                    worker.proc.stdin.close()
                except BrokenPipeError:
                    pass
            try:
                worker.proc.wait(timeout=2)
            except subprocess.TimeoutExpired:
                worker.proc.kill()
                worker.proc.wait()

    def close(self) -> None:
        for worker in list(self._busy.values()):
            worker.proc.kill()
            worker.proc.wait()
        for worker in self._idle:
            self._stop(worker)
        self._idle.clear()
        self._busy.clear()

    def kill_worker(self, task_id: str, attempt: int) -> int:
        """Kill the worker running a task (tests and fault injection). Returns its pid."""
        worker = self._busy[(task_id, attempt)]
        worker.proc.kill()
        return worker.proc.pid
