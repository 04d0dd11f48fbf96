"""LeRobot v3 datasets in and out of the project's episode store.

A LeRobot v3 dataset is a folder::

    meta/info.json                                    codebase_version "v3.0", fps, features, …
    meta/tasks.parquet                                task strings (index) → task_index
    meta/stats.json                                   per-feature min/max/mean/std/count
    meta/episodes/chunk-000/file-000.parquet          one row per episode (length, where its
                                                      frames and video segments are)
    data/chunk-000/file-000.parquet                   one row per frame (low-dim features,
                                                      timestamp, frame/episode/global index)
    videos/<camera key>/chunk-000/file-000.mp4        camera streams, episodes back to back

:func:`read_info` checks ``meta/info.json``; :func:`resolve_mapping` maps the user's feature
names onto the fields the project needs (``state``, ``action``, optionally ``slider_state``,
``target`` and the camera pair); :class:`LeRobotReader` yields episodes as arrays (images
resized and centre-cropped on request) and :func:`convert_to_zarr` writes them as an episode
store. :func:`export_lerobot` writes any :class:`~cotrainctl.data.episodes.EpisodeDataset` in
the same layout (parquet through pyarrow, MP4 through PyAV).

pyarrow and PyAV come with the optional extra ``cotrainctl[lerobot]``; without them every entry
point raises :class:`~cotrainctl.errors.DatasetError` naming the pip command.

The package is split by job: :mod:`.format` (the layout, ``meta/info.json``), :mod:`.mapping`
(the user's ``--map`` / mapping file / ``--image-size`` and the feature mapping),
:mod:`.reader` and :mod:`.writer`; the names below are its public API.
"""

from cotrainctl.data.lerobot.format import (
    DEFAULT_FEATURES,
    DEFAULT_TASK,
    INSTALL_HINT,
    LeRobotInfo,
    is_lerobot_dataset,
    read_info,
    require_extra,
)
from cotrainctl.data.lerobot.mapping import (
    FieldSource,
    load_mapping_file,
    mapping_text,
    parse_image_size,
    parse_mapping_options,
    resolve_mapping,
)
from cotrainctl.data.lerobot.reader import (
    LeRobotReader,
    convert_to_zarr,
    read_provenance,
    resize_crop,
)
from cotrainctl.data.lerobot.writer import (
    export_lerobot,
)

__all__ = [
    "DEFAULT_FEATURES",
    "DEFAULT_TASK",
    "FieldSource",
    "INSTALL_HINT",
    "LeRobotInfo",
    "LeRobotReader",
    "convert_to_zarr",
    "export_lerobot",
    "is_lerobot_dataset",
    "load_mapping_file",
    "mapping_text",
    "parse_image_size",
    "parse_mapping_options",
    "read_info",
    "read_provenance",
    "require_extra",
    "resize_crop",
    "resolve_mapping",
]
