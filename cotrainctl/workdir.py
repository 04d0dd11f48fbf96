"""What a task's workdir and published folder hold: file names, checksum manifests, the fence.

A neutral module (no project imports): the store (verify, gc), the runners (the coordinator's
fence, Slurm results), the execution of a task (``tasks.execute``) and the task kinds all name
these files through it, so a file name is written in one place.

Workdir (``<store>/work/<task id>/``)::

    events.jsonl               metrics, trials and records the task reports (read into the store)
    progress.json              the last progress report; its mtime is the task's heartbeat
    FENCE.json, .fence.lock    the one attempt that may run and publish (the lease holder's)
    .exec.lock                 held (flock) by the execution running in the workdir
    output.staging/            outputs being written; renamed to the published folder
    result.json                the summary of the last successful execution
    slurm-result.<n>.json      a Slurm job's outcome of attempt n (JSON, never a pickle)
    checkpoints/               training checkpoints (resume)

Published folder (``<store>/artifacts/<kind>/<task id>/``): the outputs and ``MANIFEST.json``
(sha256 and size of every file), written last and fsynced. Logs:
``<store>/logs/<first two characters of the id>/<task id>.<attempt>.log``.
"""

from __future__ import annotations

import errno
import fcntl
import hashlib
import json
import os
import time
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from cotrainctl.fsutil import atomic_write_text

EVENTS_FILE = "events.jsonl"
PROGRESS_FILE = "progress.json"
MANIFEST_FILE = "MANIFEST.json"
STAGING = "output.staging"
RESULT_FILE = "result.json"
#: a Slurm job's outcome of one attempt (``.format(attempt=n)``)
SLURM_RESULT_FILE = "slurm-result.{attempt}.json"
#: written by the lease holder into the workdir: the one attempt that may run and publish
FENCE_FILE = "FENCE.json"
FENCE_LOCK = ".fence.lock"
#: held (flock) by the execution running in a workdir; the next one waits for it to die
EXEC_LOCK = ".exec.lock"
#: the folder of training checkpoints, in a workdir and in a published train/finetune folder
CHECKPOINTS_DIR = "checkpoints"
#: the log of attempt n of a task, under the store's ``logs/`` folder (``log_name``)
LOG_NAME = "{prefix}/{task_id}.{attempt}.log"
#: the suffix of a file being written (renamed into place when complete)
TMP_SUFFIX = ".tmp"
FSYNC_ENV = "COTRAINCTL_FSYNC"


def log_name(task_id: str, attempt: int) -> str:
    """The path of an attempt's log relative to the store's ``logs/`` folder."""
    return LOG_NAME.format(prefix=task_id[:2], task_id=task_id, attempt=attempt)


def checksum(path: Path) -> str:
    """The sha256 of a file, read in 1 MiB blocks."""
    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def fsync_enabled() -> bool:
    """Publication is fsynced unless ``COTRAINCTL_FSYNC=0`` (scratch stores, benchmarks)."""
    return os.environ.get(FSYNC_ENV, "1") != "0"


def fsync_path(path: Path) -> None:
    """Flush a file's or a directory's data and metadata to disk (best effort on odd FSes)."""
    if not fsync_enabled():
        return
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass  # e.g. a file system without fsync on directories
    finally:
        os.close(fd)


# -- manifests ------------------------------------------------------------------------------------
def write_manifest(folder: Path, summary: dict[str, Any]) -> dict[str, Any]:
    """Checksum every file under ``folder`` and write ``MANIFEST.json`` last, durably.

    Leftover ``*.tmp`` files (a writer killed before its rename) are removed first and never
    listed. Every file and sub-folder is fsynced before the manifest is written, and the
    manifest before it is renamed into place, so a manifest on disk describes complete files.
    The caller fsyncs ``folder`` itself once it is in its final place.
    """
    for leftover in [p for p in folder.rglob("*" + TMP_SUFFIX) if p.is_file()]:
        leftover.unlink()
    files = {}
    for path in sorted(folder.rglob("*")):
        if path.is_dir():
            fsync_path(path)
        elif path.is_file() and path.name != MANIFEST_FILE:
            files[str(path.relative_to(folder))] = {"sha256": checksum(path),
                                                    "bytes": path.stat().st_size}
            fsync_path(path)
    manifest = {"files": files, "summary": summary, "written_at": time.time()}
    atomic_write_text(folder / MANIFEST_FILE, json.dumps(manifest, indent=1),
                      fsync=fsync_enabled())
    return manifest


def read_manifest(artifact_dir: Path) -> dict[str, Any] | None:
    """The parsed manifest of a folder; None when it is missing, torn or not a manifest."""
    try:
        manifest = json.loads((artifact_dir / MANIFEST_FILE).read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(manifest, dict) or not isinstance(manifest.get("files"), dict):
        return None
    return manifest


def read_finished(artifact_dir: Path) -> dict[str, Any] | None:
    """The summary of a published task, or None if it has not been (completely) published.

    A torn or unreadable ``MANIFEST.json`` counts as not published: never raises.
    """
    manifest = read_manifest(artifact_dir)
    if manifest is None:
        return None
    summary = manifest.get("summary", {})
    return summary if isinstance(summary, dict) else {}


def verify_manifest(artifact_dir: Path, expected: dict[str, tuple[str, int]] | None = None,
                    ) -> list[str]:
    """Problems found checking a published folder against its manifest; [] when intact.

    Every listed file must exist with its size and sha256. ``expected`` (path → (sha256,
    bytes), e.g. the checksums the store recorded at publication) is checked as well, so a
    manifest rewritten to match tampered files is caught too.
    """
    if not (artifact_dir / MANIFEST_FILE).exists():
        return [f"{artifact_dir}: no {MANIFEST_FILE} (missing or unpublished)"]
    manifest = read_manifest(artifact_dir)
    if manifest is None:
        return [f"{artifact_dir / MANIFEST_FILE}: torn or unreadable"]
    problems = []
    files: dict[str, Any] = manifest["files"]
    for name, info in sorted(files.items()):
        path = artifact_dir / name
        try:
            size = path.stat().st_size
        except OSError:
            problems.append(f"{name}: missing")
            continue
        if size != info.get("bytes"):
            problems.append(f"{name}: {size} bytes, manifest says {info.get('bytes')}")
        elif checksum(path) != info.get("sha256"):
            problems.append(f"{name}: sha256 differs from the manifest")
    for name, (sha, size) in sorted((expected or {}).items()):
        info = files.get(name)
        if info is None:
            problems.append(f"{name}: recorded in the store, not in the manifest")
        elif info.get("sha256") != sha or info.get("bytes") != size:
            problems.append(f"{name}: manifest differs from the checksum recorded in the store")
    return problems


def verify_recorded(artifact_dir: Path, recorded: Mapping[str, tuple[str, int]],
                    finished_at: float | None) -> list[str]:
    """Problems found checking a published input against the checksums the store recorded
    (path → (sha256, bytes)) when its task succeeded at ``finished_at``; [] when intact.

    The store is the authority, not ``MANIFEST.json``: a file rewritten together with its
    manifest (both consistent, so :func:`verify_manifest` alone passes) differs from the
    store. Cheap in the common case, where nothing changed since publication: per file one
    ``stat`` and a comparison of its manifest entry with the store's; nothing is read. A
    file's sha256 is computed only when

    * its mtime is newer than ``finished_at`` (it was written after its task was recorded as
      finished; unknown ``finished_at``: always), or
    * its manifest entry differs from the store's (whoever rewrote the manifest may have
      rewritten the file keeping its size and mtime);

    and it must then equal the recorded one. The size is compared with the store's always.
    Also a problem: a manifest that is missing or torn, a file the manifest lists that the
    store never recorded (added later), a recorded file that is gone while the manifest still
    lists it. A recorded file gone from the manifest and the disk was pruned (``store gc``
    forgets the rows, then the manifest entries, then the files) and is no problem.

    Not caught here: a same-size change that keeps the file's mtime and its manifest entry
    (bit rot, a ``touch -r`` after a rewrite); ``cotrainctl verify`` hashes every file.
    """
    if not (artifact_dir / MANIFEST_FILE).exists():
        return [f"{artifact_dir}: no {MANIFEST_FILE} (missing or unpublished)"]
    manifest = read_manifest(artifact_dir)
    if manifest is None:
        return [f"{artifact_dir / MANIFEST_FILE}: torn or unreadable"]
    files: dict[str, Any] = manifest["files"]
    problems = [f"{name}: in the manifest, not recorded in the store"
                for name in sorted(set(files) - set(recorded))]
    for name, (sha, size) in sorted(recorded.items()):
        info = files.get(name)
        path = artifact_dir / name
        try:
            stat = path.stat()
        except OSError:
            if info is not None:
                problems.append(f"{name}: missing")
            continue
        if stat.st_size != size:
            problems.append(f"{name}: {stat.st_size} bytes, the store recorded {size}")
            continue
        listed = isinstance(info, dict) and info.get("sha256") == sha and info.get("bytes") == size
        newer = finished_at is None or stat.st_mtime > finished_at
        if (newer or not listed) and checksum(path) != sha:
            problems.append(f"{name}: sha256 differs from the checksum recorded in the store")
    return problems


# -- the fence ------------------------------------------------------------------------------------
@contextmanager
def flock(path: Path, *, wait_s: float | None = None) -> Iterator[None]:
    """An exclusive ``flock`` on ``path`` (created); waits ``wait_s`` (None: forever)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        deadline = None if wait_s is None else time.monotonic() + wait_s
        while True:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | (0 if deadline is None else fcntl.LOCK_NB))
                break
            except BlockingIOError:
                if deadline is not None and time.monotonic() > deadline:
                    raise TimeoutError(f"another process still holds {path} after {wait_s:.0f} s "
                                       "(an earlier execution of this task?)") from None
                time.sleep(0.1)
            except OSError as exc:  # a file system without locks: go on unlocked
                if exc.errno not in (errno.ENOLCK, errno.EOPNOTSUPP, errno.ENOSYS):
                    raise
                break
        yield
    finally:
        os.close(fd)


def write_fence(workdir: Path, attempt: int, epoch: int, owner: str) -> None:
    """Name the one attempt of a task that may run and publish (the lease holder calls this).

    An execution of another attempt in this workdir stops itself within half a second and
    never publishes (``tasks.execute``).
    """
    workdir.mkdir(parents=True, exist_ok=True)
    with flock(workdir / FENCE_LOCK):
        atomic_write_text(workdir / FENCE_FILE,
                          json.dumps({"attempt": attempt, "epoch": epoch, "owner": owner}))


def read_fence(workdir: Path) -> dict[str, Any] | None:
    """The workdir's fence, or None where no coordinator wrote one (``run_inline``)."""
    try:
        fence = json.loads((workdir / FENCE_FILE).read_text())
    except (OSError, ValueError):
        return None
    return fence if isinstance(fence, dict) else None


# -- progress -------------------------------------------------------------------------------------
def read_progress(workdir: Path) -> dict[str, Any] | None:
    """The task's last progress report, or None (none yet, or being replaced)."""
    try:
        return json.loads((workdir / PROGRESS_FILE).read_text())
    except (OSError, ValueError):
        return None


def heartbeat(workdir: Path) -> float | None:
    """When the task last reported progress (the mtime of ``progress.json``), or None."""
    try:
        return (workdir / PROGRESS_FILE).stat().st_mtime
    except OSError:
        return None
