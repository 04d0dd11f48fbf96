"""Min/max normalization of low-dimensional fields to [-1, 1], fitted over several datasets or
fixed by known bounds.

The paper's code fits one normalizer over all training data (target and sim together), so both
domains share one action and state scale (:meth:`Normalizer.fit`). :meth:`Normalizer.from_bounds`
fixes the minimum and maximum instead (a scenario's workspace), so that the scale does not
depend on the datasets at all. A field whose range is (almost) zero maps to 0; values outside
the range extrapolate linearly.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

#: a range below this is treated as constant (avoids dividing by ~0)
RANGE_EPS = 1e-4


@dataclass(frozen=True)
class FieldStats:
    """Per-dimension minimum and maximum of one field."""

    min: np.ndarray
    max: np.ndarray

    def scale_offset(self) -> tuple[np.ndarray, np.ndarray]:
        """``(scale, offset)`` with ``normalized = x * scale + offset``."""
        span = self.max - self.min
        constant = span < RANGE_EPS
        scale = np.where(constant, 1.0, 2.0 / np.where(constant, 1.0, span))
        offset = np.where(constant, -self.min, -1.0 - self.min * scale)
        return scale.astype(np.float32), offset.astype(np.float32)


class Normalizer:
    """Maps named fields (``state``, ``target``, ``action``) to [-1, 1] by min/max."""

    def __init__(self, stats: Mapping[str, FieldStats]) -> None:
        self.stats = dict(stats)

    @classmethod
    def fit(cls, sources: Iterable[Mapping[str, np.ndarray]], keys: Iterable[str]) -> Normalizer:
        """Fit over every source (one dict of flat ``(N, D)`` arrays per dataset).

        Raises:
            ValueError: when a key is missing from a source or no source has frames.
        """
        keys = list(keys)
        lows: dict[str, list[np.ndarray]] = {k: [] for k in keys}
        highs: dict[str, list[np.ndarray]] = {k: [] for k in keys}
        for index, source in enumerate(sources):
            for key in keys:
                if key not in source:
                    raise ValueError(f"normalizer: source {index} has no field '{key}' "
                                     f"(fields: {', '.join(sorted(source))})")
                values = np.asarray(source[key], dtype=np.float64)
                if len(values):
                    lows[key].append(values.min(axis=0))
                    highs[key].append(values.max(axis=0))
        stats = {}
        for key in keys:
            if not lows[key]:
                raise ValueError(f"normalizer: no frames to fit field '{key}'")
            stats[key] = FieldStats(np.min(lows[key], axis=0), np.max(highs[key], axis=0))
        return cls(stats)

    @classmethod
    def from_bounds(cls, bounds: Mapping[str, tuple[Sequence[float], Sequence[float]]],
                    keys: Iterable[str]) -> Normalizer:
        """The normalizer of fixed per-dimension bounds, field → ``(min, max)``, for ``keys``.

        Raises:
            ValueError: a key without bounds, or bounds whose min and max differ in length or
                whose min exceeds the max.
        """
        stats = {}
        for key in keys:
            if key not in bounds:
                raise ValueError(f"normalizer: no bounds for field '{key}' "
                                 f"(bounds: {', '.join(sorted(bounds)) or 'none'})")
            low, high = (np.asarray(v, dtype=np.float64) for v in bounds[key])
            if low.shape != high.shape or np.any(low > high):
                raise ValueError(f"normalizer: bounds of field '{key}' need min <= max of one "
                                 f"length; got min {low.tolist()}, max {high.tolist()}")
            stats[key] = FieldStats(low, high)
        return cls(stats)

    def _field(self, key: str) -> FieldStats:
        if key not in self.stats:
            raise KeyError(f"normalizer has no field '{key}' (fields: {', '.join(self.stats)})")
        return self.stats[key]

    def normalize(self, key: str, values: np.ndarray) -> np.ndarray:
        """World units → [-1, 1] (float32)."""
        scale, offset = self._field(key).scale_offset()
        return (np.asarray(values, dtype=np.float32) * scale + offset).astype(np.float32)

    def unnormalize(self, key: str, values: np.ndarray) -> np.ndarray:
        """[-1, 1] → world units (float32)."""
        scale, offset = self._field(key).scale_offset()
        return ((np.asarray(values, dtype=np.float32) - offset) / scale).astype(np.float32)

    # -- JSON -----------------------------------------------------------------------------------
    def to_dict(self) -> dict[str, dict[str, list[float]]]:
        """JSON-ready dict: field → {"min": [...], "max": [...]}."""
        return {k: {"min": s.min.tolist(), "max": s.max.tolist()} for k, s in self.stats.items()}

    @classmethod
    def from_dict(cls, data: Mapping[str, Mapping[str, list[float]]]) -> Normalizer:
        """Inverse of :meth:`to_dict`."""
        stats = {}
        for key, value in data.items():
            if set(value) != {"min", "max"}:
                raise ValueError(f"normalizer field '{key}' must have exactly 'min' and 'max'; "
                                 f"got {sorted(value)}")
            stats[key] = FieldStats(np.asarray(value["min"], dtype=np.float64),
                                    np.asarray(value["max"], dtype=np.float64))
        return cls(stats)

    def to_json(self, path: Path | str) -> None:
        """Write the stats as JSON."""
        Path(path).write_text(json.dumps(self.to_dict(), indent=1))

    @classmethod
    def from_json(cls, path: Path | str) -> Normalizer:
        """Read stats written by :meth:`to_json`."""
        return cls.from_dict(json.loads(Path(path).read_text()))
