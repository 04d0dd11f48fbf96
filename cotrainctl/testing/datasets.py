"""Synthetic pushing-like episodes for tests, benchmarks and smoke runs (no simulator needed).

Each episode moves the pusher along a smooth seeded curve from the home position; the action is
the next pusher position, as in the real datasets; the target pose is fixed per episode; both
cameras show the pusher as a bright disc on a plain background (the wrist camera with an
offset), so the images carry the state. These are for exercising the training machinery only:
they contain no pushing physics.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from cotrainctl.data.episodes import EpisodeWriter

HOME = np.array([0.587, 0.15], dtype=np.float32)


def synthetic_episode(rng: np.random.Generator, length: int, image_size: int,
                      domain_shift: float = 0.0) -> dict[str, np.ndarray]:
    """One episode of ``length`` frames; ``domain_shift`` tints the background (a visual gap)."""
    t = np.linspace(0.0, 1.0, length + 1, dtype=np.float32)
    amplitude = rng.uniform(0.05, 0.15, size=2).astype(np.float32)
    phase = rng.uniform(0, 2 * np.pi, size=2).astype(np.float32)
    path = HOME + amplitude * np.sin(2 * np.pi * t[:, None] + phase) - amplitude * np.sin(phase)
    theta = np.zeros((length + 1, 1), dtype=np.float32)
    state = np.concatenate([path, theta], axis=1)
    target = np.tile(np.array([0.587, -0.0355, 0.0], dtype=np.float32), (length, 1))
    target[:, :2] += rng.uniform(-0.01, 0.01, size=2).astype(np.float32)
    overhead = render_discs(path[:-1], image_size, domain_shift)
    wrist = render_discs(path[:-1] + np.float32(0.03), image_size, domain_shift)
    return {"state": state[:-1], "slider_state": state[:-1].copy(), "action": path[1:],
            "target": target, "overhead_camera": overhead, "wrist_camera": wrist}


def render_discs(positions: np.ndarray, image_size: int, domain_shift: float = 0.0) -> np.ndarray:
    """``(N, S, S, 3)`` uint8 frames with a disc at each (x, y) of a 0.5 m wide view."""
    coords = (np.arange(image_size, dtype=np.float32) + 0.5) / image_size
    u = (positions[:, 0] - HOME[0]) / 0.5 + 0.5
    v = (positions[:, 1] - HOME[1]) / 0.5 + 0.5
    dist2 = (coords[None, None, :] - u[:, None, None]) ** 2 + \
        (coords[None, :, None] - v[:, None, None]) ** 2
    disc = (dist2 < 0.08 ** 2).astype(np.float32)
    background = np.array([0.5 + domain_shift, 0.5, 0.5 - domain_shift], dtype=np.float32)
    colour = np.array([1.0, 0.35, 0.1], dtype=np.float32)
    frames = background + disc[..., None] * (colour - background)
    return (np.clip(frames, 0, 1) * 255).astype(np.uint8)


def write_synthetic_dataset(path: Path | str, n_episodes: int, *, length: int = 24,
                            image_size: int = 32, seed: int = 0, domain_shift: float = 0.0,
                            env: str = "synthetic") -> Path:
    """Write ``n_episodes`` synthetic episodes as a zarr episode store at ``path``."""
    rng = np.random.default_rng(seed)
    writer = EpisodeWriter(path, attrs={"env": env, "expert": "synthetic", "seed": seed,
                                        "domain_shift": domain_shift})
    for _ in range(n_episodes):
        writer.add(synthetic_episode(rng, length, image_size, domain_shift))
    return Path(path)
