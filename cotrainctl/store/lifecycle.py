"""Disk space and the end of a sweep's life: ``store du``, ``store gc``, ``sweep archive|delete|restore``.

* :func:`disk_usage` measures the store's folders by kind and by sweep (reads only).
* :func:`plan_gc` lists what can go without changing any result: the work folders of
  published tasks (a succeeded task with an intact manifest is never run again, so its
  resumable state is dead weight), leftovers of tasks the store does not know, discarded
  outputs, and with ``keep_chosen`` the checkpoints no evaluation chose. :func:`apply_gc`
  removes them, re-checking each one first (a task a coordinator is running or holds a lease
  on is never touched; a work folder whose execution lock is held is skipped).
* Superseded tasks (:func:`superseded_tasks`): tasks no sweep plans any more that never
  succeeded — the failed tasks of a plan a corrected recipe replaced, and the tasks that waited
  on them. ``status`` counts them apart from the sweeps' own tasks; ``gc`` removes their rows,
  work folders and logs (a sweep that plans them again starts them afresh).
* A checkpoint removal keeps ``verify`` passing: the store's checksum rows go first, then the
  manifest is rewritten without the files, then the files go; a crash between two steps leaves
  a manifest that still matches every file it lists and every checksum the store recorded.
* :func:`plan_sweep_delete` / :func:`apply_sweep_delete` remove a sweep's rows and files, except
  tasks another sweep uses (``sweep_tasks``) and every input of a task that stays;
  :func:`write_archive` writes the sweep's rows (JSON) and published files to a tarball that
  :func:`restore_archive` loads into another store.

This module decides and moves files; the rows it changes are written by
:mod:`cotrainctl.store.writes` (:func:`~cotrainctl.store.writes.delete_sweep_rows`,
:func:`~cotrainctl.store.writes.insert_archive_rows`,
:func:`~cotrainctl.store.writes.forget_artifacts`).
"""

from __future__ import annotations

import fcntl
import io
import json
import lzma
import math
import os
import shutil
import tarfile
import time
import types
import typing
import zlib
from collections.abc import Callable, Collection, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath
from typing import Annotated, Any

from sqlalchemy import JSON, Boolean, Float, Integer, String, UniqueConstraint, select
from sqlalchemy.orm import Mapped, Session

from cotrainctl.errors import UsageError
from cotrainctl.fsutil import atomic_write_text
from cotrainctl.store.db import Store, StoreLayout
from cotrainctl.store.models import (
    ArtifactModel,
    CellModel,
    CellTaskModel,
    EdgeModel,
    SweepModel,
    SweepTaskModel,
    TaskModel,
    TaskState,
    table,
)
from cotrainctl.store.queries import chunks, find_sweep
from cotrainctl.store.writes import (
    TASK_TABLES,
    delete_sweep_rows,
    delete_task_rows,
    forget_artifacts,
    insert_archive_rows,
)
from cotrainctl.workdir import (
    CHECKPOINTS_DIR,
    EXEC_LOCK,
    MANIFEST_FILE,
    fsync_path,
    read_manifest,
    verify_manifest,
)

Progress = Callable[[int, int], None]
#: kinds whose outputs hold checkpoints/<step>/ folders that evaluations choose from
POLICY_KINDS = ("train", "finetune")
#: checkpoint folders that are always kept (finetunes, analyses and exports read them)
ALWAYS_KEPT = ("latest",)
ARCHIVE_FORMAT = "cotrainctl-sweep-archive"
ARCHIVE_VERSION = 1
ARCHIVE_ROWS = "sweep.json"
#: tables archived per task (besides the task rows themselves)
CATEGORIES = ("artifacts", "work", "logs", "reports")
#: the staging folder of a ``sweep restore`` in progress (under the artifacts root)
RESTORE_PREFIX = ".restore."


def human_bytes(n: int) -> str:
    """``1536`` → ``1.5 KiB``."""
    value = float(n)
    for unit in ("B", "KiB", "MiB", "GiB", "TiB"):
        if abs(value) < 1024 or unit == "TiB":
            return f"{int(value)} B" if unit == "B" else f"{value:.1f} {unit}"
        value /= 1024
    return f"{n} B"


# -- measuring -----------------------------------------------------------------------------------
def folder_bytes(path: Path) -> int:
    """Bytes of every file under ``path`` (links are not followed; a vanished file is 0)."""
    try:
        info = path.lstat()
    except OSError:
        return 0
    if not path.is_dir() or path.is_symlink():
        return info.st_size
    total = 0
    stack = [path]
    while stack:
        try:
            entries = list(os.scandir(stack.pop()))
        except OSError:
            continue
        for entry in entries:
            try:
                if entry.is_dir(follow_symlinks=False):
                    stack.append(Path(entry.path))
                else:
                    total += entry.stat(follow_symlinks=False).st_size
            except OSError:
                continue
    return total


def _subfolders(path: Path) -> list[Path]:
    try:
        return sorted(p for p in path.iterdir() if p.is_dir())
    except OSError:
        return []


@dataclass
class StoreFiles:
    """One walk of a store's folders: bytes per task and category."""

    artifacts: dict[str, int] = field(default_factory=dict)  # task id → bytes
    artifact_kind: dict[str, str] = field(default_factory=dict)  # task id → kind folder
    work: dict[str, int] = field(default_factory=dict)
    logs: dict[str, int] = field(default_factory=dict)
    reports: dict[str, int] = field(default_factory=dict)  # report folder name → bytes
    #: folders no task owns: discarded outputs, interrupted removals (path → bytes)
    leftovers: dict[Path, int] = field(default_factory=dict)

    @classmethod
    def scan(cls, layout: StoreLayout) -> StoreFiles:
        files = cls()
        for kind_dir in _subfolders(layout.artifacts):
            if kind_dir.name.startswith(RESTORE_PREFIX):
                if not _restore_alive(kind_dir):
                    files.leftovers[kind_dir] = folder_bytes(kind_dir)
                continue
            for folder in _subfolders(kind_dir):
                if _is_task_id(folder.name):
                    files.artifacts[folder.name] = folder_bytes(folder)
                    files.artifact_kind[folder.name] = kind_dir.name
                else:
                    files.leftovers[folder] = folder_bytes(folder)
        for folder in _subfolders(layout.work):
            if _is_task_id(folder.name):
                files.work[folder.name] = folder_bytes(folder)
            else:
                files.leftovers[folder] = folder_bytes(folder)
        for prefix in _subfolders(layout.logs):
            for log in prefix.iterdir():
                task_id = log.name.split(".", 1)[0]
                files.logs[task_id] = files.logs.get(task_id, 0) + folder_bytes(log)
        for folder in _subfolders(layout.reports):
            files.reports[folder.name] = folder_bytes(folder)
        return files


def _restore_alive(folder: Path) -> bool:
    """Whether the ``sweep restore`` that owns this staging folder is still running here."""
    try:
        os.kill(int(folder.name[len(RESTORE_PREFIX):].split(".")[0]), 0)
    except (ValueError, ProcessLookupError):
        return False
    except PermissionError:
        return True
    return True


def _is_task_id(name: str) -> bool:
    return len(name) == 64 and all(c in "0123456789abcdef" for c in name)


@dataclass
class SweepUsage:
    """Bytes of one sweep's tasks; ``shared`` counts the tasks other sweeps use too."""

    name: str
    tasks: int
    artifacts: int = 0
    work: int = 0
    logs: int = 0
    reports: int = 0
    shared: int = 0

    @property
    def total(self) -> int:
        return self.artifacts + self.work + self.logs + self.reports


@dataclass
class DiskUsage:
    """What ``cotrainctl store du`` shows."""

    totals: dict[str, int]  # category → bytes (plus "database", "leftovers")
    by_kind: dict[str, dict[str, int]]  # kind → {"tasks", "artifacts", "work", "logs"}
    sweeps: list[SweepUsage]

    def to_json(self) -> dict[str, Any]:
        return {"totals": self.totals, "by_kind": self.by_kind,
                "sweeps": [{**s.__dict__, "total": s.total} for s in self.sweeps]}


def _task_kinds(session: Session) -> dict[str, str]:
    return dict(session.execute(select(TaskModel.id, TaskModel.kind)).all())


def _sweep_members(session: Session) -> dict[str, list[str]]:
    """sweep name → its task ids."""
    members: dict[str, list[str]] = {}
    rows = session.execute(select(SweepModel.name, SweepTaskModel.task_id)
                           .join(SweepTaskModel, SweepTaskModel.sweep_id == SweepModel.id))
    for name, task_id in rows:
        members.setdefault(name, []).append(task_id)
    for name in session.scalars(select(SweepModel.name)):
        members.setdefault(name, [])
    return members


def disk_usage(session: Session, store: Store, sweep: str | None = None) -> DiskUsage:
    """Bytes of the store by category, by task kind and by sweep (``sweep``: that one only)."""
    layout = store.layout
    files = StoreFiles.scan(layout)
    kinds = _task_kinds(session)
    every = _sweep_members(session)
    members = every
    if sweep is not None:
        find_sweep(session, sweep)
        members = {sweep: members.get(sweep, [])}
        selected = set(members[sweep])
    else:
        selected = set(kinds) | set(files.artifacts) | set(files.work) | set(files.logs)
    count: dict[str, int] = {}
    for ids in every.values():
        for task_id in ids:
            count[task_id] = count.get(task_id, 0) + 1
    by_kind: dict[str, dict[str, int]] = {}
    for task_id in selected:
        kind = kinds.get(task_id) or files.artifact_kind.get(task_id) or "(not in the store)"
        row = by_kind.setdefault(kind, {"tasks": 0, "artifacts": 0, "work": 0, "logs": 0})
        row["tasks"] += 1
        for category in ("artifacts", "work", "logs"):
            row[category] += getattr(files, category).get(task_id, 0)
    sweeps = []
    for name, ids in sorted(members.items()):
        usage = SweepUsage(name, len(ids), reports=files.reports.get(name, 0))
        for task_id in ids:
            size = sum(getattr(files, c).get(task_id, 0) for c in ("artifacts", "work", "logs"))
            usage.artifacts += files.artifacts.get(task_id, 0)
            usage.work += files.work.get(task_id, 0)
            usage.logs += files.logs.get(task_id, 0)
            if count.get(task_id, 0) > 1:
                usage.shared += size
        sweeps.append(usage)
    if sweep is None:
        totals = {c: sum(getattr(files, c).values()) for c in CATEGORIES}
        totals["leftovers"] = sum(files.leftovers.values())
        totals["database"] = _database_bytes(store)
    else:
        only = sweeps[0]
        totals = {c: getattr(only, c) for c in CATEGORIES}
    return DiskUsage(totals, dict(sorted(by_kind.items())), sweeps)


def _database_bytes(store: Store) -> int:
    if not store.is_sqlite:
        return 0
    path = Path(store.url[len("sqlite:///"):])
    return sum(folder_bytes(Path(f"{path}{suffix}")) for suffix in ("", "-wal", "-shm"))


# -- gc ------------------------------------------------------------------------------------------
@dataclass
class GcItem:
    """One folder ``gc`` removes, and why."""

    path: Path
    bytes: int
    reason: str
    task_id: str | None = None


@dataclass
class CheckpointPrune:
    """Checkpoints of one policy that no evaluation chose."""

    task_id: str
    kind: str
    folder: Path
    checkpoints: list[str]  # checkpoint folder names removed
    kept: list[str]
    files: list[str]  # manifest paths removed
    bytes: int


@dataclass
class GcPlan:
    items: list[GcItem] = field(default_factory=list)
    prunes: list[CheckpointPrune] = field(default_factory=list)
    #: what was left alone and why (shown by the dry run)
    notes: list[str] = field(default_factory=list)

    @property
    def bytes(self) -> int:
        return sum(i.bytes for i in self.items) + sum(p.bytes for p in self.prunes)

    def by_reason(self) -> dict[str, tuple[int, int]]:
        """reason → (folders, bytes)."""
        out: dict[str, tuple[int, int]] = {}
        for item in self.items:
            n, b = out.get(item.reason, (0, 0))
            out[item.reason] = (n + 1, b + item.bytes)
        if self.prunes:
            out["checkpoints no evaluation chose"] = (
                sum(len(p.checkpoints) for p in self.prunes), sum(p.bytes for p in self.prunes))
        return out


REASON_PUBLISHED = "work folders of published tasks"
REASON_UNKNOWN = "folders of tasks not in the store"
REASON_LEFTOVER = "discarded outputs and interrupted removals"
REASON_SUPERSEDED = "superseded tasks (in no sweep's plan, never succeeded: rows, work, logs)"


def superseded_tasks(session: Session, now: float | None = None) -> dict[str, tuple[str, str]]:
    """Task id → (kind, state) of the tasks no sweep plans any more that never succeeded.

    A sweep's plan is its ``sweep_tasks`` rows, replaced whenever its recipe is run again, so a
    failed task of a plan that a corrected recipe replaced is in none: it is superseded, with
    the unfinished tasks that waited on it. Left out: succeeded tasks (results, re-used when a
    plan names them again; real-world trials and imports live outside sweeps), tasks a
    coordinator runs or holds a lease on, and any task that a kept task consumes.
    """
    now = time.time() if now is None else now
    tasks, links = table(TaskModel), table(SweepTaskModel)
    rows = session.execute(
        select(tasks.c.id, tasks.c.kind, tasks.c.state, tasks.c.lease_owner,
               tasks.c.lease_expires)
        .where(tasks.c.state != TaskState.SUCCEEDED, tasks.c.id.notin_(select(links.c.task_id))))
    found = {r.id: (r.kind, r.state) for r in rows if not _busy(r, now)}
    users: dict[str, set[str]] = {}
    for part in chunks(sorted(found)):
        for task_id, input_id in session.execute(select(EdgeModel.task_id, EdgeModel.input_id)
                                                 .where(EdgeModel.input_id.in_(part))):
            users.setdefault(input_id, set()).add(task_id)
    while True:  # an input of a task that stays, stays
        needed = [t for t in found if any(u not in found for u in users.get(t, ()))]
        if not needed:
            return dict(sorted(found.items()))
        for task_id in needed:
            del found[task_id]


def published_intact(session: Session, layout: StoreLayout, task_id: str, kind: str) -> bool:
    """A published folder whose manifest lists files of the listed sizes, matching the store.

    Sizes, not checksums (``cotrainctl verify`` reads every byte): a task that passes is never
    run again, so its work folder is not needed whatever ``verify`` says later.
    """
    folder = layout.artifact_dir(kind, task_id)
    manifest = read_manifest(folder)
    if manifest is None:
        return False
    files: dict[str, Any] = manifest["files"]
    for name, info in files.items():
        try:
            if (folder / name).stat().st_size != info.get("bytes"):
                return False
        except OSError:
            return False
    recorded = session.execute(select(ArtifactModel.path, ArtifactModel.sha256,
                                      ArtifactModel.bytes).where(ArtifactModel.task_id == task_id))
    for path, sha, size in recorded:
        info = files.get(path)
        if info is None or info.get("sha256") != sha or info.get("bytes") != size:
            return False
    return True


def _busy(task: Any, now: float) -> bool:
    """Running, or leased by a coordinator whose lease has not expired."""
    return task.state == TaskState.RUNNING or (task.lease_owner is not None
                                               and task.lease_expires > now)


def plan_gc(session: Session, layout: StoreLayout, *, keep_chosen: bool = False) -> GcPlan:
    """What ``gc`` would remove (reads only)."""
    plan = GcPlan()
    files = StoreFiles.scan(layout)
    now = time.time()
    tasks = {t.id: t for t in session.execute(select(
        TaskModel.id, TaskModel.kind, TaskModel.state, TaskModel.lease_owner,
        TaskModel.lease_expires))}
    kept_states: dict[str, int] = {}
    superseded = superseded_tasks(session, now)
    for task_id, (kind, _) in superseded.items():
        size = files.work.get(task_id, 0) + folder_bytes(layout.artifact_dir(kind, task_id)) \
            + sum(folder_bytes(p) for p in _logs_of(layout, task_id))
        plan.items.append(GcItem(layout.workdir(task_id), size, REASON_SUPERSEDED, task_id))
    for task_id, size in sorted(files.work.items()):
        task = tasks.get(task_id)
        path = layout.workdir(task_id)
        if task_id in superseded:
            continue
        if task is None:
            plan.items.append(GcItem(path, size, REASON_UNKNOWN, task_id))
        elif _busy(task, now):
            kept_states["running or leased"] = kept_states.get("running or leased", 0) + 1
        elif task.state != TaskState.SUCCEEDED:
            kept_states[task.state] = kept_states.get(task.state, 0) + 1
        elif published_intact(session, layout, task_id, task.kind):
            plan.items.append(GcItem(path, size, REASON_PUBLISHED, task_id))
        else:
            kept_states["succeeded, manifest not intact"] = \
                kept_states.get("succeeded, manifest not intact", 0) + 1
    for state, n in sorted(kept_states.items()):
        plan.notes.append(f"kept {n} work folder(s) of {state} tasks"
                          + (" (a retry resumes from them)" if state in
                             (TaskState.FAILED, TaskState.INTERRUPTED, TaskState.CANCELLED,
                              TaskState.PENDING, TaskState.READY) else ""))
    for task_id, size in sorted(files.artifacts.items()):
        if task_id not in tasks:
            path = layout.artifacts / files.artifact_kind[task_id] / task_id
            plan.items.append(GcItem(path, size, REASON_UNKNOWN, task_id))
    for task_id in sorted(files.logs):
        if task_id not in tasks:
            for log in sorted((layout.logs / task_id[:2]).glob(f"{task_id}.*")):
                plan.items.append(GcItem(log, folder_bytes(log), REASON_UNKNOWN, task_id))
    for path, size in sorted(files.leftovers.items()):
        plan.items.append(GcItem(path, size, REASON_LEFTOVER))
    if keep_chosen:
        _plan_checkpoints(session, layout, tasks, now, plan)
    return plan


def chosen_checkpoints(session: Session, policy_id: str) -> tuple[set[str] | None, str]:
    """Checkpoints the evaluations of a policy chose, or (None, why all must stay)."""
    rows = list(session.execute(
        select(TaskModel.id, TaskModel.kind, TaskModel.state, TaskModel.summary)
        .join(EdgeModel, EdgeModel.task_id == TaskModel.id)
        .where(EdgeModel.input_id == policy_id)))
    evals = [r for r in rows if r.kind == "eval"]
    if not evals:
        return None, "no evaluation of it"
    unfinished = [r for r in evals if r.state != TaskState.SUCCEEDED]
    if unfinished:
        return None, f"{len(unfinished)} evaluation(s) of it not finished"
    chosen: set[str] = set()
    for row in evals:
        best = (row.summary or {}).get("best_checkpoint")
        if best is None:
            return None, f"evaluation {row.id[:12]} recorded no best checkpoint"
        chosen.add(str(best))
    return chosen, ""


def _plan_checkpoints(session: Session, layout: StoreLayout, tasks: dict[str, Any], now: float,
                      plan: GcPlan) -> None:
    for task_id, task in sorted(tasks.items()):
        if task.kind not in POLICY_KINDS or task.state != TaskState.SUCCEEDED or \
                _busy(task, now):
            continue
        folder = layout.artifact_dir(task.kind, task_id)
        if not published_intact(session, layout, task_id, task.kind):
            continue
        chosen, why = chosen_checkpoints(session, task_id)
        if chosen is None:
            plan.notes.append(f"kept every checkpoint of {task.kind} {task_id[:12]}: {why}")
            continue
        manifest = read_manifest(folder) or {"files": {}}
        names = sorted({p.split("/")[1] for p in manifest["files"]
                        if p.startswith(CHECKPOINTS_DIR + "/") and p.count("/") >= 2})
        drop = [n for n in names if n not in chosen and n not in ALWAYS_KEPT]
        if not drop:
            continue
        removed = sorted(p for p in manifest["files"]
                         if p.startswith(CHECKPOINTS_DIR + "/") and p.split("/")[1] in drop)
        size = sum(int(manifest["files"][p].get("bytes", 0)) for p in removed)
        plan.prunes.append(CheckpointPrune(task_id, task.kind, folder,
                                           sorted(drop, key=_step_order),
                                           [n for n in names if n not in drop], removed, size))


def _step_order(name: str) -> tuple[int, str]:
    return (int(name), "") if name.isdigit() else (1 << 62, name)


def _remove_folder(path: Path) -> None:
    """Rename away (so it vanishes at once), then delete."""
    if not path.exists() and not path.is_symlink():
        return
    try:
        if path.is_dir() and not path.is_symlink():
            trash = path.with_name(f".gc.{path.name}.{os.getpid()}.{time.time_ns()}")
            os.replace(path, trash)
            shutil.rmtree(trash, ignore_errors=True)
        else:
            path.unlink(missing_ok=True)
    except FileNotFoundError:
        pass  # removed meanwhile (e.g. a discarded output its own remover finished)


def _try_exec_lock(workdir: Path) -> int | None:
    """The workdir's execution lock taken without waiting, or None when someone holds it."""
    lock = workdir / EXEC_LOCK
    try:
        fd = os.open(lock, os.O_RDWR | os.O_CREAT, 0o644)
    except OSError:
        return None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        os.close(fd)
        return None
    except OSError:
        pass  # a file system without locks
    return fd


@dataclass
class GcResult:
    freed: int = 0
    removed: int = 0
    skipped: list[str] = field(default_factory=list)


def apply_gc(store: Store, plan: GcPlan, progress: Progress | None = None) -> GcResult:
    """Remove what ``plan`` lists, re-checking each entry against the store first."""
    result = GcResult()
    total = len(plan.items) + len(plan.prunes)
    layout = store.layout
    superseded = [i for i in plan.items if i.reason == REASON_SUPERSEDED]
    if superseded:
        _remove_superseded(store, superseded, result)
    for done, item in enumerate(plan.items, start=1):
        if item.reason == REASON_SUPERSEDED:
            pass  # removed above, in one transaction
        elif item.reason == REASON_PUBLISHED and item.task_id is not None:
            _remove_published_workdir(store, item, result)
        elif item.reason == REASON_UNKNOWN and item.task_id is not None:
            with store.session(readonly=True) as session:
                known = session.get(TaskModel, item.task_id) is not None
            if known:
                result.skipped.append(f"{item.path}: its task was recorded meanwhile")
            else:
                _remove_folder(item.path)
                result.freed += item.bytes
                result.removed += 1
        else:
            _remove_folder(item.path)
            result.freed += item.bytes
            result.removed += 1
        if progress is not None:
            progress(done, total)
    for done, prune in enumerate(plan.prunes, start=len(plan.items) + 1):
        _prune_checkpoints(store, layout, prune, result)
        if progress is not None:
            progress(done, total)
    return result


def _remove_superseded(store: Store, items: list[GcItem], result: GcResult) -> None:
    """Delete the rows of superseded tasks still superseded now (one transaction), then their
    files: work folder, any published folder, logs."""
    with store.session() as session:
        now_superseded = superseded_tasks(session)
        gone = {i.task_id: now_superseded[i.task_id] for i in items
                if i.task_id is not None and i.task_id in now_superseded}
        delete_task_rows(session, list(gone))
    layout = store.layout
    for item in items:
        if item.task_id not in gone:
            result.skipped.append(f"task {str(item.task_id)[:12]}: planned or started again "
                                  "meanwhile")
            continue
        kind, _ = gone[item.task_id]
        _remove_folder(layout.workdir(item.task_id))
        _remove_folder(layout.artifact_dir(kind, item.task_id))
        for log in _logs_of(layout, item.task_id):
            log.unlink(missing_ok=True)
        result.freed += item.bytes
        result.removed += 1


def _remove_published_workdir(store: Store, item: GcItem, result: GcResult) -> None:
    fd = _try_exec_lock(item.path)
    if fd is None:
        result.skipped.append(f"{item.path}: an execution holds its lock")
        return
    try:
        with store.session(readonly=True) as session:
            task = session.get(TaskModel, item.task_id)
            ok = (task is not None and task.state == TaskState.SUCCEEDED
                  and not _busy(task, time.time())
                  and published_intact(session, store.layout, task.id, task.kind))
        if not ok:
            result.skipped.append(f"{item.path}: its task is no longer published and idle")
            return
        _remove_folder(item.path)
        result.freed += item.bytes
        result.removed += 1
    finally:
        os.close(fd)


def _prune_checkpoints(store: Store, layout: StoreLayout, prune: CheckpointPrune,
                       result: GcResult) -> None:
    """Store rows, then the manifest, then the files (``verify`` passes after every step)."""
    with store.session() as session:
        task = session.get(TaskModel, prune.task_id)
        chosen, _ = chosen_checkpoints(session, prune.task_id)
        if task is None or task.state != TaskState.SUCCEEDED or _busy(task, time.time()) or \
                chosen is None or chosen & set(prune.checkpoints) or \
                not published_intact(session, layout, prune.task_id, prune.kind):
            result.skipped.append(f"checkpoints of {prune.task_id[:12]}: the task or its "
                                  "evaluations changed since the plan")
            return
        forget_artifacts(session, prune.task_id, prune.files)
    manifest = read_manifest(prune.folder)
    assert manifest is not None
    for name in prune.files:
        manifest["files"].pop(name, None)
    manifest.setdefault("pruned", []).append({"at": time.time(), "checkpoints": prune.checkpoints})
    atomic_write_text(prune.folder / MANIFEST_FILE, json.dumps(manifest, indent=1), fsync=True)
    fsync_path(prune.folder)
    for name in prune.checkpoints:
        _remove_folder(prune.folder / CHECKPOINTS_DIR / name)
    result.freed += prune.bytes
    result.removed += len(prune.checkpoints)


# -- sweeps: delete ------------------------------------------------------------------------------
@dataclass
class SweepPlan:
    """The tasks of a sweep that go with it, and the ones kept because others use them."""

    name: str
    sweep_id: int
    remove: dict[str, str]  # task id → kind
    kept_shared: list[str]
    bytes: dict[str, int]  # category → bytes freed

    @property
    def total_bytes(self) -> int:
        return sum(self.bytes.values())


def _in_other_sweeps(session: Session, sweep_id: int, ids: Sequence[str]) -> set[str]:
    found: set[str] = set()
    for part in chunks(list(ids)):
        found.update(session.scalars(select(SweepTaskModel.task_id).where(
            SweepTaskModel.task_id.in_(part), SweepTaskModel.sweep_id != sweep_id)))
    return found


def _unswept_dependents(session: Session, ids: Sequence[str]) -> list[str]:
    """Tasks outside every sweep that consume these (real-world trials recorded on a policy)."""
    users: set[str] = set()
    for part in chunks(list(ids)):
        users.update(session.scalars(select(EdgeModel.task_id).where(
            EdgeModel.input_id.in_(part))))
    swept: set[str] = set()
    for part in chunks(sorted(users)):
        swept.update(session.scalars(select(SweepTaskModel.task_id).where(
            SweepTaskModel.task_id.in_(part))))
    return sorted(users - swept - set(ids))


def sweep_tasks_with_records(session: Session, sweep_id: int) -> list[str]:
    """The sweep's tasks plus the real-world trial tasks recorded on its policies."""
    ids = list(session.scalars(select(SweepTaskModel.task_id)
                               .where(SweepTaskModel.sweep_id == sweep_id)))
    return ids + _unswept_dependents(session, ids)


def plan_sweep_delete(session: Session, layout: StoreLayout, name: str) -> SweepPlan:
    """What deleting sweep ``name`` removes (reads only; UsageError while any of it runs)."""
    sweep_id, kinds, shared = _removal(session, name)
    sizes = {c: 0 for c in CATEGORIES}
    for task_id, kind in kinds.items():
        sizes["artifacts"] += folder_bytes(layout.artifact_dir(kind, task_id))
        sizes["work"] += folder_bytes(layout.workdir(task_id))
        sizes["logs"] += sum(folder_bytes(p) for p in _logs_of(layout, task_id))
    sizes["reports"] = folder_bytes(layout.reports / name)
    return SweepPlan(name, sweep_id, kinds, shared, sizes)


def _removal(session: Session, name: str) -> tuple[int, dict[str, str], list[str]]:
    """(sweep id, task id → kind of the tasks that go, the ids kept for other users)."""
    sweep = find_sweep(session, name)
    ids = sweep_tasks_with_records(session, sweep.id)
    shared = _in_other_sweeps(session, sweep.id, ids)
    remove = set(ids) - shared
    while True:  # an input of a task that stays, stays
        needed: set[str] = set()
        for part in chunks(sorted(remove)):
            needed.update(session.scalars(select(EdgeModel.input_id).where(
                EdgeModel.input_id.in_(part), EdgeModel.task_id.notin_(remove))))
        if not needed:
            break
        remove -= needed
        shared |= needed
    kinds: dict[str, str] = {}
    now = time.time()
    for part in chunks(sorted(remove)):
        for task in session.execute(select(TaskModel.id, TaskModel.kind, TaskModel.state,
                                           TaskModel.lease_owner, TaskModel.lease_expires)
                                    .where(TaskModel.id.in_(part))):
            if _busy(task, now):
                raise UsageError(f"sweep '{name}': task {task.id[:12]} ({task.kind}) is running "
                                 f"or leased by a coordinator; wait for it or run cotrainctl "
                                 f"cancel {name} first")
            kinds[task.id] = task.kind
    return sweep.id, dict(sorted(kinds.items())), sorted(shared)


def _logs_of(layout: StoreLayout, task_id: str) -> list[Path]:
    return sorted((layout.logs / task_id[:2]).glob(f"{task_id}.*"))


def apply_sweep_delete(store: Store, plan: SweepPlan, progress: Progress | None = None) -> int:
    """Delete the sweep's rows (one transaction), then its files. Returns bytes freed."""
    with store.session() as session:
        _, remove, _ = _removal(session, plan.name)
        if remove != plan.remove:
            raise UsageError(f"sweep '{plan.name}' changed since the dry run; run the command "
                             "again to see what it removes now")
        delete_sweep_rows(session, plan.sweep_id, list(plan.remove))
    layout = store.layout
    for done, (task_id, kind) in enumerate(plan.remove.items(), start=1):
        _remove_folder(layout.artifact_dir(kind, task_id))
        _remove_folder(layout.workdir(task_id))
        for log in _logs_of(layout, task_id):
            log.unlink(missing_ok=True)
        if progress is not None:
            progress(done, len(plan.remove))
    _remove_folder(layout.reports / plan.name)
    return plan.total_bytes


# -- sweeps: archive and restore -----------------------------------------------------------------
def _rows(session: Session, model: Any, column: Any, ids: Iterable[Any]) -> list[dict[str, Any]]:
    rows: list[dict[str, Any]] = []
    for part in chunks(sorted(ids)):
        rows.extend(dict(r._mapping) for r in session.execute(
            select(table(model)).where(column.in_(part))))
    return rows


def archive_rows(session: Session, name: str) -> dict[str, Any]:
    """Every row of sweep ``name`` (its tasks and theirs) as JSON-ready data."""
    sweep = find_sweep(session, name)
    ids = sweep_tasks_with_records(session, sweep.id)
    cells = [dict(r._mapping) for r in session.execute(
        select(table(CellModel)).where(CellModel.sweep_id == sweep.id))]
    data: dict[str, Any] = {
        "format": ARCHIVE_FORMAT, "version": ARCHIVE_VERSION,
        "sweep": dict(session.execute(select(table(SweepModel))
                                      .where(SweepModel.id == sweep.id)).one()._mapping),
        "sweep_tasks": list(session.scalars(select(SweepTaskModel.task_id)
                                            .where(SweepTaskModel.sweep_id == sweep.id))),
        "cells": cells,
        "cell_tasks": _rows(session, CellTaskModel, CellTaskModel.cell_id,
                            [c["id"] for c in cells]),
        "tasks": _rows(session, TaskModel, TaskModel.id, ids),
    }
    for model in TASK_TABLES:
        data[model.__tablename__] = _rows(session, model, model.task_id, ids)  # type: ignore[attr-defined]
    return data


@dataclass
class ArchiveSummary:
    tasks: int
    published: int
    files: int
    bytes: int


def archive_contents(store: Store, name: str) -> tuple[dict[str, Any], list[tuple[str, Path]]]:
    """(rows, [(name in the tarball, file on disk)]) of sweep ``name``."""
    with store.session(readonly=True) as session:
        rows = archive_rows(session, name)
    members: list[tuple[str, Path]] = []
    layout = store.layout
    for task in rows["tasks"]:
        if task["state"] != TaskState.SUCCEEDED:
            continue
        folder = layout.artifact_dir(task["kind"], task["id"])
        manifest = read_manifest(folder)
        if manifest is None:
            continue
        for rel in [*sorted(manifest["files"]), MANIFEST_FILE]:
            members.append((f"artifacts/{task['kind']}/{task['id']}/{rel}", folder / rel))
        for log in _logs_of(layout, task["id"]):
            members.append((f"logs/{task['id'][:2]}/{log.name}", log))
    return rows, members


def write_archive(store: Store, name: str, output: Path,
                  progress: Progress | None = None) -> ArchiveSummary:
    """Write sweep ``name`` (rows + published files + logs) to the tarball ``output``.

    Written as ``<output>.partial`` and renamed into place, so a failed archive leaves nothing.
    """
    rows, members = archive_contents(store, name)
    partial = output.with_name(output.name + ".partial")
    total = 0
    try:
        with tarfile.open(partial, "w") as tar:
            payload = json.dumps(rows, indent=1, default=str).encode()
            info = tarfile.TarInfo(ARCHIVE_ROWS)
            info.size, info.mtime = len(payload), int(time.time())
            tar.addfile(info, io.BytesIO(payload))
            for done, (arcname, path) in enumerate(members, start=1):
                tar.add(path, arcname=arcname, recursive=False)
                total += path.stat().st_size
                if progress is not None:
                    progress(done, len(members))
        os.replace(partial, output)
    except BaseException:
        partial.unlink(missing_ok=True)
        raise
    published = sum(1 for t in rows["tasks"] if t["state"] == TaskState.SUCCEEDED)
    return ArchiveSummary(len(rows["tasks"]), published, len(members), total)


# -- sweeps: reading an archive (every row checked before anything is touched) -------------------
#: the largest rows member (and staged manifest) read: far above any real sweep's rows
MAX_ROWS_BYTES = 256 << 20
#: the deepest nesting of the rows document (document → table → row → a JSON column's value)
MAX_ROWS_DEPTH = 100
#: the tables of an archive, by the key their rows are listed under
ARCHIVE_TABLES: dict[str, type[Any]] = {
    "tasks": TaskModel, "cells": CellModel, "cell_tasks": CellTaskModel,
    **{model.__tablename__: model for model in TASK_TABLES},  # type: ignore[attr-defined]
}
#: columns ``insert_archive_rows`` drops (the target store numbers these rows itself)
_DROPPED = {"sweeps": {"id"}, "attempts": {"id"}, "metrics": {"id"}}
#: columns it replaces (the cells of the restored sweep get the new sweep's id)
_REPLACED = {"cells": {"sweep_id"}}
#: columns it needs although the table would number them (cell ids link the cell_tasks rows)
_NEEDED = {"cells": {"id"}}
_INT64 = 1 << 63
#: what a read or decompression error of an archive can be (besides an OSError without errno)
_ARCHIVE_ERRORS = (tarfile.TarError, EOFError, zlib.error, lzma.LZMAError)


def _bad(path: Path, where: str, field: str | None, problem: str) -> UsageError:
    """The error naming the archive, the row (``tasks[3]``) and the field."""
    what = f"{where}: field '{field}'" if field is not None else where
    return UsageError(f"{path}: {what}: {problem} (not a sweep archive cotrainctl wrote, or "
                      "altered since)")


def _not_archive(path: Path, why: str) -> UsageError:
    return UsageError(f"{path}: not a sweep archive written by cotrainctl sweep archive ({why})")


def _too_deep(value: Any, limit: int) -> bool:
    """Whether lists/objects nest deeper than ``limit`` (walked without recursion)."""
    stack = [(value, 1)]
    while stack:
        item, depth = stack.pop()
        children = item.values() if isinstance(item, dict) else item \
            if isinstance(item, list) else None
        if children is None:
            continue
        if depth > limit:
            return True
        stack.extend((child, depth + 1) for child in children)
    return False


def _safe_name(name: object) -> bool:
    """A single path component that stays in its folder."""
    return isinstance(name, str) and name not in ("", ".", "..") and "/" not in name \
        and "\\" not in name and "\x00" not in name


def _relative_path_problem(value: str) -> str | None:
    """Why ``value`` is not a relative path below its folder (None when it is)."""
    if not value or value.startswith("/") or "\x00" in value or "\\" in value:
        return f"{value!r} is not a relative path"
    if ".." in value.split("/"):
        return f"{value!r} leaves its folder ('..')"
    return None


def _hex_id_problem(value: str) -> str | None:
    return None if _is_task_id(value) else f"{value!r} is not a task id (64 lowercase hex digits)"


_COLUMN_TYPES: dict[str, dict[str, Any]] = {}


def _column_types(model: type[Any]) -> dict[str, Any]:
    """column → the Python type its ``Mapped[...]`` annotation declares (None among the union)."""
    found = _COLUMN_TYPES.get(model.__tablename__)
    if found is None:
        hints = typing.get_type_hints(model)
        found = _COLUMN_TYPES[model.__tablename__] = {
            name: typing.get_args(hint)[0] for name, hint in hints.items()
            if typing.get_origin(hint) is Mapped}
    return found


def _json_shape_problem(declared: Any, value: Any) -> str | None:
    """Whether a JSON column's value has the container type its annotation declares."""
    options = typing.get_args(declared) if isinstance(declared, types.UnionType) else (declared,)
    for option in options:
        if option is Any:
            return None
        origin = typing.get_origin(option) or option
        if origin in (dict, list) and isinstance(value, origin):
            args = typing.get_args(option)
            if origin is list and args == (str,) and not all(isinstance(v, str) for v in value):
                return "is a list with a non-string item; a list of strings is expected"
            return None
    want = " or ".join(getattr(typing.get_origin(o) or o, "__name__", str(o)) for o in options
                       if o is not type(None))
    return f"is a {type(value).__name__}; a {want} is expected"


def _text_problem(value: str) -> str | None:
    if "\x00" in value:
        return "contains a NUL character"
    try:
        value.encode("utf-8")
    except UnicodeEncodeError:
        return "is not valid Unicode (a lone surrogate)"
    return None


def _value_problem(column: Any, declared: Any, value: Any) -> str | None:
    """Why ``value`` cannot go into ``column`` (None when it can)."""
    kind = column.type
    if value is None:
        return None if column.nullable else "is null; a value is required"
    if isinstance(kind, Boolean):
        return None if isinstance(value, bool) else \
            f"is a {type(value).__name__}; true or false is expected"
    if isinstance(kind, Integer):
        if not isinstance(value, int) or isinstance(value, bool):
            return f"is a {type(value).__name__}; an integer is expected"
        return None if -_INT64 <= value < _INT64 else f"{value} is out of range"
    if isinstance(kind, Float):
        if not isinstance(value, (int, float)) or isinstance(value, bool):
            return f"is a {type(value).__name__}; a number is expected"
        try:
            finite = math.isfinite(float(value))
        except OverflowError:
            finite = False
        return None if finite else f"{value!r} is not a finite number"
    if isinstance(kind, String):  # Text too
        if not isinstance(value, str):
            return f"is a {type(value).__name__}; a string is expected"
        if kind.length is not None and len(value) > kind.length:
            return f"is {len(value)} characters long; at most {kind.length} are allowed"
        return _text_problem(value)
    if isinstance(kind, JSON):
        return _json_shape_problem(declared, value)
    return f"has a column type ({kind}) an archive cannot restore"


def _check_row(path: Path, where: str, key: str, model: type[Any], row: Any) -> None:
    """One row: an object whose fields are the table's columns with values of their types."""
    if not isinstance(row, dict):
        raise _bad(path, where, None, f"is a {type(row).__name__}; a row (an object) is expected")
    columns = table(model).c
    unknown = sorted(str(k) for k in row if k not in columns)
    if unknown:
        raise _bad(path, where, unknown[0], f"is not a column of table {model.__tablename__}")
    declared = _column_types(model)
    dropped, needed = _DROPPED.get(key, set()), _NEEDED.get(key, set())
    auto = table(model).autoincrement_column
    for column in columns:
        name = column.key
        if name not in row:
            optional = column.nullable or column.default is not None or \
                column.server_default is not None or column is auto or name in dropped
            if name in needed or not optional:
                raise _bad(path, where, name, "is missing")
            continue
        problem = _value_problem(column, declared.get(name, Any), row[name])
        if problem is not None:
            raise _bad(path, where, name, problem)


def _unique_keys(key: str, model: type[Any]) -> list[tuple[str, ...]]:
    """The column tuples whose values must differ between rows once inserted."""
    tbl = table(model)
    keys = [tuple(c.key for c in tbl.primary_key.columns)]
    keys += [tuple(c.key for c in constraint.columns) for constraint in tbl.constraints
             if isinstance(constraint, UniqueConstraint)]
    dropped, replaced = _DROPPED.get(key, set()), _REPLACED.get(key, set())
    return [tuple(c for c in k if c not in replaced) for k in keys if not dropped & set(k)]


def _check_unique(path: Path, key: str, model: type[Any], rows: list[dict[str, Any]]) -> None:
    columns = table(model).c
    defaults = {c.key: getattr(c.default, "arg", None) for c in columns
                if c.default is not None and getattr(c.default, "is_scalar", False)}
    for names in _unique_keys(key, model):
        seen: dict[tuple[Any, ...], int] = {}
        for index, row in enumerate(rows):
            value = tuple(row.get(n, defaults.get(n)) for n in names)
            if value in seen:
                raise _bad(path, f"{key}[{index}]", ", ".join(names),
                           f"repeats the value of {key}[{seen[value]}]")
            seen[value] = index


def _sweep_name_problem(name: str) -> str | None:
    """Why ``name`` is not a name a recipe may give its sweep (None when it is)."""
    from pydantic import TypeAdapter, ValidationError

    from cotrainctl.recipe.models import Recipe

    try:
        TypeAdapter(Annotated[str, Recipe.model_fields["name"]]).validate_python(name)
    except ValidationError as exc:
        return f"{name!r} is not a sweep name: {exc.errors()[0]['msg']}"
    return None


def check_archive_rows(path: Path, rows: Any, kinds: Collection[str]) -> None:
    """Every row of an archive's rows document, as :func:`restore_archive` needs it.

    Types and required fields follow the store's tables; task ids are 64 lowercase hex
    digits, task kinds names in ``kinds`` (the caller's task-kind registry: the store package
    imports no task package), the
    sweep name a recipe's, artifact paths relative and below their folder; the links between
    rows (sweep and cell members, cells, task rows) point at rows of the archive, and no two
    rows share a key. A :class:`UsageError` names the archive, the row and the field.
    """
    if not isinstance(rows, dict) or rows.get("format") != ARCHIVE_FORMAT:
        raise _not_archive(path, f"no \"format\": \"{ARCHIVE_FORMAT}\"")
    if rows.get("version") != ARCHIVE_VERSION:
        raise UsageError(f"{path}: archive version {rows.get('version')!r}; this cotrainctl "
                         f"reads version {ARCHIVE_VERSION}")
    if _too_deep(rows, MAX_ROWS_DEPTH):
        raise _not_archive(path, f"its rows nest deeper than {MAX_ROWS_DEPTH} levels")
    for key in ("sweep", "sweep_tasks", *ARCHIVE_TABLES):
        if key not in rows:
            raise _bad(path, key, None, "is missing")
        want = dict if key == "sweep" else list
        if not isinstance(rows[key], want):
            raise _bad(path, key, None, f"is a {type(rows[key]).__name__}; a "
                                        f"{'row (an object)' if want is dict else 'list'} "
                                        "is expected")
    _check_row(path, "sweep", "sweeps", SweepModel, rows["sweep"])  # a name among them
    problem = _sweep_name_problem(rows["sweep"]["name"])
    if problem is not None:
        raise _bad(path, "sweep", "name", problem)
    for key, model in ARCHIVE_TABLES.items():
        first: set[str] | None = None
        for index, row in enumerate(rows[key]):
            _check_row(path, f"{key}[{index}]", key, model, row)
            if first is None:
                first = set(row)
            elif set(row) != first:  # one insert statement writes them all
                name = sorted(first ^ set(row))[0]
                raise _bad(path, f"{key}[{index}]", name,
                           f"is {'missing' if name in first else 'extra'}: the rows of a "
                           f"table have the same fields ({key}[0]'s)")
            for name in ("task_id", "input_id", *(("id",) if key == "tasks" else ())):
                if isinstance(row.get(name), str) and (problem := _hex_id_problem(row[name])):
                    raise _bad(path, f"{key}[{index}]", name, problem)
        _check_unique(path, key, model, rows[key])
    _check_links(path, rows, set(kinds))


def _check_links(path: Path, rows: dict[str, Any], kinds: set[str]) -> None:
    """What the rows say beyond their types: kinds, states, paths, and the links between them."""
    ids: set[str] = set()
    for index, task in enumerate(rows["tasks"]):
        where = f"tasks[{index}]"
        if task["kind"] not in kinds or not _safe_name(task["kind"]):
            raise _bad(path, where, "kind", f"{task['kind']!r} is not a registered task kind "
                                            f"(known: {', '.join(sorted(kinds)) or 'none'})")
        if task.get("state", TaskState.PENDING) not in TaskState.ALL:
            raise _bad(path, where, "state", f"{task['state']!r} is not a task state "
                                             f"({', '.join(TaskState.ALL)})")
        ids.add(task["id"])
    seen: set[str] = set()
    for index, task_id in enumerate(rows["sweep_tasks"]):
        where = f"sweep_tasks[{index}]"
        if not isinstance(task_id, str):
            raise _bad(path, where, None, f"is a {type(task_id).__name__}; a task id is expected")
        if (problem := _hex_id_problem(task_id)) is not None:
            raise _bad(path, where, None, problem)
        if task_id in seen:
            raise _bad(path, where, None, f"task {task_id[:12]} is listed twice")
        seen.add(task_id)
    cells = {cell["id"] for cell in rows["cells"]}
    for key in ("sweep_tasks", "cell_tasks", *(m.__tablename__ for m in TASK_TABLES)):  # type: ignore[attr-defined]
        for index, row in enumerate(rows[key]):
            task_id = row if key == "sweep_tasks" else row["task_id"]
            if task_id not in ids:
                raise _bad(path, f"{key}[{index}]", None if key == "sweep_tasks" else "task_id",
                           f"task {task_id[:12]} is not among the archive's tasks")
            if key == "cell_tasks" and row["cell_id"] not in cells:
                raise _bad(path, f"{key}[{index}]", "cell_id",
                           f"cell {row['cell_id']} is not among the archive's cells")
    for index, row in enumerate(rows["artifacts"]):
        for name, problem in (("path", _relative_path_problem(row["path"])),
                              ("sha256", _hex_id_problem(row["sha256"]) and
                               f"{row['sha256']!r} is not a sha256 (64 lowercase hex digits)")):
            if problem:
                raise _bad(path, f"artifacts[{index}]", name, problem)


def read_archive_rows(path: Path, kinds: Collection[str]) -> dict[str, Any]:
    """The rows of an archive, every one checked (:func:`check_archive_rows`; a UsageError
    names what is wrong). ``kinds``: the task kinds allowed (default: the registry's)."""
    try:
        with tarfile.open(path, "r") as tar:
            try:
                member = tar.getmember(ARCHIVE_ROWS)
            except KeyError:
                raise _not_archive(path, f"no {ARCHIVE_ROWS} in it") from None
            if not member.isfile():
                raise _not_archive(path, f"its {ARCHIVE_ROWS} is not a regular file")
            if member.size > MAX_ROWS_BYTES:
                raise _not_archive(path, f"its {ARCHIVE_ROWS} has {member.size} bytes; at most "
                                         f"{MAX_ROWS_BYTES} are read")
            handle = tar.extractfile(member)
            assert handle is not None  # a regular file
            payload = handle.read(MAX_ROWS_BYTES + 1)
        rows = json.loads(payload)
    except FileNotFoundError:
        raise UsageError(f"{path}: no such archive") from None
    except RecursionError:
        raise _not_archive(path, f"its {ARCHIVE_ROWS} nests too deep") from None
    except (*_ARCHIVE_ERRORS, ValueError, OSError) as exc:
        raise _not_archive(path, f"{exc.__class__.__name__}: {exc}") from None
    check_archive_rows(path, rows, kinds)
    return rows


@dataclass
class RestoreSummary:
    name: str
    new_tasks: int
    existing_tasks: int
    files: int


def _inside(path: Path, target: Path, root: Path) -> Path:
    """``target``, once links are resolved a path strictly inside ``root`` (else UsageError)."""
    real_root, real = root.resolve(), target.resolve()
    if real_root not in real.parents:
        raise UsageError(f"{path}: {target} resolves to {real}, outside the store's folder "
                         f"{real_root}; nothing was restored")
    return target


def restore_archive(store: Store, path: Path, kinds: Collection[str]) -> RestoreSummary:
    """Load an archive into ``store``: the sweep (whose name must be free) and its tasks.

    Every row is checked first (:func:`read_archive_rows`), then every tar member
    (:func:`_unpack_new`), then every folder it would write (inside the store's folders).
    Tasks the store already has keep their rows and files; new tasks get their rows and their
    published files, which are unpacked into a staging folder and checked against their
    manifests and recorded checksums before anything is renamed into place or committed.
    """
    rows = read_archive_rows(path, kinds)
    name = rows["sweep"]["name"]
    layout = store.layout
    ids = {t["id"] for t in rows["tasks"]}
    inputs = sorted({e["input_id"] for e in rows["edges"]} - ids)
    with store.session(readonly=True) as session:
        if session.scalar(select(SweepModel.id).where(SweepModel.name == name)) is not None:
            raise UsageError(f"{path}: the store already has a sweep named '{name}'; delete or "
                             "rename it first")
        known: set[str] = set()
        for part in chunks(sorted(ids)):
            known.update(session.scalars(select(TaskModel.id).where(TaskModel.id.in_(part))))
        found: set[str] = set()
        for part in chunks(inputs):
            found.update(session.scalars(select(TaskModel.id).where(TaskModel.id.in_(part))))
    for index, edge in enumerate(rows["edges"]):
        if edge["input_id"] not in ids | found:
            raise _bad(path, f"edges[{index}]", "input_id", f"task {edge['input_id'][:12]} is "
                                                            "neither in the archive nor the store")
    new = {t["id"]: t for t in rows["tasks"] if t["id"] not in known}
    targets = {task_id: _inside(path, layout.artifact_dir(t["kind"], task_id), layout.artifacts)
               for task_id, t in new.items()}
    layout.artifacts.mkdir(parents=True, exist_ok=True)  # staged beside: renames stay local
    staging = layout.artifacts / f"{RESTORE_PREFIX}{os.getpid()}.{time.time_ns()}"
    moved: list[Path] = []
    moved_logs: list[Path] = []
    try:
        files = _unpack_new(path, staging, {i: t["kind"] for i, t in new.items()},
                            set(kinds))
        checksums: dict[str, dict[str, tuple[str, int]]] = {}
        for row in rows["artifacts"]:
            checksums.setdefault(row["task_id"], {})[row["path"]] = (row["sha256"], row["bytes"])
        for task in new.values():
            folder = staging / "artifacts" / task["kind"] / task["id"]
            _check_staged_manifest(path, task["id"], folder)
            if task["state"] == TaskState.SUCCEEDED:
                problems = verify_manifest(folder, checksums.get(task["id"], {}))
                if problems:
                    raise UsageError(f"{path}: task {task['id'][:12]} does not match its "
                                     f"checksums: {problems[0]}")
        with store.session() as session:
            insert_archive_rows(session, rows, set(new))
            for task_id, task in new.items():
                source = staging / "artifacts" / task["kind"] / task_id
                if source.is_dir():
                    target = _inside(path, targets[task_id], layout.artifacts)
                    target.parent.mkdir(parents=True, exist_ok=True)
                    if target.exists() or target.is_symlink():
                        _remove_folder(_inside(path, target, layout.artifacts))
                    os.replace(source, target)
                    moved.append(target)
            logs = staging / "logs"
            if logs.is_dir():
                for log in sorted(logs.rglob("*.log")):
                    if not log.is_file() or log.is_symlink():
                        continue
                    target = _inside(path, layout.logs / log.relative_to(logs), layout.logs)
                    target.parent.mkdir(parents=True, exist_ok=True)
                    os.replace(log, target)
                    moved_logs.append(target)
    except BaseException:
        for target in moved:
            shutil.rmtree(target, ignore_errors=True)
        for target in moved_logs:
            target.unlink(missing_ok=True)
        raise
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return RestoreSummary(name, len(new), len(known), files)


def _check_staged_manifest(path: Path, task_id: str, folder: Path) -> None:
    """A staged task's manifest lists regular files below its folder, each with its size and
    sha256 (what ``verify_manifest``, ``gc`` and a later archive read; a UsageError if not)."""
    manifest_file = folder / MANIFEST_FILE
    if not manifest_file.is_file():
        return  # none: an unpublished task (a published one fails verify_manifest)
    where = f"task {task_id[:12]}'s {MANIFEST_FILE}"
    try:
        if manifest_file.stat().st_size > MAX_ROWS_BYTES:
            raise UsageError(f"{path}: {where} is larger than {MAX_ROWS_BYTES} bytes")
        manifest = json.loads(manifest_file.read_bytes())
    except (ValueError, RecursionError) as exc:
        raise UsageError(f"{path}: {where} is not JSON ({exc.__class__.__name__})") from None
    files = manifest.get("files") if isinstance(manifest, dict) else None
    if not isinstance(files, dict) or _too_deep(manifest, MAX_ROWS_DEPTH):
        raise UsageError(f"{path}: {where} is not a manifest (no \"files\" object, or too deep)")
    for name, info in files.items():
        problem = _relative_path_problem(name)
        if problem is None and not (isinstance(info, dict) and isinstance(info.get("sha256"), str)
                                    and type(info.get("bytes")) is int):
            problem = f"{name!r} has no sha256 and bytes"
        if problem is None:
            listed = folder / name
            if (listed.exists() or listed.is_symlink()) and \
                    (listed.is_symlink() or not listed.is_file()):
                problem = f"{name!r} is not a regular file"
        if problem is not None:
            raise UsageError(f"{path}: {where}: file {problem}")


def _member_task(path: Path, member: tarfile.TarInfo, kinds: set[str]) -> tuple[str, str | None]:
    """(task id, kind or None for a log) of a tar member other than the rows, checked: a
    regular file under artifacts/<kind>/<id>/ or logs/<id[:2]>/<id>.<…> (else UsageError)."""
    name = member.name
    parts = tuple(name.split("/"))
    allowed = "only regular files under artifacts/<kind>/<task id>/ and logs/ are"
    if not member.isfile():
        raise UsageError(f"{path}: member '{name}' is not a regular file; {allowed}")
    if name.startswith("/") or "\\" in name or ".." in parts or "" in parts[:-1] or \
            PurePosixPath(name).is_absolute():
        raise UsageError(f"{path}: member '{name}' leaves the archive's folders; {allowed}")
    if parts[0] == "artifacts" and len(parts) > 3 and all(parts[3:]):
        kind, task_id = parts[1], parts[2]
        if kind not in kinds or not _safe_name(kind):
            raise UsageError(f"{path}: member '{name}': {kind!r} is not a registered task kind")
        if not _is_task_id(task_id):
            raise UsageError(f"{path}: member '{name}': {task_id!r} is not a task id")
        return task_id, kind
    if parts[0] == "logs" and len(parts) == 3:
        task_id, dot, rest = parts[2].partition(".")
        if not _is_task_id(task_id) or parts[1] != task_id[:2] or not dot or not _safe_name(rest):
            raise UsageError(f"{path}: member '{name}' is not logs/<id[:2]>/<task id>.<attempt>"
                             ".log")
        return task_id, None
    raise UsageError(f"{path}: unexpected member '{name}'; {allowed}")


def _unpack_new(path: Path, staging: Path, new: dict[str, str], kinds: set[str]) -> int:
    """Unpack the files of the new tasks (``new``: task id → kind) into ``staging``.

    Every member is checked before any is extracted (:func:`_member_task`): regular files
    under artifacts/<kind>/<id>/ (the kind the rows give the task) and logs/ only.
    """
    count = 0
    try:
        with tarfile.open(path, "r") as tar:
            wanted: list[tarfile.TarInfo] = []
            for member in tar.getmembers():
                if member.name == ARCHIVE_ROWS:
                    continue
                task_id, kind = _member_task(path, member, kinds)
                if task_id not in new:
                    continue
                if kind is not None and kind != new[task_id]:
                    raise UsageError(f"{path}: member '{member.name}': task {task_id[:12]} is "
                                     f"a {new[task_id]} task in the rows, not {kind}")
                wanted.append(member)
            for member in wanted:
                tar.extract(member, staging, filter="data")
                count += 1
    except _ARCHIVE_ERRORS as exc:
        raise _not_archive(path, f"{exc.__class__.__name__}: {exc}") from None
    except OSError as exc:
        if exc.errno is not None:  # writing the staging folder failed: not the archive's fault
            raise
        raise _not_archive(path, f"{exc.__class__.__name__}: {exc}") from None
    return count
