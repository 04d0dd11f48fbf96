"""The end of a sweep's life, and what the store's disk commands share.

* :func:`plan_sweep_delete` / :func:`apply_sweep_delete` remove a sweep's rows and files, except
  tasks another sweep uses (``sweep_tasks``) and every input of a task that stays.
* :class:`StoreFiles` walks the store's folders once (bytes per task and category), for
  ``store du`` (:mod:`cotrainctl.store.usage`) and ``store gc`` (:mod:`cotrainctl.store.gc`);
  :func:`remove_folder`, :func:`busy` and :func:`logs_of` are what removals share with
  ``sweep archive|restore`` (:mod:`cotrainctl.store.archive`).

This module decides and moves files; the rows it changes are written by
:mod:`cotrainctl.store.writes` (:func:`~cotrainctl.store.writes.delete_sweep_rows`).
"""

from __future__ import annotations

import os
import shutil
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session

from cotrainctl.errors import UsageError
from cotrainctl.store.db import Store, StoreLayout
from cotrainctl.store.models import EdgeModel, SweepTaskModel, TaskModel, TaskState
from cotrainctl.store.queries import chunks, find_sweep
from cotrainctl.store.writes import delete_sweep_rows

Progress = Callable[[int, int], None]
#: the store's folder categories, measured and removed per task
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
                if is_task_id(folder.name):
                    files.artifacts[folder.name] = folder_bytes(folder)
                    files.artifact_kind[folder.name] = kind_dir.name
                else:
                    files.leftovers[folder] = folder_bytes(folder)
        for folder in _subfolders(layout.work):
            if is_task_id(folder.name):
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


def is_task_id(name: str) -> bool:
    return len(name) == 64 and all(c in "0123456789abcdef" for c in name)


def busy(task: Any, now: float) -> bool:
    """Running, or leased by a coordinator whose lease has not expired."""
    return task.state == TaskState.RUNNING or (task.lease_owner is not None
                                               and task.lease_expires > now)


def remove_folder(path: Path) -> None:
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
        sizes["logs"] += sum(folder_bytes(p) for p in logs_of(layout, task_id))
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
            if busy(task, now):
                raise UsageError(f"sweep '{name}': task {task.id[:12]} ({task.kind}) is running "
                                 f"or leased by a coordinator; wait for it or run cotrainctl "
                                 f"cancel {name} first")
            kinds[task.id] = task.kind
    return sweep.id, dict(sorted(kinds.items())), sorted(shared)


def logs_of(layout: StoreLayout, task_id: str) -> list[Path]:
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
        remove_folder(layout.artifact_dir(kind, task_id))
        remove_folder(layout.workdir(task_id))
        for log in logs_of(layout, task_id):
            log.unlink(missing_ok=True)
        if progress is not None:
            progress(done, len(plan.remove))
    remove_folder(layout.reports / plan.name)
    return plan.total_bytes
