"""Reading a LeRobot v3 dataset: episodes as arrays (:class:`LeRobotReader`), images resized
and centre-cropped on request (:func:`resize_crop`), and :func:`convert_to_zarr` into an
episode store.
"""

from __future__ import annotations

import json
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from cotrainctl.data.episodes import IMAGE_KEYS, EpisodeWriter
from cotrainctl.data.lerobot.format import (
    INFO_FILE,
    PROVENANCE_FILE,
    LeRobotInfo,
    Progress,
    read_info,
    require_extra,
)
from cotrainctl.data.lerobot.mapping import (
    FieldSource,
    mapping_text,
    resolve_mapping,
)
from cotrainctl.errors import DatasetError


def resize_crop(frames: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """Resize (N, h, w, 3) images to cover (H, W), keeping their aspect, then centre-crop."""
    from PIL import Image

    height, width = size
    n, h, w = frames.shape[:3]
    if (h, w) == (height, width):
        return frames
    scale = max(height / h, width / w)
    new_w, new_h = max(width, round(w * scale)), max(height, round(h * scale))
    top, left = (new_h - height) // 2, (new_w - width) // 2
    out = np.empty((n, height, width, 3), dtype=np.uint8)
    for i in range(n):
        image = Image.fromarray(frames[i]).resize((new_w, new_h), Image.Resampling.BILINEAR)
        out[i] = np.asarray(image)[top:top + height, left:left + width]
    return out


# -- reading -------------------------------------------------------------------------------------
class _VideoFile:
    """Frames of one MP4 file, decoded in order (episodes are read front to back)."""

    def __init__(self, path: Path, fps: float) -> None:
        self.path, self.fps = path, fps
        self._open()

    def _open(self) -> None:
        _, _, av = require_extra()
        try:
            self._container = av.open(str(self.path))
            self._frames = self._container.decode(self._container.streams.video[0])
        except (OSError, av.error.FFmpegError, IndexError) as exc:
            raise DatasetError(f"{self.path}: cannot decode the video ({exc})") from None
        self._last = -np.inf

    def take(self, start_s: float, count: int) -> np.ndarray:
        """``count`` frames from the one shown at ``start_s`` on, as (count, H, W, 3) uint8."""
        tolerance = 0.5 / self.fps
        if start_s < self._last + tolerance:
            self.close()
            self._open()
        _, _, av = require_extra()
        out: list[np.ndarray] = []
        while len(out) < count:
            try:
                frame = next(self._frames, None)
            except av.error.FFmpegError as exc:
                raise DatasetError(f"{self.path}: cannot decode the video ({exc})") from None
            if frame is None:
                raise DatasetError(f"{self.path}: ends after {len(out)} of the {count} frames "
                                   f"from {start_s:.3f} s the episode index promises")
            time_s = float(frame.time if frame.time is not None else 0.0)
            if time_s < start_s - tolerance:
                continue
            out.append(frame.to_ndarray(format="rgb24"))
            self._last = time_s
        return np.stack(out)

    def close(self) -> None:
        self._container.close()


@dataclass
class _Episode:
    index: int
    length: int
    row: dict[str, Any]


@dataclass
class LeRobotReader:
    """Episodes of a LeRobot v3 dataset, mapped onto the project's fields.

    Args:
        info: the dataset's :func:`read_info`.
        mapping: :func:`resolve_mapping` of it.
        image_size: (H, W) to resize and centre-crop camera images to (None: as stored).
    """

    info: LeRobotInfo
    mapping: dict[str, FieldSource]
    image_size: tuple[int, int] | None = None
    _videos: dict[Path, _VideoFile] = field(default_factory=dict, repr=False)

    def __post_init__(self) -> None:
        self._episodes = self._read_episodes()
        self._frames = self._read_frames()

    @property
    def n_episodes(self) -> int:
        return len(self._episodes)

    def _read_episodes(self) -> list[_Episode]:
        _, pq, _ = require_extra()
        files = sorted((self.info.path / "meta" / "episodes").glob("chunk-*/file-*.parquet"))
        if not files:
            raise DatasetError(f"{self.info.path}: no meta/episodes/chunk-*/file-*.parquet "
                               "(the episode index of a v3 dataset)")
        episodes = []
        for file in files:
            table = _read_parquet(pq, file)
            for row in table.to_pylist():
                if "episode_index" not in row or "length" not in row:
                    raise DatasetError(f"{file}: episode rows need episode_index and length")
                episodes.append(_Episode(int(row["episode_index"]), int(row["length"]), row))
        episodes.sort(key=lambda e: e.index)
        if not episodes:
            raise DatasetError(f"{self.info.path}: the episode index lists no episodes")
        return episodes

    def _read_frames(self) -> dict[str, np.ndarray]:
        """Every low-dim column the mapping needs (and the indices), in episode/frame order."""
        _, pq, _ = require_extra()
        files = sorted((self.info.path / "data").glob("chunk-*/file-*.parquet"))
        if not files:
            raise DatasetError(f"{self.info.path}: no data/chunk-*/file-*.parquet frame files")
        features = sorted({s.feature for n, s in self.mapping.items()
                           if n not in IMAGE_KEYS or self.info.features[s.feature]["dtype"]
                           == "image"})
        columns = ["episode_index", "frame_index", *features]
        parts: dict[str, list[Any]] = {c: [] for c in columns}
        for file in files:
            table = _read_parquet(pq, file)
            missing = [c for c in columns if c not in table.column_names]
            if missing:
                raise DatasetError(f"{file}: no column {', '.join(missing)} (columns: "
                                   f"{', '.join(table.column_names)})")
            for column in columns:
                parts[column].append(_column(table, column))
        arrays = {c: _concat(v) for c, v in parts.items()}
        order = np.lexsort((arrays["frame_index"], arrays["episode_index"]))
        return {c: v[order] for c, v in arrays.items()}

    def episodes(self) -> Iterator[dict[str, np.ndarray]]:
        """Each episode as ``field → array`` (images uint8 (T, H, W, 3))."""
        episode_column = self._frames["episode_index"]
        starts = np.searchsorted(episode_column, [e.index for e in self._episodes], "left")
        stops = np.searchsorted(episode_column, [e.index for e in self._episodes], "right")
        try:
            for episode, start, stop in zip(self._episodes, starts, stops, strict=True):
                if stop - start != episode.length:
                    raise DatasetError(f"{self.info.path}: episode {episode.index} has "
                                       f"{stop - start} frame rows, its index says "
                                       f"{episode.length}")
                yield self._episode(episode, int(start), int(stop))
        finally:
            self.close()

    def _episode(self, episode: _Episode, start: int, stop: int) -> dict[str, np.ndarray]:
        out: dict[str, np.ndarray] = {}
        for name, source in self.mapping.items():
            if name in IMAGE_KEYS:
                frames = self._camera(episode, source.feature, start, stop)
                out[name] = resize_crop(frames, self.image_size) if self.image_size else frames
            else:
                values = self._frames[source.feature][start:stop]
                out[name] = source.take(values.reshape(len(values), -1)).astype(np.float32)
        return out

    def _camera(self, episode: _Episode, feature: str, start: int, stop: int) -> np.ndarray:
        if self.info.features[feature]["dtype"] == "image":
            return np.stack([_decode_image(v, self.info.path, feature)
                             for v in self._frames[feature][start:stop]])
        if self.info.video_path is None:
            raise DatasetError(f"{self.info.path / INFO_FILE}: feature '{feature}' is a video "
                               "but there is no video_path template")
        prefix = f"videos/{feature}/"
        try:
            chunk = int(episode.row[prefix + "chunk_index"])
            file_index = int(episode.row[prefix + "file_index"])
            from_s = float(episode.row[prefix + "from_timestamp"])
        except (KeyError, TypeError):
            raise DatasetError(f"{self.info.path}: episode {episode.index} has no "
                               f"{prefix}chunk_index/file_index/from_timestamp in "
                               "meta/episodes") from None
        path = self.info.path / self.info.video_path.format(video_key=feature,
                                                            chunk_index=chunk,
                                                            file_index=file_index)
        if not path.is_file():
            raise DatasetError(f"{path}: missing (camera '{feature}' of episode "
                               f"{episode.index})")
        if path not in self._videos:
            self._videos[path] = _VideoFile(path, self.info.fps)
        return self._videos[path].take(from_s, stop - start)

    def check_streams(self) -> None:
        """Decode the first frames of every mapped camera (a quick check before converting)."""
        first = self._episodes[0]
        start = int(np.searchsorted(self._frames["episode_index"], first.index, "left"))
        for name, source in self.mapping.items():
            if name in IMAGE_KEYS:
                self._camera(first, source.feature, start, start + 1)
        self.close()

    def close(self) -> None:
        for video in self._videos.values():
            video.close()
        self._videos.clear()


def _read_parquet(pq: Any, file: Path) -> Any:
    try:
        return pq.read_table(file)
    except Exception as exc:  # pyarrow raises ArrowInvalid, OSError, …
        raise DatasetError(f"{file}: not a readable parquet file ({exc})") from None


def _column(table: Any, name: str) -> np.ndarray:
    """A parquet column as a numpy array: scalars (N,), vectors (N, D), images as objects."""
    values = table.column(name).combine_chunks()
    import pyarrow as pa

    if pa.types.is_fixed_size_list(values.type) or pa.types.is_list(values.type) or \
            pa.types.is_large_list(values.type):
        return np.asarray(values.to_pylist(), dtype=np.float64)
    if pa.types.is_struct(values.type):
        return np.asarray(values.to_pylist(), dtype=object)
    return values.to_numpy(zero_copy_only=False)


def _concat(parts: list[np.ndarray]) -> np.ndarray:
    return np.concatenate(parts) if len(parts) > 1 else parts[0]


def _decode_image(value: Any, root: Path, feature: str) -> np.ndarray:
    import io

    from PIL import Image

    data = value.get("bytes") if isinstance(value, dict) else None
    if not data:
        raise DatasetError(f"{root}: image feature '{feature}' holds no embedded bytes")
    return np.asarray(Image.open(io.BytesIO(data)).convert("RGB"))


def read_provenance(path: Path | str) -> dict[str, Any]:
    """The provenance an export left in ``meta/cotrainctl.json`` ({} when there is none)."""
    try:
        data = json.loads((Path(path) / PROVENANCE_FILE).read_text())
    except (OSError, ValueError):
        return {}
    return data if isinstance(data, dict) else {}


def convert_to_zarr(path: Path | str, out: Path | str, mapping: Mapping[str, str] | None = None,
                    *, image_size: tuple[int, int] | None = None,
                    progress: Progress | None = None) -> dict[str, Any]:
    """Write a LeRobot v3 dataset as a zarr episode store; returns its summary.

    ``mapping`` (field → feature text) is resolved against the dataset first, so a bad one
    fails before anything is written.
    """
    require_extra()
    info = read_info(path)
    resolved = resolve_mapping(info, dict(mapping or {}))
    reader = LeRobotReader(info, resolved, image_size)
    attrs = {**read_provenance(path), "source": "lerobot", "lerobot_path": str(info.path),
             "fps": info.fps, "mapping": mapping_text(resolved)}
    if image_size is not None:
        attrs["image_size"] = image_size[0] if image_size[0] == image_size[1] else \
            list(image_size)
    writer = EpisodeWriter(out, attrs)
    frames = 0
    shape: tuple[int, ...] | None = None
    for number, episode in enumerate(reader.episodes(), start=1):
        writer.add(episode)
        frames += len(episode["action"])
        if IMAGE_KEYS[0] in episode:
            shape = tuple(episode[IMAGE_KEYS[0]].shape[1:])
        if progress is not None:
            progress(number, reader.n_episodes)
    return {"episodes": writer.n_episodes, "frames": frames, "image_shape": shape,
            "fps": info.fps, "mapping": mapping_text(resolved)}
