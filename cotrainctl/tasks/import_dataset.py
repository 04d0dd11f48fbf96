"""The ``import`` kind: register an external episode store (e.g. real-robot demos).

Two source formats:

* ``zarr``: the project's episode store. It is validated first (layout, shapes, dtypes,
  episode ends); a store that does not fit fails the task with the first problem found.
  ``reference`` records the store's absolute path (``store.json``) and reads it in place;
  ``copy`` copies it into the artifact. With ``image_size`` the copy's camera images are
  resized and centre-cropped (a converted copy: ``mode`` must be ``copy``).
* ``lerobot``: a LeRobot v3 dataset folder (:mod:`cotrainctl.data.lerobot`), always converted
  into ``episodes.zarr`` in the artifact; ``mapping`` names the features that feed the
  project's fields, ``image_size`` resizes and centre-crops its camera images.

The source is opened read-only and never modified. A conversion is redone from scratch when
an attempt is resumed (the partial store is replaced).
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import Field, model_validator

from cotrainctl.data.fingerprint import content_sha256, fingerprint, outside_links
from cotrainctl.errors import TaskError
from cotrainctl.tasks.base import (
    DATASET,
    Resources,
    TaskContext,
    TaskKind,
    TaskParams,
    TaskResult,
)

STORE_DIR = "episodes.zarr"
#: a referenced import's record: the data's path, fingerprint and content checksum
REFERENCE_FILE = "store.json"


class ImportParams(TaskParams):
    path: str
    mode: Literal["reference", "copy"] = "reference"
    format: Literal["zarr", "lerobot"] = "zarr"
    #: LeRobot only: project field → feature name (``NAME`` or ``NAME[start:stop]``)
    mapping: dict[str, str] = Field(default_factory=dict)
    #: (H, W) camera images are resized and centre-cropped to; None keeps them as stored
    image_size: tuple[Annotated[int, Field(gt=0, le=1024)],
                      Annotated[int, Field(gt=0, le=1024)]] | None = None

    @model_validator(mode="after")
    def _converted_copies(self) -> ImportParams:
        if self.mode == "reference" and (self.format == "lerobot" or self.image_size):
            raise ValueError("a LeRobot dataset or a resized import is converted into the "
                             "store: mode must be 'copy'")
        if self.mapping and self.format != "lerobot":
            raise ValueError("mapping applies to LeRobot datasets only")
        return self


class ImportTask(TaskKind):
    """Register an external episode store (zarr, in place or copied; LeRobot, converted)."""

    name = "import"
    version = 1
    produces = frozenset({DATASET})
    Params = ImportParams
    slot = Resources(cpus=1, memory_gb=2.0, time_min=60)

    def run(self, params: TaskParams, ctx: TaskContext) -> TaskResult:
        params = self.params_of(params, ImportParams)
        source = Path(params.path).expanduser().resolve()
        target = ctx.output_dir / STORE_DIR
        if params.format == "lerobot":
            from cotrainctl.data.lerobot import convert_to_zarr

            shutil.rmtree(target, ignore_errors=True)
            summary = convert_to_zarr(source, target, params.mapping,
                                      image_size=params.image_size, progress=ctx.progress)
            extra: dict[str, Any] = {"format": "lerobot", "fps": summary["fps"],
                                     "mapping": summary["mapping"]}
        else:
            from cotrainctl.data.episodes import validate_store

            summary = validate_store(source)
            extra = {}
            if params.image_size is not None:
                shutil.rmtree(target, ignore_errors=True)
                resized_copy(source, target, params.image_size, ctx.progress)
                summary = validate_store(target)
            elif params.mode == "reference":
                # what the data is now: views and `cotrainctl verify` compare the fingerprint
                reference = {"path": str(source), "fingerprint": fingerprint(source),
                             "sha256": content_sha256(source, ctx.progress)}
                (ctx.output_dir / REFERENCE_FILE).write_text(json.dumps(reference, indent=1))
                extra["sha256"] = reference["sha256"]
            else:
                links = outside_links(source)
                if links:
                    raise TaskError(f"{source}: symbolic links point outside the dataset "
                                    f"({', '.join(links[:5])}); a copy would follow them")
                shutil.copytree(source, target)
        ctx.progress(1, 1)
        shape = summary["image_shape"]
        return TaskResult({"episodes": summary["episodes"], "frames": summary["frames"],
                           "image_shape": list(shape) if shape else None, "mode": params.mode,
                           "source": str(source), **extra})


def resized_copy(source: Path, target: Path, size: tuple[int, int], progress: Any = None,
                 ) -> None:
    """Copy a zarr episode store with its camera images resized and centre-cropped."""
    from cotrainctl.data.episodes import IMAGE_KEYS, EpisodeDataset, EpisodeWriter
    from cotrainctl.data.lerobot import resize_crop

    dataset = EpisodeDataset.open(source)
    size_attr: Any = size[0] if size[0] == size[1] else list(size)
    writer = EpisodeWriter(target, {**dataset.attrs, "image_size": size_attr,
                                    "resized_from": str(source)})
    for number, episode in enumerate(dataset.episodes(), start=1):
        writer.add({key: resize_crop(value, size) if key in IMAGE_KEYS else value
                    for key, value in episode.items()})
        if progress is not None:
            progress(number, dataset.n_episodes)
