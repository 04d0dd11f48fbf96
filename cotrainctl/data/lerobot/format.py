"""The LeRobot v3 layout: file names, the features the project maps, ``meta/info.json``.

What the reader (:mod:`.reader`) and the writer (:mod:`.writer`) share, and the optional
extra's check (:func:`require_extra`).
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from cotrainctl.errors import DatasetError

CODEBASE_VERSION = "v3.0"
INFO_FILE = "meta/info.json"
#: where cotrainctl keeps a dataset's provenance (env, scenario, …) inside an exported folder
PROVENANCE_FILE = "meta/cotrainctl.json"
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
VIDEO_PATH = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
EPISODES_PATH = "meta/episodes/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
CHUNKS_SIZE = 1000
#: a data file (and its video files) is closed once its frames pass this many bytes
FILE_SIZE_MB = 100
#: what LeRobot's writer allows a video file (recorded in info.json for its own appends)
VIDEO_FILE_SIZE_MB = 200
VIDEO_CODEC = "libx264"
#: full chroma and near-lossless quality: small camera images survive the round trip
VIDEO_PIX_FMT = "yuv444p"
VIDEO_OPTIONS = {"crf": "8", "preset": "veryfast"}
DEFAULT_TASK = "Push the T-shaped slider to the goal pose."
INSTALL_HINT = "pip install 'cotrainctl[lerobot]' (pyarrow and PyAV)"

#: project field → the feature name an export writes (and an import expects by default)
DEFAULT_FEATURES: dict[str, str] = {
    "state": "observation.state",
    "slider_state": "observation.slider_state",
    "target": "observation.target",
    "action": "action",
    "overhead_camera": "observation.images.overhead_camera",
    "wrist_camera": "observation.images.wrist_camera",
}
PROJECT_FIELDS: tuple[str, ...] = tuple(DEFAULT_FEATURES)
REQUIRED_FIELDS: tuple[str, ...] = ("state", "action")
FIELD_NAMES: dict[str, list[str]] = {"state": ["x", "y", "theta"],
                                     "slider_state": ["x", "y", "theta"],
                                     "target": ["x", "y", "theta"], "action": ["x", "y"]}
#: bookkeeping columns every LeRobot frame row carries
INDEX_FEATURES: dict[str, str] = {"timestamp": "float32", "frame_index": "int64",
                                  "episode_index": "int64", "index": "int64",
                                  "task_index": "int64"}


Progress = Callable[[int, int], None]


def require_extra() -> tuple[Any, Any, Any]:
    """(pyarrow, pyarrow.parquet, av), or a :class:`DatasetError` naming the pip command."""
    try:
        import av
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError as exc:
        raise DatasetError(f"LeRobot datasets need the optional extra 'lerobot' ({exc.name} is "
                           f"not installed): {INSTALL_HINT}") from None
    return pa, pq, av


def is_lerobot_dataset(path: Path | str) -> bool:
    """Whether ``path`` is a folder with ``meta/info.json`` (a LeRobot dataset, maybe broken)."""
    return (Path(path) / INFO_FILE).is_file()


# -- meta/info.json ------------------------------------------------------------------------------
@dataclass(frozen=True)
class LeRobotInfo:
    """What ``meta/info.json`` says about a dataset."""

    path: Path
    fps: float
    features: dict[str, dict[str, Any]]
    total_episodes: int
    total_frames: int
    data_path: str
    video_path: str | None
    chunks_size: int

    def shape(self, feature: str) -> tuple[int, ...]:
        return tuple(int(v) for v in self.features[feature].get("shape", ()))

    def is_camera(self, feature: str) -> bool:
        return self.features[feature].get("dtype") in ("video", "image")

    def available(self) -> str:
        """The dataset's features for error messages: ``name (dtype, shape)``, …"""
        return ", ".join(f"{name} ({spec.get('dtype')}, {list(spec.get('shape', []))})"
                         for name, spec in self.features.items()
                         if name not in INDEX_FEATURES)


def read_info(path: Path | str) -> LeRobotInfo:
    """Parse and check ``meta/info.json``; a :class:`DatasetError` names the first problem."""
    root = Path(path)
    file = root / INFO_FILE
    if not root.exists():
        raise DatasetError(f"{root}: no such dataset")
    if not file.is_file():
        raise DatasetError(f"{root}: not a LeRobot dataset (no {INFO_FILE})")
    data = file.read_bytes()
    try:
        info = json.loads(data.decode("utf-8"))
    except UnicodeDecodeError as exc:
        raise DatasetError(f"{file}: not UTF-8 text (byte 0x{data[exc.start]:02x} at offset "
                           f"{exc.start}); expected LeRobot's JSON dataset description") from None
    except json.JSONDecodeError as exc:
        raise DatasetError(f"{file}:{exc.lineno}: invalid JSON ({exc.msg}); expected LeRobot's "
                           "dataset description") from None
    if not isinstance(info, dict):
        raise DatasetError(f"{file}: expected a JSON object, got {type(info).__name__}")
    version = str(info.get("codebase_version", ""))
    if not version.startswith("v3"):
        raise DatasetError(f"{file}: codebase_version is '{version or '(missing)'}'; cotrainctl "
                           f"reads LeRobot v3 datasets ({CODEBASE_VERSION}); convert older ones "
                           "with LeRobot's v2.1 → v3.0 converter")
    for key, kind in (("fps", (int, float)), ("features", dict), ("data_path", str)):
        if not isinstance(info.get(key), kind) or isinstance(info.get(key), bool):
            raise DatasetError(f"{file}: '{key}' is missing or not a {_kind_name(kind)}")
    if info["fps"] <= 0:
        raise DatasetError(f"{file}: fps must be > 0, got {info['fps']}")
    for name, spec in info["features"].items():
        if not isinstance(spec, dict) or "dtype" not in spec or \
                not isinstance(spec.get("shape"), list):
            raise DatasetError(f"{file}: feature '{name}' needs 'dtype' and a 'shape' list")
    return LeRobotInfo(path=root, fps=float(info["fps"]), features=dict(info["features"]),
                       total_episodes=int(info.get("total_episodes", 0)),
                       total_frames=int(info.get("total_frames", 0)),
                       data_path=info["data_path"], video_path=info.get("video_path"),
                       chunks_size=int(info.get("chunks_size", CHUNKS_SIZE)))


def _kind_name(kind: Any) -> str:
    return {dict: "JSON object", str: "string"}.get(kind, "number")
