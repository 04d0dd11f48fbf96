"""``store gc``: what can go without changing any result, and its removal.

* :func:`plan_gc` lists the work folders of published tasks (a succeeded task with an intact
  manifest is never run again, so its resumable state is dead weight), leftovers of tasks the
  store does not know, discarded outputs, and with ``keep_chosen`` the checkpoints no
  evaluation chose (of the kinds that produce policies, judged by the kinds that produce
  evaluations: the caller names both). :func:`apply_gc` removes them, re-checking each one
  first (a task a coordinator is running or holds a lease on is never touched; a work folder
  whose execution lock is held is skipped).
* Superseded tasks (:func:`superseded_tasks`): tasks no sweep plans any more that never
  succeeded — the failed tasks of a plan a corrected recipe replaced, and the tasks that waited
  on them. ``status`` counts them apart from the sweeps' own tasks; ``gc`` removes their rows,
  work folders and logs (a sweep that plans them again starts them afresh).
* A checkpoint removal keeps ``verify`` passing: the store's checksum rows go first, then the
  manifest is rewritten without the files, then the files go; a crash between two steps leaves
  a manifest that still matches every file it lists and every checksum the store recorded.

Rows are changed through :mod:`cotrainctl.store.writes`
(:func:`~cotrainctl.store.writes.delete_task_rows`,
:func:`~cotrainctl.store.writes.forget_artifacts`).
"""

from __future__ import annotations

import fcntl
import json
import os
import time
from collections.abc import Collection
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session

from cotrainctl.fsutil import atomic_write_text
from cotrainctl.store.db import Store, StoreLayout
from cotrainctl.store.lifecycle import (
    Progress,
    StoreFiles,
    busy,
    folder_bytes,
    logs_of,
    remove_folder,
)
from cotrainctl.store.models import (
    ArtifactModel,
    EdgeModel,
    SweepTaskModel,
    TaskModel,
    TaskState,
    table,
)
from cotrainctl.store.queries import chunks
from cotrainctl.store.writes import (
    delete_task_rows,
    forget_artifacts,
)
from cotrainctl.workdir import (
    CHECKPOINTS_DIR,
    EXEC_LOCK,
    MANIFEST_FILE,
    fsync_path,
    read_manifest,
)

#: checkpoint folders that are always kept (finetunes, analyses and exports read them)
ALWAYS_KEPT = ("latest",)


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
    #: the kinds whose tasks judge a policy's checkpoints (re-read before a prune)
    evaluation_kinds: frozenset[str] = frozenset()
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
    found = {r.id: (r.kind, r.state) for r in rows if not busy(r, now)}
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


@dataclass(frozen=True)
class KeepChosen:
    """Prune the checkpoints no evaluation chose: of the tasks of ``policy_kinds`` (kinds that
    produce policies), judged by the tasks of ``evaluation_kinds`` that take them as input."""

    policy_kinds: frozenset[str]
    evaluation_kinds: frozenset[str]


def plan_gc(session: Session, layout: StoreLayout, *,
            keep_chosen: KeepChosen | None = None) -> GcPlan:
    """What ``gc`` would remove (reads only); with ``keep_chosen``, checkpoints too."""
    plan = GcPlan(evaluation_kinds=keep_chosen.evaluation_kinds if keep_chosen else frozenset())
    files = StoreFiles.scan(layout)
    now = time.time()
    tasks = {t.id: t for t in session.execute(select(
        TaskModel.id, TaskModel.kind, TaskModel.state, TaskModel.lease_owner,
        TaskModel.lease_expires))}
    kept_states: dict[str, int] = {}
    superseded = superseded_tasks(session, now)
    for task_id, (kind, _) in superseded.items():
        size = files.work.get(task_id, 0) + folder_bytes(layout.artifact_dir(kind, task_id)) \
            + sum(folder_bytes(p) for p in logs_of(layout, task_id))
        plan.items.append(GcItem(layout.workdir(task_id), size, REASON_SUPERSEDED, task_id))
    for task_id, size in sorted(files.work.items()):
        task = tasks.get(task_id)
        path = layout.workdir(task_id)
        if task_id in superseded:
            continue
        if task is None:
            plan.items.append(GcItem(path, size, REASON_UNKNOWN, task_id))
        elif busy(task, now):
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
        _plan_checkpoints(session, layout, tasks, now, plan, keep_chosen.policy_kinds)
    return plan


def chosen_checkpoints(session: Session, policy_id: str, evaluation_kinds: Collection[str],
                       ) -> tuple[set[str] | None, str]:
    """Checkpoints the evaluations (tasks of ``evaluation_kinds``) of a policy chose, or
    (None, why all must stay)."""
    rows = list(session.execute(
        select(TaskModel.id, TaskModel.kind, TaskModel.state, TaskModel.summary)
        .join(EdgeModel, EdgeModel.task_id == TaskModel.id)
        .where(EdgeModel.input_id == policy_id)))
    evals = [r for r in rows if r.kind in evaluation_kinds]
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
                      plan: GcPlan, policy_kinds: Collection[str]) -> None:
    for task_id, task in sorted(tasks.items()):
        if task.kind not in policy_kinds or task.state != TaskState.SUCCEEDED or \
                busy(task, now):
            continue
        folder = layout.artifact_dir(task.kind, task_id)
        if not published_intact(session, layout, task_id, task.kind):
            continue
        chosen, why = chosen_checkpoints(session, task_id, plan.evaluation_kinds)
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
                remove_folder(item.path)
                result.freed += item.bytes
                result.removed += 1
        else:
            remove_folder(item.path)
            result.freed += item.bytes
            result.removed += 1
        if progress is not None:
            progress(done, total)
    for done, prune in enumerate(plan.prunes, start=len(plan.items) + 1):
        _prune_checkpoints(store, layout, prune, plan.evaluation_kinds, result)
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
        remove_folder(layout.workdir(item.task_id))
        remove_folder(layout.artifact_dir(kind, item.task_id))
        for log in logs_of(layout, item.task_id):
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
                  and not busy(task, time.time())
                  and published_intact(session, store.layout, task.id, task.kind))
        if not ok:
            result.skipped.append(f"{item.path}: its task is no longer published and idle")
            return
        remove_folder(item.path)
        result.freed += item.bytes
        result.removed += 1
    finally:
        os.close(fd)


def _prune_checkpoints(store: Store, layout: StoreLayout, prune: CheckpointPrune,
                       evaluation_kinds: Collection[str], result: GcResult) -> None:
    """Store rows, then the manifest, then the files (``verify`` passes after every step)."""
    with store.session() as session:
        task = session.get(TaskModel, prune.task_id)
        chosen, _ = chosen_checkpoints(session, prune.task_id, evaluation_kinds)
        if task is None or task.state != TaskState.SUCCEEDED or busy(task, time.time()) or \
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
        remove_folder(prune.folder / CHECKPOINTS_DIR / name)
    result.freed += prune.bytes
    result.removed += len(prune.checkpoints)
