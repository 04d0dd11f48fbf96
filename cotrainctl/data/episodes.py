"""Zarr v3 episode store, in the layout of the paper's code.

One dataset is a zarr group::

    data/state            (N, 3) float32   pusher x, y, θ
    data/slider_state     (N, 3) float32   slider x, y, θ
    data/action           (N, 2) float32   next pusher x, y
    data/target           (N, 3) float32   goal slider pose
    data/overhead_camera  (N, H, W, 3) uint8
    data/wrist_camera     (N, H, W, 3) uint8
    meta/episode_ends     (E,) int64       exclusive end index of each episode

The cameras come as a pair or not at all: datasets generated for state-observation policies
hold the low-dimensional fields only.

Arrays are flat and time-major; episode ``i`` spans ``[episode_ends[i-1], episode_ends[i])``.
Provenance (env, expert, shifts, seed, code version) sits in the group's attributes.
Several stores (the shards of one generator) read as one :class:`EpisodeDataset`.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from cotrainctl.errors import DatasetError

LOWDIM_KEYS: dict[str, int] = {"state": 3, "slider_state": 3, "action": 2, "target": 3}
IMAGE_KEYS: tuple[str, ...] = ("overhead_camera", "wrist_camera")
REQUIRED_KEYS: tuple[str, ...] = ("state", "action")
FRAME_CHUNK = 100
#: numpy dtype kinds a data/ array may have: bool, signed and unsigned integers, floats
NUMERIC_KINDS = "biuf"


def _compressors() -> Any:
    from zarr.codecs import BloscCodec, BloscShuffle

    return [BloscCodec(cname="zstd", clevel=3, shuffle=BloscShuffle.bitshuffle)]


class EpisodeWriter:
    """Appends whole episodes to a zarr store. Each ``add`` is durable on return.

    Args:
        path: the store's folder.
        attrs: provenance attributes, merged into the group's attributes.
        mode: ``"w"`` creates a new store (replacing any); ``"a"`` appends to an existing one
            (or creates it), which is how an interrupted generation resumes: episodes whose
            ``meta/episode_ends`` entry was written survive, and frames of a half-written
            episode after the last end are dropped.
    """

    def __init__(self, path: Path | str, attrs: Mapping[str, Any] | None = None,
                 mode: str = "w") -> None:
        import zarr

        if mode not in ("w", "a"):
            raise ValueError(f"mode must be 'w' (new store) or 'a' (append), got {mode!r}")
        self.path = Path(path)
        self._ends: list[int] = []
        self._arrays: dict[str, Any] = {}
        if mode == "a" and (self.path / "zarr.json").exists():
            self._root = zarr.open_group(str(self.path), mode="a")
            self._root.attrs.update(dict(attrs or {}))
            self._data = self._root.require_group("data")
            self._meta = self._root.require_group("meta")
            self._recover()
        else:
            self._root = zarr.open_group(str(self.path), mode="w")
            self._root.attrs.update(dict(attrs or {}))
            self._data = self._root.require_group("data")
            self._meta = self._root.require_group("meta")

    def _recover(self) -> None:
        """Load the ends written so far and cut arrays back to the last complete episode."""
        if "episode_ends" in self._meta:
            self._ends = [int(v) for v in np.asarray(self._meta["episode_ends"][:])]
        frames = self._ends[-1] if self._ends else 0
        for key in self._data.array_keys():
            arr = self._data[key]
            if arr.shape[0] != frames:
                arr.resize((frames, *arr.shape[1:]))
            self._arrays[key] = arr

    def _array_for(self, key: str, sample: np.ndarray) -> Any:
        if key not in self._arrays:
            shape = (0, *sample.shape[1:])
            chunks = (FRAME_CHUNK, *sample.shape[1:])
            self._arrays[key] = self._data.create_array(
                key, shape=shape, chunks=chunks, dtype=sample.dtype, compressors=_compressors()
            )
        return self._arrays[key]

    def add(self, episode: Mapping[str, np.ndarray]) -> int:
        """Append one episode (a dict of equal-length arrays); returns its index."""
        lengths = {k: len(v) for k, v in episode.items()}
        if len(set(lengths.values())) != 1:
            raise DatasetError(f"episode arrays differ in length: {lengths}")
        n = next(iter(lengths.values()))
        if n == 0:
            raise DatasetError("cannot add an empty episode")
        for key, value in episode.items():
            value = np.asarray(value)
            if key in IMAGE_KEYS:
                value = value.astype(np.uint8, copy=False)
            elif value.dtype.kind == "f":
                value = value.astype(np.float32, copy=False)
            self._array_for(key, value).append(value, axis=0)
        self._ends.append((self._ends[-1] if self._ends else 0) + n)
        self._write_ends()
        return len(self._ends) - 1

    def _write_ends(self) -> None:
        ends = np.asarray(self._ends, dtype=np.int64)
        if "episode_ends" in self._meta:
            arr = self._meta["episode_ends"]
            arr.resize(ends.shape)
            arr[:] = ends
        else:
            self._meta.create_array("episode_ends", data=ends, chunks=(4096,))

    @property
    def n_episodes(self) -> int:
        return len(self._ends)


@dataclass
class _Source:
    path: Path
    n_episodes: int  # episodes used from this store (a prefix)


class EpisodeDataset:
    """Read-only view over the first episodes of one or more zarr stores.

    ``load()`` reads everything into memory (≈1 ms per minibatch afterwards instead of ≈0.5 s
    from disk); until then, arrays are read lazily per episode.
    """

    def __init__(self, sources: Sequence[_Source], attrs: Mapping[str, Any]) -> None:
        self._sources = list(sources)
        self.attrs = dict(attrs)
        self._memory: dict[str, np.ndarray] | None = None
        lengths: list[int] = []
        for src in self._sources:
            ends = _read_ends(src.path)[: src.n_episodes]
            lengths.extend(np.diff(np.concatenate([[0], ends])).tolist())
        self.episode_lengths = np.asarray(lengths, dtype=np.int64)
        self.episode_ends = np.cumsum(self.episode_lengths)

    # -- construction --------------------------------------------------------------------------
    @classmethod
    def open(cls, paths: Path | str | Iterable[Path | str], n_episodes: int | None = None,
             *, validate: bool = True) -> EpisodeDataset:
        """Open stores as one dataset, keeping the first ``n_episodes`` (all if None)."""
        if isinstance(paths, (str, Path)):
            paths = [paths]
        sources: list[_Source] = []
        remaining = n_episodes
        attrs: dict[str, Any] = {}
        for raw in paths:
            path = Path(raw)
            if validate:
                validate_store(path)
            have = len(_read_ends(path))
            take = have if remaining is None else min(have, remaining)
            if take > 0:
                sources.append(_Source(path, take))
            if not attrs:
                attrs = _read_attrs(path)
            if remaining is not None:
                remaining -= take
                if remaining <= 0:
                    break
        if remaining is not None and remaining > 0:
            raise DatasetError(f"asked for {n_episodes} episodes, the stores hold only "
                               f"{n_episodes - remaining}")
        return cls(sources, attrs)

    # -- access --------------------------------------------------------------------------------
    @property
    def n_episodes(self) -> int:
        return len(self.episode_lengths)

    @property
    def n_frames(self) -> int:
        return int(self.episode_ends[-1]) if len(self.episode_ends) else 0

    @property
    def keys(self) -> list[str]:
        import zarr

        if not self._sources:
            return []
        return sorted(zarr.open_group(str(self._sources[0].path), mode="r")["data"].array_keys())

    def image_shape(self) -> tuple[int, int, int]:
        """The (H, W, 3) shape of the camera images.

        Raises:
            DatasetError: when the dataset holds no images (a state-only dataset).
        """
        import zarr

        data = zarr.open_group(str(self._sources[0].path), mode="r")["data"]
        if IMAGE_KEYS[0] not in data:
            raise DatasetError(f"{self._sources[0].path}: no camera images (a state-only "
                               "dataset); pixel policies need datasets generated with images")
        return tuple(data[IMAGE_KEYS[0]].shape[1:])  # type: ignore[return-value]

    def load(self, keys: Sequence[str] | None = None) -> EpisodeDataset:
        """Read the arrays into memory (all keys, or the ones given). Returns self."""
        import zarr

        keys = list(keys or self.keys)
        parts: dict[str, list[np.ndarray]] = {k: [] for k in keys}
        for src in self._sources:
            group = zarr.open_group(str(src.path), mode="r")["data"]
            end = int(_read_ends(src.path)[src.n_episodes - 1])
            for key in keys:
                parts[key].append(np.asarray(group[key][:end]))
        self._memory = {k: np.concatenate(v) if v else np.zeros((0,)) for k, v in parts.items()}
        return self

    def arrays(self) -> dict[str, np.ndarray]:
        """All frames of every key, in memory (loads if needed)."""
        if self._memory is None:
            self.load()
        assert self._memory is not None
        return self._memory

    def episode(self, index: int) -> dict[str, np.ndarray]:
        """One episode as a dict of arrays."""
        if not 0 <= index < self.n_episodes:
            raise IndexError(f"episode {index} out of range (0..{self.n_episodes - 1})")
        start = int(self.episode_ends[index - 1]) if index else 0
        stop = int(self.episode_ends[index])
        if self._memory is not None:
            return {k: v[start:stop] for k, v in self._memory.items()}
        import zarr

        offset = 0
        for src in self._sources:
            ends = _read_ends(src.path)[: src.n_episodes]
            if index < offset + len(ends):
                local = index - offset
                s = int(ends[local - 1]) if local else 0
                e = int(ends[local])
                group = zarr.open_group(str(src.path), mode="r")["data"]
                return {k: np.asarray(group[k][s:e]) for k in group.array_keys()}
            offset += len(ends)
        raise IndexError(index)

    def episodes(self) -> Iterator[dict[str, np.ndarray]]:
        for i in range(self.n_episodes):
            yield self.episode(i)


def split_episodes(n_episodes: int, fractions: Sequence[float], seed: int = 0) -> list[np.ndarray]:
    """Split episode indices into disjoint groups (e.g. train/val/test) by the given fractions.

    The split is a seeded permutation, so the same (n, fractions, seed) gives the same groups.
    Every non-zero fraction gets at least one episode when ``n_episodes`` allows it.
    """
    if abs(sum(fractions) - 1.0) > 1e-6:
        raise ValueError(f"fractions must sum to 1, got {list(fractions)}")
    order = np.random.default_rng(seed).permutation(n_episodes)
    counts = [int(round(f * n_episodes)) for f in fractions]
    for i, f in enumerate(fractions):
        if f > 0 and counts[i] == 0 and n_episodes >= len(fractions):
            counts[i] = 1
    counts[0] = n_episodes - sum(counts[1:])
    bounds = np.cumsum([0, *counts])
    return [np.sort(order[bounds[i]:bounds[i + 1]]) for i in range(len(fractions))]


# -- validation (used by import and by open) ---------------------------------------------------
def _read_ends(path: Path) -> np.ndarray:
    import zarr

    return np.asarray(zarr.open_group(str(path), mode="r")["meta"]["episode_ends"][:])


def _read_attrs(path: Path) -> dict[str, Any]:
    import zarr

    return json.loads(json.dumps(dict(zarr.open_group(str(path), mode="r").attrs)))


def validate_store(path: Path | str) -> dict[str, Any]:
    """Check a store's layout; raise :class:`DatasetError` naming the first problem found.

    Returns a summary: episodes, frames, image shape, keys.
    """
    import zarr

    path = Path(path)
    if not path.exists():
        raise DatasetError(f"{path}: no such dataset")
    try:
        root = zarr.open_group(str(path), mode="r")
    except Exception as exc:  # zarr raises several types for "not a group"
        raise DatasetError(f"{path}: not a zarr group ({exc.__class__.__name__}: {exc})") from None
    for group in ("data", "meta"):
        if group not in root:
            raise DatasetError(f"{path}: missing group '{group}/' (expected data/ and meta/)")
    data, meta = root["data"], root["meta"]
    if "episode_ends" not in meta:
        raise DatasetError(f"{path}: missing meta/episode_ends")
    ends = np.asarray(meta["episode_ends"][:])
    if ends.ndim != 1 or ends.dtype.kind not in "iu":
        raise DatasetError(f"{path}: meta/episode_ends must be a 1-D integer array, "
                           f"got shape {ends.shape} dtype {ends.dtype}")
    if len(ends) == 0:
        raise DatasetError(f"{path}: meta/episode_ends is empty (no episodes)")
    if np.any(np.diff(np.concatenate([[0], ends])) <= 0):
        raise DatasetError(f"{path}: meta/episode_ends must be strictly increasing and > 0")
    n = int(ends[-1])
    for key in REQUIRED_KEYS:
        if key not in data:
            raise DatasetError(f"{path}: missing data/{key} (required: {', '.join(REQUIRED_KEYS)})")
    for key in data.array_keys():
        try:
            arr = data[key]
            dtype = np.dtype(arr.dtype)
        except Exception as exc:  # zarr raises several types for data types it cannot read
            raise DatasetError(f"{path}: data/{key} cannot be opened ({exc.__class__.__name__}: "
                               f"{exc}); allowed: float, integer or bool arrays (uint8 for the "
                               "camera images)") from None
        if dtype.kind not in NUMERIC_KINDS:
            raise DatasetError(f"{path}: data/{key} has dtype {dtype}, which cotrainctl cannot "
                               "read; allowed: float, integer or bool arrays (uint8 for the "
                               "camera images)")
        if arr.shape[0] != n:
            raise DatasetError(f"{path}: data/{key} has {arr.shape[0]} frames, "
                               f"meta/episode_ends says {n}")
        if key in LOWDIM_KEYS and tuple(arr.shape[1:]) != (LOWDIM_KEYS[key],):
            raise DatasetError(f"{path}: data/{key} must have shape (N, {LOWDIM_KEYS[key]}), "
                               f"got {tuple(arr.shape)}")
        if key in IMAGE_KEYS:
            if arr.ndim != 4 or arr.shape[-1] != 3:
                raise DatasetError(f"{path}: data/{key} must be (N, H, W, 3) images, "
                                   f"got shape {tuple(arr.shape)}")
            if arr.dtype != np.uint8:
                raise DatasetError(f"{path}: data/{key} must be uint8, got {arr.dtype}")
    cameras = [k for k in IMAGE_KEYS if k in data]
    if cameras and len(cameras) != len(IMAGE_KEYS):
        raise DatasetError(f"{path}: has data/{cameras[0]} but not data/"
                           f"{(set(IMAGE_KEYS) - set(cameras)).pop()} (the cameras come as a "
                           "pair, or none for a state-only dataset)")
    shapes = {tuple(data[k].shape[1:]) for k in cameras}
    if len(shapes) > 1:
        raise DatasetError(f"{path}: camera images differ in shape: {sorted(shapes)}")
    return {"episodes": len(ends), "frames": n, "image_shape": shapes.pop() if shapes else None,
            "keys": sorted(data.array_keys())}
