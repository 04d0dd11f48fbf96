"""Run one attempt of one task inside a worker: the same code for every runner.

``execute(item)`` validates the params, checks the inputs against their checksum manifests,
builds the :class:`TaskContext`, calls the kind, then publishes the outputs: a checksum
manifest is written (fsynced) into the staging folder and the folder is renamed atomically to
``artifact_dir``. A task whose artifact folder already holds an intact manifest is finished and
is not run again (idempotence across coordinators and requeued jobs).

Fencing: the coordinator holding a task's lease writes ``FENCE.json`` into the workdir, naming
the one attempt that may run. An execution of any other attempt refuses to start, stops itself
when the fence changes under it, and never publishes; a new execution waits until the previous
one in the same workdir has ended (``flock``), so two never overlap. An execution that waits
longer than :data:`EXEC_LOCK_WAIT_S` for that lock gives up with :class:`ExecLockBusyError`:
"busy, try later", which a coordinator re-queues without counting it as a failure.

Inputs are checked against the checksums the store recorded when their tasks succeeded (the
coordinator puts them in each input's reference, ``checksums`` and ``finished_at``, so a worker
needs no store access): a file rewritten together with its manifest is re-made, not consumed.
See :func:`cotrainctl.workdir.verify_recorded` for what is hashed and when.

Permanent failures: :func:`execute` is the one place where a task's exception is classified.
One that every attempt would repeat (:func:`permanent_reason`: params the kind refuses, bad
input — a ``UsageError`` such as a missing dataset or a corrupt checkpoint, a ``TaskError``
of the kind, a file missing outside the task's workdir) is raised again as a
:class:`~cotrainctl.errors.PermanentTaskError` whose last line marks it
(:func:`~cotrainctl.errors.permanent_line`); the coordinator fails such a task at once instead
of retrying it. Anything else — an I/O error anywhere in the chain of causes, a timeout,
running out of memory, a plain ``RuntimeError`` — is raised unchanged and keeps its retries.

A :class:`WorkItem` is what a runner hands a worker (JSON). This module belongs to the task
layer: runners import it, it never imports a runner. File names, manifests and the fence file
live in :mod:`cotrainctl.workdir` (re-exported here for existing callers).
"""

from __future__ import annotations

import json
import os
import re
import shutil
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import ExitStack, contextmanager, nullcontext
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ValidationError

from cotrainctl.errors import CotrainError, PermanentTaskError, UsageError, permanent_line
from cotrainctl.tasks.base import InputArtifact, Resources, TaskContext
from cotrainctl.tasks.registry import get_kind
from cotrainctl.train.memory import release_freed_memory
from cotrainctl.workdir import (  # noqa: F401  (re-exported: the execution's file contract)
    EXEC_LOCK,
    FENCE_FILE,
    FENCE_LOCK,
    FSYNC_ENV,
    MANIFEST_FILE,
    RESULT_FILE,
    STAGING,
    TMP_SUFFIX,
    flock,
    fsync_enabled,
    fsync_path,
    read_fence,
    read_finished,
    read_manifest,
    verify_manifest,
    verify_recorded,
    write_fence,
    write_manifest,
)

#: exit status of a worker that stops itself because a newer attempt took its task over
EXIT_SUPERSEDED = 75
FENCE_POLL_S = 0.5
#: how long an execution waits for the previous one in its workdir to end before it gives up
#: with :class:`ExecLockBusyError` (read at each execution: tests shorten it)
EXEC_LOCK_WAIT_S = 120.0
_CORRUPT_RE = re.compile(r"\(task ([0-9A-Za-z_.-]+)\) is corrupt")
_BUSY_RE = re.compile(r"\(task ([0-9A-Za-z_.-]+)\) is busy")


class WorkItem(BaseModel):
    """Everything a worker needs to run one attempt of one task. JSON-serialisable."""

    task_id: str
    kind: str
    params: dict[str, Any]
    #: role → {task_id, kind, params, path}, and from a coordinator also ``checksums``
    #: (path → [sha256, bytes] recorded in the store) and ``finished_at``
    inputs: dict[str, dict[str, Any]]
    workdir: str
    artifact_dir: str
    log_path: str
    resources: Resources
    attempt: int = 1


class CorruptInputError(RuntimeError):
    """A task's input does not match its checksum manifest; it must be re-made, not read.

    The message names the input as ``(task <id>) is corrupt`` so a coordinator can find it in a
    failure message from any runner (:func:`corrupt_inputs`).
    """

    def __init__(self, role: str, task_id: str, problems: list[str]) -> None:
        self.role, self.task_id, self.problems = role, task_id, problems
        more = f" (and {len(problems) - 1} more)" if len(problems) > 1 else ""
        super().__init__(f"input '{role}' (task {task_id}) is corrupt: {problems[0]}{more}")


class ExecLockBusyError(RuntimeError):
    """Another execution still holds the task's execution lock: try later; not a failure.

    Raised only while waiting for the lock, never for anything the task itself raises. The
    message names the task as ``(task <id>) is busy`` so a coordinator finds it in a failure
    message from any runner (:func:`busy_tasks`) and re-queues the task without counting it
    against the retry budget.
    """

    def __init__(self, task_id: str, waited_s: float) -> None:
        self.task_id = task_id
        super().__init__(f"(task {task_id}) is busy: another execution still holds its "
                         f"{EXEC_LOCK} after {waited_s:g} s; try later")


class SupersededError(RuntimeError):
    """A newer attempt of this task holds the workdir's fence: this one must not run or publish."""


def corrupt_inputs(message: str) -> list[str]:
    """Task ids that a failure message reports as corrupt inputs (see CorruptInputError)."""
    return list(dict.fromkeys(_CORRUPT_RE.findall(message or "")))


def busy_tasks(message: str) -> list[str]:
    """Task ids that a failure message reports as busy (see ExecLockBusyError)."""
    return list(dict.fromkeys(_BUSY_RE.findall(message or "")))


def verify_inputs(inputs: dict[str, InputArtifact], *, require_manifests: bool = True) -> None:
    """Raise :class:`CorruptInputError` for the first input that fails its checksums.

    An input with checksums recorded in the store (handed over by the coordinator) is checked
    against them (:func:`~cotrainctl.workdir.verify_recorded`: a stat per file and a
    comparison with its manifest, sha256 only of files changed since publication), so a file
    rewritten together with its ``MANIFEST.json`` is caught. One without (an old coordinator's
    work item, an input handed in by hand) is checked against its manifest, every file hashed.
    With ``require_manifests=False`` (:func:`run_inline`) a folder without a manifest is taken
    as it is; one with a manifest is still checked.
    """
    for role, artifact in inputs.items():
        if not require_manifests and not (Path(artifact.path) / MANIFEST_FILE).exists():
            continue
        if artifact.checksums:
            problems = verify_recorded(Path(artifact.path), artifact.checksums,
                                       artifact.finished_at)
        else:
            problems = verify_manifest(artifact.path)
        if problems:
            raise CorruptInputError(role, artifact.task_id, problems)


def _check_fence(item: WorkItem) -> None:
    fence = read_fence(Path(item.workdir))
    if fence is not None and fence.get("attempt") != item.attempt:
        raise SupersededError(f"attempt {item.attempt} of task {item.task_id} was superseded "
                              f"by attempt {fence.get('attempt')} ({fence.get('owner')})")


class _FenceWatch:
    """One thread per process that ends the process as soon as a newer attempt takes over.

    A paused coordinator cannot stop its worker; the worker stops itself instead, so two
    executions never share a workdir for longer than one poll. The thread is started once and
    follows whichever item ``watching`` names (a pooled worker runs many tasks).
    """

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.item: WorkItem | None = None
        self.thread: threading.Thread | None = None

    def _watch(self) -> None:
        while True:
            time.sleep(FENCE_POLL_S)
            with self.lock:
                if self.item is None:
                    continue
                try:
                    _check_fence(self.item)
                except SupersededError as exc:
                    sys.stderr.write(f"[cotrainctl] {exc}: stopping\n")
                    sys.stderr.flush()
                    os._exit(EXIT_SUPERSEDED)

    @contextmanager
    def watching(self, item: WorkItem) -> Iterator[None]:
        with self.lock:
            self.item = item
            if self.thread is None or not self.thread.is_alive():
                self.thread = threading.Thread(target=self._watch, name="fence-watch",
                                               daemon=True)
                self.thread.start()
        try:
            yield
        finally:
            with self.lock:
                self.item = None


_WATCH = _FenceWatch()


def _publish(item: WorkItem, staging: Path, summary: dict[str, Any]) -> None:
    """Manifest, then rename the staging folder into place, if this attempt holds the fence."""
    artifact_dir = Path(item.artifact_dir)
    write_manifest(staging, summary)
    artifact_dir.parent.mkdir(parents=True, exist_ok=True)
    with flock(Path(item.workdir) / FENCE_LOCK):
        _check_fence(item)
        if artifact_dir.exists():  # a torn publication: the manifest is checked below
            shutil.rmtree(artifact_dir)
        os.replace(staging, artifact_dir)
    fsync_path(artifact_dir)  # its entries, the manifest's included
    fsync_path(artifact_dir.parent)  # the rename


def _discard_torn(artifact_dir: Path) -> None:
    """Remove a published folder whose manifest is torn or whose files do not match it."""
    if artifact_dir.exists():
        trash = artifact_dir.with_name(f"{artifact_dir.name}.discarded.{os.getpid()}")
        os.replace(artifact_dir, trash)
        shutil.rmtree(trash, ignore_errors=True)


def build_context(item: WorkItem) -> TaskContext:
    workdir = Path(item.workdir)
    workdir.mkdir(parents=True, exist_ok=True)
    staging = workdir / STAGING
    staging.mkdir(exist_ok=True)
    (staging / MANIFEST_FILE).unlink(missing_ok=True)  # a crash between manifest and rename
    inputs = {
        role: InputArtifact(role=role, task_id=ref["task_id"], kind=ref["kind"],
                            params=ref["params"], path=Path(ref["path"]),
                            checksums=_checksums(ref.get("checksums")),
                            finished_at=ref.get("finished_at"))
        for role, ref in item.inputs.items()
    }
    return TaskContext(task_id=item.task_id, kind=item.kind, workdir=workdir, output_dir=staging,
                       inputs=inputs, resources=item.resources, attempt=item.attempt)


def _checksums(value: Any) -> dict[str, tuple[str, int]] | None:
    """An input reference's recorded checksums (JSON: path → [sha256, bytes]), or None."""
    if not isinstance(value, dict) or not value:
        return None
    return {str(name): (str(sha), int(size)) for name, (sha, size) in value.items()}


@contextmanager
def _exec_lock(item: WorkItem) -> Iterator[None]:
    """Hold the workdir's execution lock; :class:`ExecLockBusyError` if it stays taken.

    Only the wait is turned into "busy": a ``TimeoutError`` the task raises stays a failure.
    """
    wait_s = EXEC_LOCK_WAIT_S
    with ExitStack() as stack:
        try:
            stack.enter_context(flock(Path(item.workdir) / EXEC_LOCK, wait_s=wait_s))
        except TimeoutError as exc:
            raise ExecLockBusyError(item.task_id, wait_s) from exc
        yield


#: errors the coordinator handles by their own rules (never retried as failures, never failed
#: as permanent): a newer attempt took over, the workdir's lock stayed taken, an input is corrupt
#: (re-made, then the task runs again)
_HANDLED_ELSEWHERE = (SupersededError, ExecLockBusyError, CorruptInputError)
#: errors of a file that is not there: permanent when the file lies outside the task's workdir
_MISSING = (FileNotFoundError, NotADirectoryError)


def _causes(exc: BaseException) -> Iterator[BaseException]:
    """``exc`` and the exceptions it was raised from or while handling, once each."""
    seen: set[int] = set()
    current: BaseException | None = exc
    while current is not None and id(current) not in seen:
        seen.add(id(current))
        yield current
        current = current.__cause__ or current.__context__


def _inside(path: str, folder: Path) -> bool:
    try:
        return Path(os.path.abspath(path)).is_relative_to(os.path.abspath(folder))
    except (OSError, ValueError):
        return False


def permanent_reason(exc: BaseException, workdir: Path | str | None = None) -> str | None:
    """Why ``exc`` will fail every attempt of its task the same way; None if a retry may pass.

    Permanent: a :class:`~cotrainctl.errors.PermanentTaskError`; a pydantic ``ValidationError``
    (params or data the models refuse); a :class:`~cotrainctl.errors.CotrainError` whose class
    says ``permanent`` (``UsageError`` — a missing dataset, a corrupt or missing checkpoint, a
    bad initial-condition file — and ``TaskError``); a file that does not exist outside
    ``workdir`` (a task's own files may be missing after a crash and are made again).
    Transient: anything with an ``OSError`` other than a missing file among its causes (disk
    full, a network file system's hiccup, a timeout), ``MemoryError``, and every other
    exception (``RuntimeError``, CUDA errors, ``ValueError``): they keep today's retries.
    Superseded executions, busy locks and corrupt inputs are neither (the coordinator has its
    own rules for them).
    """
    if isinstance(exc, _HANDLED_ELSEWHERE):
        return None
    if isinstance(exc, PermanentTaskError):
        return exc.reason or "the task says no retry can fix it"
    for cause in _causes(exc):
        if isinstance(cause, MemoryError) or (isinstance(cause, OSError)
                                              and not isinstance(cause, _MISSING)):
            return None
    if isinstance(exc, ValidationError):
        return "invalid configuration or data"
    if isinstance(exc, CotrainError) and exc.permanent:
        return "bad input" if isinstance(exc, UsageError) else "the task refused its params or inputs"
    if isinstance(exc, _MISSING):
        name = exc.filename
        if name is not None and (workdir is None or not _inside(str(name), Path(workdir))):
            return f"missing file {name}"
    return None


def _permanent(item: WorkItem, exc: Exception, reason: str) -> PermanentTaskError:
    text = str(exc).strip()
    cause = f"{type(exc).__name__}: {text}" if text else type(exc).__name__
    return PermanentTaskError(f"{cause}\n{permanent_line(item.task_id, reason)}", reason=reason)


def execute(item: WorkItem, *, require_manifests: bool = True) -> dict[str, Any]:
    """Run the task described by ``item``; return its summary. Raises on failure.

    Contract: a task whose artifact folder holds an intact manifest is not run again; a torn
    one is discarded and the task runs. Only the attempt named in the workdir's fence (when
    there is one) runs and publishes, and only after the previous execution in the workdir
    has ended (:class:`ExecLockBusyError` after waiting :data:`EXEC_LOCK_WAIT_S`); inputs are
    checked against their recorded checksums first (:class:`CorruptInputError`). A failure no
    retry can fix (:func:`permanent_reason`) is raised as a
    :class:`~cotrainctl.errors.PermanentTaskError` from the original exception, its last line
    marking the task (:func:`~cotrainctl.errors.permanent_line`); any other is raised as it is.
    """
    try:
        return _execute(item, require_manifests=require_manifests)
    except Exception as exc:
        if isinstance(exc, ValidationError) and not _params_valid(item):
            reason: str | None = f"params refused by kind '{item.kind}'"
        else:
            reason = permanent_reason(exc, item.workdir)
        if reason is None:
            raise
        raise _permanent(item, exc, reason) from exc


def _params_valid(item: WorkItem) -> bool:
    try:
        get_kind(item.kind).Params.model_validate(item.params)
    except Exception:
        return False
    return True


def _execute(item: WorkItem, *, require_manifests: bool = True) -> dict[str, Any]:
    """:func:`execute` without the classification of failures (``run_inline`` raises the
    task's own exceptions). However the task ends, the memory its heap kept goes back to the
    kernel (:func:`~cotrainctl.train.memory.release_freed_memory`): a pooled worker, a Slurm
    job or a notebook does not hold it into what it runs next."""
    try:
        return _run_task(item, require_manifests=require_manifests)
    finally:
        release_freed_memory()


def _run_task(item: WorkItem, *, require_manifests: bool) -> dict[str, Any]:
    artifact_dir = Path(item.artifact_dir)
    done = read_finished(artifact_dir)
    if done is not None and not verify_manifest(artifact_dir):
        return done
    workdir = Path(item.workdir)
    with _exec_lock(item):
        _check_fence(item)
        done = read_finished(artifact_dir)  # the previous execution may have published
        if done is not None and not verify_manifest(artifact_dir):
            return done
        _discard_torn(artifact_dir)
        kind = get_kind(item.kind)
        params = kind.Params.model_validate(item.params)
        _limit_threads(item.resources.cpus)
        ctx = build_context(item)
        verify_inputs(ctx.inputs, require_manifests=require_manifests)
        watch = _WATCH.watching(item) if read_fence(workdir) is not None else nullcontext()
        with watch:
            try:
                result = kind.run(params, ctx)
            finally:
                ctx.close()
        summary = dict(result.summary)
        _publish(item, ctx.output_dir, summary)
        (workdir / RESULT_FILE).write_text(json.dumps(summary))
    return summary


def _limit_threads(cpus: int) -> None:
    """Keep a task on the cpus it asked for (torch and BLAS default to every core).

    Set for every task, not only the first: a worker runs many tasks, and torch reads
    ``OMP_NUM_THREADS`` when it is first imported, so a 2-cpu training that followed a 1-cpu
    datagen in the same worker ran on one thread while the variable stuck at 1.
    """
    n = str(max(1, cpus))
    for var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
        os.environ[var] = n
    if "torch" in sys.modules:
        sys.modules["torch"].set_num_threads(max(1, cpus))


def run_inline(kind: str, params: dict[str, Any], root: Path | str, *, task_id: str = "t0",
               inputs: dict[str, dict[str, Any]] | None = None, cpus: int = 1) -> Path:
    """Run a task in this process without a store (notebooks and tests). Returns its artifact dir.

    ``inputs`` maps role → ``{"task_id", "kind", "params", "path"}`` of finished inputs; a
    folder made by hand (no manifest) is used as it is, a published one is verified.
    """
    root = Path(root)
    item = WorkItem(task_id=task_id, kind=kind, params=params, inputs=inputs or {},
                    workdir=str(root / "work" / task_id),
                    artifact_dir=str(root / "artifacts" / kind / task_id),
                    log_path=str(root / "logs" / f"{task_id}.log"),
                    resources=Resources(cpus=cpus))
    _execute(item, require_manifests=False)
    return Path(item.artifact_dir)


def input_ref(kind: str, task_id: str, artifact_dir: Path, params: dict[str, Any] | None = None,
              ) -> dict[str, Any]:
    """The input description ``run_inline`` and ``WorkItem.inputs`` expect (a coordinator adds
    the store's ``checksums`` and ``finished_at``)."""
    return {"task_id": task_id, "kind": kind, "params": params or {}, "path": str(artifact_dir)}
