"""Run one attempt of one task inside a worker: the same code for every runner.

``execute(item)`` validates the params, builds the :class:`TaskContext`, calls the kind, then
publishes the outputs: a checksum manifest is written into the staging folder and the folder is
renamed atomically to ``artifact_dir``. A task whose artifact folder already holds a manifest
is finished and is not run again (idempotence across coordinators and requeued jobs).
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import sys
import time
from pathlib import Path
from typing import Any

from cotrainctl.runners.base import WorkItem
from cotrainctl.tasks.base import MANIFEST_FILE, InputArtifact, TaskContext
from cotrainctl.tasks.registry import get_kind

STAGING = "output.staging"
RESULT_FILE = "result.json"


def _checksum(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def write_manifest(folder: Path, summary: dict[str, Any]) -> dict[str, Any]:
    """Checksum every file under ``folder`` and write ``MANIFEST.json`` last."""
    files = {}
    for path in sorted(folder.rglob("*")):
        if path.is_file() and path.name != MANIFEST_FILE:
            files[str(path.relative_to(folder))] = {"sha256": _checksum(path),
                                                    "bytes": path.stat().st_size}
    manifest = {"files": files, "summary": summary, "written_at": time.time()}
    tmp = folder / (MANIFEST_FILE + ".tmp")
    tmp.write_text(json.dumps(manifest, indent=1))
    os.replace(tmp, folder / MANIFEST_FILE)
    return manifest


def read_finished(artifact_dir: Path) -> dict[str, Any] | None:
    """The summary of a published task, or None if it has not been published."""
    manifest = artifact_dir / MANIFEST_FILE
    if not manifest.exists():
        return None
    return json.loads(manifest.read_text()).get("summary", {})


def build_context(item: WorkItem) -> TaskContext:
    workdir = Path(item.workdir)
    workdir.mkdir(parents=True, exist_ok=True)
    staging = workdir / STAGING
    staging.mkdir(exist_ok=True)
    inputs = {
        role: InputArtifact(role=role, task_id=ref["task_id"], kind=ref["kind"],
                            params=ref["params"], path=Path(ref["path"]))
        for role, ref in item.inputs.items()
    }
    return TaskContext(task_id=item.task_id, kind=item.kind, workdir=workdir, output_dir=staging,
                       inputs=inputs, resources=item.resources, attempt=item.attempt)


def execute(item: WorkItem) -> dict[str, Any]:
    """Run the task described by ``item``; return its summary. Raises on failure."""
    artifact_dir = Path(item.artifact_dir)
    done = read_finished(artifact_dir)
    if done is not None:
        return done
    kind = get_kind(item.kind)
    params = kind.Params.model_validate(item.params)
    _limit_threads(item.resources.cpus)
    ctx = build_context(item)
    try:
        result = kind.run(params, ctx)
    finally:
        ctx.close()
    summary = dict(result.summary)
    write_manifest(ctx.output_dir, summary)
    artifact_dir.parent.mkdir(parents=True, exist_ok=True)
    if artifact_dir.exists():  # a half-published folder from a crash between rename and manifest
        shutil.rmtree(artifact_dir)
    os.replace(ctx.output_dir, artifact_dir)
    (Path(item.workdir) / RESULT_FILE).write_text(json.dumps(summary))
    return summary


def _limit_threads(cpus: int) -> None:
    """Keep a task on the cpus it asked for (torch and BLAS default to every core)."""
    n = str(max(1, cpus))
    for var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
        os.environ.setdefault(var, n)
    if "torch" in sys.modules:
        sys.modules["torch"].set_num_threads(max(1, cpus))


def run_inline(kind: str, params: dict[str, Any], root: Path | str, *, task_id: str = "t0",
               inputs: dict[str, dict[str, Any]] | None = None, cpus: int = 1) -> Path:
    """Run a task in this process without a store (notebooks and tests). Returns its artifact dir.

    ``inputs`` maps role → ``{"task_id", "kind", "params", "path"}`` of finished inputs.
    """
    root = Path(root)
    from cotrainctl.tasks.base import Resources

    item = WorkItem(task_id=task_id, kind=kind, params=params, inputs=inputs or {},
                    workdir=str(root / "work" / task_id),
                    artifact_dir=str(root / "artifacts" / kind / task_id),
                    log_path=str(root / "logs" / f"{task_id}.log"),
                    resources=Resources(cpus=cpus))
    execute(item)
    return Path(item.artifact_dir)


def input_ref(kind: str, task_id: str, artifact_dir: Path, params: dict[str, Any] | None = None,
              ) -> dict[str, Any]:
    """The input description ``run_inline`` and ``WorkItem.inputs`` expect."""
    return {"task_id": task_id, "kind": kind, "params": params or {}, "path": str(artifact_dir)}
