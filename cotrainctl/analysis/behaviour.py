"""Behaviour curves: mean normalized slider error over time across trials or demos."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class BehaviourCurve:
    """Mean and standard error of per-trial curves, step by step.

    Attributes:
        mean: (T,) mean over curves.
        se: (T,) standard error of the mean.
        count: Curves averaged.
    """

    mean: np.ndarray
    se: np.ndarray
    count: int


def mean_behaviour_curve(
    curves: Sequence[np.ndarray], length: int | None = None, normalize: bool = False
) -> BehaviourCurve:
    """Average per-trial curves of different lengths.

    A trial that ended early (success or failure) keeps its last value: the slider stays where
    it was left, so its error does too.

    Args:
        curves: 1-D arrays, one per trial or demo.
        length: Steps of the result; defaults to the longest curve.
        normalize: Divide each curve by its first value first (error relative to the start).

    Returns:
        The mean curve and its standard error.
    """
    arrays = [np.asarray(c, dtype=float).ravel() for c in curves]
    arrays = [a for a in arrays if a.size]
    if not arrays:
        raise ValueError("mean_behaviour_curve needs at least one non-empty curve, got none")
    if normalize:
        if any(a[0] == 0 for a in arrays):
            raise ValueError("normalize=True needs curves whose first value is non-zero")
        arrays = [a / a[0] for a in arrays]
    steps = length or max(a.size for a in arrays)
    padded = np.stack([_hold_last(a, steps) for a in arrays])
    se = padded.std(axis=0, ddof=1) / np.sqrt(len(arrays)) if len(arrays) > 1 else np.zeros(steps)
    return BehaviourCurve(mean=padded.mean(axis=0), se=se, count=len(arrays))


def _hold_last(curve: np.ndarray, steps: int) -> np.ndarray:
    if curve.size >= steps:
        return curve[:steps]
    return np.concatenate([curve, np.full(steps - curve.size, curve[-1])])

