"""Writing any :class:`~cotrainctl.data.episodes.EpisodeDataset` as a LeRobot v3 dataset
(:func:`export_lerobot`: parquet through pyarrow, MP4 through PyAV).
"""

from __future__ import annotations

import json
import shutil
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path
from typing import Any

import numpy as np

from cotrainctl.data.episodes import IMAGE_KEYS, LOWDIM_KEYS, EpisodeDataset
from cotrainctl.data.lerobot.format import (
    CHUNKS_SIZE,
    CODEBASE_VERSION,
    DATA_PATH,
    DEFAULT_FEATURES,
    DEFAULT_TASK,
    EPISODES_PATH,
    FIELD_NAMES,
    FILE_SIZE_MB,
    INDEX_FEATURES,
    PROJECT_FIELDS,
    PROVENANCE_FILE,
    VIDEO_CODEC,
    VIDEO_FILE_SIZE_MB,
    VIDEO_OPTIONS,
    VIDEO_PATH,
    VIDEO_PIX_FMT,
    Progress,
    require_extra,
)
from cotrainctl.errors import DatasetError


# -- writing -------------------------------------------------------------------------------------
@dataclass
class _Stats:
    """Running min/max/sum/sum of squares of one feature (per last-axis value)."""

    minimum: np.ndarray | None = None
    maximum: np.ndarray | None = None
    total: np.ndarray | None = None
    squares: np.ndarray | None = None
    count: int = 0

    def add(self, values: np.ndarray) -> None:
        values = values.astype(np.float64)
        lo, hi = values.min(axis=0), values.max(axis=0)
        self.minimum = lo if self.minimum is None else np.minimum(self.minimum, lo)
        self.maximum = hi if self.maximum is None else np.maximum(self.maximum, hi)
        s, q = values.sum(axis=0), (values ** 2).sum(axis=0)
        self.total = s if self.total is None else self.total + s
        self.squares = q if self.squares is None else self.squares + q
        self.count += len(values)

    def to_json(self, shape: tuple[int, ...] | None = None) -> dict[str, Any]:
        assert self.total is not None and self.squares is not None
        mean = self.total / self.count
        std = np.sqrt(np.maximum(self.squares / self.count - mean ** 2, 0.0))
        parts = {"min": self.minimum, "max": self.maximum, "mean": mean, "std": std}
        out: dict[str, Any] = {}
        for key, value in parts.items():
            array = np.asarray(value)
            out[key] = array.reshape(shape or array.shape).tolist()
        out["count"] = [self.count]
        return out


@dataclass
class _VideoWriter:
    path: Path
    fps: float
    frames: int = 0
    _container: Any = None
    _stream: Any = None

    def add(self, images: np.ndarray) -> None:
        _, _, av = require_extra()
        if self._container is None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._container = av.open(str(self.path), mode="w")
            self._stream = self._container.add_stream(
                VIDEO_CODEC, rate=Fraction(self.fps).limit_denominator(1001),
                options=dict(VIDEO_OPTIONS))
            self._stream.height, self._stream.width = images.shape[1:3]
            self._stream.pix_fmt = VIDEO_PIX_FMT
        for image in images:
            frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(image), format="rgb24")
            frame.pts = self.frames
            for packet in self._stream.encode(frame):
                self._container.mux(packet)
            self.frames += 1

    def close(self) -> None:
        if self._container is not None:
            for packet in self._stream.encode():
                self._container.mux(packet)
            self._container.close()
            self._container = None


def export_lerobot(dataset: EpisodeDataset, out: Path | str, *, fps: float,
                   task: str = DEFAULT_TASK, progress: Progress | None = None) -> dict[str, Any]:
    """Write ``dataset`` as a LeRobot v3 folder at ``out`` (which must not exist yet).

    Everything is written under ``<out>.partial`` and renamed into place at the end, so a
    failed export leaves nothing at ``out``. Returns the summary (episodes, frames, files).
    """
    pa, pq, _ = require_extra()
    out = Path(out)
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise DatasetError(f"{out}: already exists and is not empty; give a new folder")
    staging = out.with_name(out.name + ".partial")
    shutil.rmtree(staging, ignore_errors=True)
    try:
        summary = _write_dataset(pa, pq, dataset, staging, fps, task, progress)
        if out.exists():
            out.rmdir()
        staging.rename(out)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    return summary


def _features(dataset: EpisodeDataset, fps: float) -> dict[str, dict[str, Any]]:
    keys = set(dataset.keys)
    features: dict[str, dict[str, Any]] = {}
    for name in PROJECT_FIELDS:
        if name not in keys:
            continue
        if name in IMAGE_KEYS:
            height, width, channels = dataset.image_shape()
            features[DEFAULT_FEATURES[name]] = {
                "dtype": "video", "shape": [height, width, channels],
                "names": ["height", "width", "channels"],
                "info": {"video.height": height, "video.width": width,
                         "video.codec": "h264", "video.pix_fmt": VIDEO_PIX_FMT,
                         "video.is_depth_map": False, "video.fps": _json_fps(fps),
                         "video.channels": channels, "has_audio": False}}
        else:
            features[DEFAULT_FEATURES[name]] = {"dtype": "float32",
                                                "shape": [LOWDIM_KEYS[name]],
                                                "names": FIELD_NAMES[name]}
    for name, dtype in INDEX_FEATURES.items():
        features[name] = {"dtype": dtype, "shape": [1], "names": None}
    return features


def _write_dataset(pa: Any, pq: Any, dataset: EpisodeDataset, root: Path, fps: float,
                   task: str, progress: Progress | None) -> dict[str, Any]:
    features = _features(dataset, fps)
    lowdim = [n for n in PROJECT_FIELDS if n in dataset.keys and n not in IMAGE_KEYS]
    cameras = [n for n in IMAGE_KEYS if n in dataset.keys]
    stats = {name: _Stats() for name in features}
    episode_rows: list[dict[str, Any]] = []
    rows: dict[str, list[np.ndarray]] = {}
    videos: dict[str, _VideoWriter] = {}
    file_index, file_bytes, global_index = 0, 0, 0

    def flush_file() -> None:
        nonlocal rows, file_bytes
        if not rows:
            return
        path = root / DATA_PATH.format(chunk_index=file_index // CHUNKS_SIZE,
                                       file_index=file_index % CHUNKS_SIZE)
        path.parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(_frame_table(pa, rows), path)
        for writer in videos.values():
            writer.close()
        videos.clear()
        rows, file_bytes = {}, 0

    for number, episode in enumerate(dataset.episodes(), start=1):
        length = len(episode["action"])
        frame_index = np.arange(length, dtype=np.int64)
        columns: dict[str, np.ndarray] = {
            DEFAULT_FEATURES[n]: episode[n].astype(np.float32) for n in lowdim}
        columns["timestamp"] = (frame_index / fps).astype(np.float32)
        columns["frame_index"] = frame_index
        columns["episode_index"] = np.full(length, number - 1, dtype=np.int64)
        columns["index"] = np.arange(global_index, global_index + length, dtype=np.int64)
        columns["task_index"] = np.zeros(length, dtype=np.int64)
        chunk, file = file_index // CHUNKS_SIZE, file_index % CHUNKS_SIZE
        row: dict[str, Any] = {
            "episode_index": number - 1, "tasks": [task], "length": length,
            "data/chunk_index": chunk, "data/file_index": file,
            "dataset_from_index": global_index, "dataset_to_index": global_index + length}
        for name in cameras:
            key = DEFAULT_FEATURES[name]
            if key not in videos:
                videos[key] = _VideoWriter(root / VIDEO_PATH.format(
                    video_key=key, chunk_index=chunk, file_index=file), fps)
            start = videos[key].frames
            videos[key].add(episode[name])
            row.update({f"videos/{key}/chunk_index": chunk, f"videos/{key}/file_index": file,
                        f"videos/{key}/from_timestamp": start / fps,
                        f"videos/{key}/to_timestamp": (start + length) / fps})
            stats[key].add(episode[name].reshape(-1, 3) / 255.0)
            file_bytes += episode[name].nbytes
        for key, values in columns.items():
            rows.setdefault(key, []).append(values)
            stats[key].add(values.reshape(length, -1))
            file_bytes += values.nbytes
            if key in (DEFAULT_FEATURES[n] for n in lowdim):
                episode_stats = _Stats()
                episode_stats.add(values)
                for stat, value in episode_stats.to_json().items():
                    row[f"stats/{key}/{stat}"] = value
        row.update({"meta/episodes/chunk_index": 0, "meta/episodes/file_index": 0})
        episode_rows.append(row)
        global_index += length
        if file_bytes > FILE_SIZE_MB * 1024 * 1024:
            flush_file()
            file_index += 1
        if progress is not None:
            progress(number, dataset.n_episodes)
    flush_file()
    meta = root / "meta"
    episodes_file = root / EPISODES_PATH.format(chunk_index=0, file_index=0)
    episodes_file.parent.mkdir(parents=True, exist_ok=True)
    pq.write_table(pa.Table.from_pylist(episode_rows), episodes_file)
    pq.write_table(_tasks_table(pa, [task]), meta / "tasks.parquet")
    (meta / "stats.json").write_text(json.dumps({
        name: s.to_json((3, 1, 1) if features[name]["dtype"] == "video" else None)
        for name, s in stats.items() if s.count}, indent=2))
    info = {
        "codebase_version": CODEBASE_VERSION, "robot_type": "planar_pusher",
        "total_episodes": len(episode_rows), "total_frames": global_index, "total_tasks": 1,
        "chunks_size": CHUNKS_SIZE, "data_files_size_in_mb": FILE_SIZE_MB,
        "video_files_size_in_mb": VIDEO_FILE_SIZE_MB, "fps": _json_fps(fps),
        "splits": {"train": f"0:{len(episode_rows)}"},
        "data_path": DATA_PATH, "video_path": VIDEO_PATH if cameras else None,
        "features": features}
    (meta / "info.json").write_text(json.dumps(info, indent=4))
    (root / PROVENANCE_FILE).write_text(json.dumps(dataset.attrs, indent=2, default=str))
    return {"episodes": len(episode_rows), "frames": global_index, "fps": fps,
            "files": file_index + 1, "cameras": [DEFAULT_FEATURES[n] for n in cameras]}


def _json_fps(fps: float) -> int | float:
    """LeRobot writes a whole frame rate as an integer (``"fps": 10``)."""
    return int(fps) if float(fps).is_integer() else float(fps)


def _frame_table(pa: Any, rows: dict[str, list[np.ndarray]]) -> Any:
    arrays, names = [], []
    for key, parts in rows.items():
        values = np.concatenate(parts)
        if values.ndim == 2:
            flat = pa.array(values.reshape(-1), type=pa.float32())
            arrays.append(pa.FixedSizeListArray.from_arrays(flat, values.shape[1]))
        else:
            arrays.append(pa.array(values))
        names.append(key)
    return pa.Table.from_arrays(arrays, names=names)


def _tasks_table(pa: Any, tasks: list[str]) -> Any:
    """``meta/tasks.parquet``: the task strings as the (pandas) index, ``task_index`` beside."""
    table = pa.table({"task_index": pa.array(range(len(tasks)), type=pa.int64()),
                      "task": pa.array(tasks, type=pa.string())})
    pandas_meta = {
        "index_columns": ["task"],
        "column_indexes": [{"name": None, "field_name": None, "pandas_type": "unicode",
                            "numpy_type": "object", "metadata": {"encoding": "UTF-8"}}],
        "columns": [{"name": "task_index", "field_name": "task_index", "pandas_type": "int64",
                     "numpy_type": "int64", "metadata": None},
                    {"name": "task", "field_name": "task", "pandas_type": "unicode",
                     "numpy_type": "object", "metadata": None}],
        "creator": {"library": "pyarrow", "version": pa.__version__},
        "pandas_version": "2.2.0"}
    return table.replace_schema_metadata({"pandas": json.dumps(pandas_meta)})
