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


def demo_behaviour_curve(
    slider_states: np.ndarray, goals: np.ndarray, frame_hz: float, sample_hz: float = 1.0
) -> np.ndarray:
    """The behaviour curve of one demonstration, as the rollouts record theirs.

    Args:
        slider_states: (T, 3) slider poses (x, y, θ) of the episode's frames.
        goals: (T, 3) or (3,) goal poses.
        frame_hz: frames per second of the episode (the env's control rate).
        sample_hz: samples per second of the curve (the rollouts' ``behaviour_hz``).

    Returns:
        The normalized slider error (1.0 at the start, 0.0 at the goal) at t = 0, 1/sample_hz, …
        up to the episode's last frame.
    """
    from cotrainctl.evaluate.criteria import normalized_error, slider_errors

    states = np.asarray(slider_states, dtype=float)
    goal = np.broadcast_to(np.asarray(goals, dtype=float), states.shape)
    if states.ndim != 2 or states.shape[1] != 3 or not len(states):
        raise ValueError(f"slider_states must have shape (T, 3), got {states.shape}")
    if frame_hz <= 0 or sample_hz <= 0:
        raise ValueError(f"frame_hz and sample_hz must be > 0, got {frame_hz}, {sample_hz}")
    duration = (len(states) - 1) / frame_hz
    times = np.arange(0.0, duration + 1e-9, 1.0 / sample_hz)
    frames = np.minimum(np.round(times * frame_hz).astype(int), len(states) - 1)
    errors = [slider_errors(states[f].tolist(), goal[f].tolist()) for f in frames]
    first = errors[0]
    return np.array([normalized_error(p, a, *first) for p, a in errors])
