"""The ``dataset`` kind: the first N episodes of a generator's shards, as one dataset.

Generation is sharded: shard ``k`` of a (env, shifts, expert, seed) generator holds its episodes
``k·shard_size … (k+1)·shard_size − 1``, each drawn from its own seeded stream, so the first N
episodes do not depend on how many were asked for. A dataset of N demos is a *view*: a manifest
listing the shard stores and N; nothing is copied. Requests for 50 and 2000 demos of the same
generator share their first shards — the prefix reuse of the planner.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from pydantic import Field

from cotrainctl.data.episodes import EpisodeDataset
from cotrainctl.errors import TaskError
from cotrainctl.tasks.base import (
    DATASET,
    InputArtifact,
    Resources,
    TaskContext,
    TaskKind,
    TaskParams,
    TaskResult,
    WorkEstimate,
)

VIEW_FILE = "dataset.json"


class DatasetViewParams(TaskParams):
    #: None: every episode of the inputs (an imported dataset used whole)
    n_episodes: int | None = Field(ge=0, le=1_000_000)
    #: inputs are named shard00000, shard00001, …; their order is the episode order
    n_shards: int = Field(ge=0, le=1_000_000)


class DatasetViewTask(TaskKind):
    """The first N episodes of a generator's shards as one dataset: a manifest, no copy."""

    name = "dataset"
    version = 1
    produces = frozenset({DATASET})
    Params = DatasetViewParams
    slot = Resources(cpus=1, memory_gb=0.5, time_min=5)

    def estimate(self, params: TaskParams, inputs: Mapping[str, Mapping[str, Any]],
                 ) -> WorkEstimate:
        """A view only reads its shards' metadata: about a second, whatever its size."""
        return WorkEstimate(prior_s=1.0)

    def run(self, params: TaskParams, ctx: TaskContext) -> TaskResult:
        params = self.params_of(params, DatasetViewParams)
        shards = [ctx.input(shard_role(k)) for k in range(params.n_shards)]
        dataset = EpisodeDataset.open([store_path(a) for a in shards], params.n_episodes)
        view = {"stores": [_view_entry(a) for a in shards], "n_episodes": params.n_episodes,
                "attrs": dataset.attrs, "frames": dataset.n_frames}
        (ctx.output_dir / VIEW_FILE).write_text(json.dumps(view, indent=2))
        ctx.progress(1, 1)
        return TaskResult({"episodes": dataset.n_episodes, "frames": dataset.n_frames})


def shard_role(index: int) -> str:
    return f"shard{index:05d}"


def _view_entry(shard: InputArtifact) -> str:
    """How a view names a shard's store: relative to the artifacts root when the store is a
    generated shard inside it (so a store folder can be moved or copied whole), else absolute
    (an import that references data in place)."""
    store = store_path(shard)
    if store == shard.path / "episodes.zarr" and shard.path.name == shard.task_id:
        return f"{shard.path.parent.name}/{shard.task_id}/episodes.zarr"
    return str(store.resolve())


def store_path(artifact: InputArtifact) -> Path:
    """The zarr store inside a ``datagen`` or ``import`` task's output."""
    ref = artifact.path / "store.json"
    if ref.exists():  # an import that references data in place
        reference = json.loads(ref.read_text())
        path = Path(reference["path"])
        if "fingerprint" in reference:  # imports before fingerprints were recorded: trusted
            from cotrainctl.data.fingerprint import changed_since

            problem = changed_since(path, reference["fingerprint"])
            if problem is not None:
                raise TaskError(f"input '{artifact.role}': {problem}; re-import it "
                                f"(cotrainctl retry --force {artifact.task_id[:12]})")
        return path
    return artifact.path / "episodes.zarr"


def open_dataset(artifact: InputArtifact, *, validate: bool = False) -> EpisodeDataset:
    """Open a dataset input: a ``dataset`` view, or a single ``datagen``/``import`` output."""
    view_file = artifact.path / VIEW_FILE
    if view_file.exists():
        view: dict[str, Any] = json.loads(view_file.read_text())
        # relative entries live in the same store: <artifacts>/<kind>/<id>/episodes.zarr
        artifacts_root = artifact.path.parent.parent
        stores = [artifacts_root / entry for entry in view["stores"]]
        return EpisodeDataset.open(stores, view["n_episodes"], validate=validate)
    return EpisodeDataset.open(store_path(artifact), validate=validate)
