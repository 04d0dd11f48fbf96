"""Animated GIFs of demonstrations (overhead | wrist camera, side by side)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from cotrainctl.experts.generate import generate_episode
from cotrainctl.sim.scenario import load_scenario


def demo_frames(env: str, expert: str, seed: int, image_size: int = 96,
                max_attempts: int = 10) -> np.ndarray:
    """Frames (T, H, 2W, 3) of the first successful demo from stream ``[seed, attempt]``."""
    scenario = load_scenario(env)
    for attempt in range(max_attempts):
        arrays = generate_episode(scenario, expert, [seed, attempt], image_size)
        if arrays is not None:
            return np.concatenate([arrays["overhead_camera"], arrays["wrist_camera"]], axis=2)
    raise ValueError(f"expert {expert!r} failed {max_attempts} attempts in env {env!r} "
                     f"(seed {seed})")


def write_demo_gif(env: str, expert: str, path: Path | str, *, seed: int = 0,
                   image_size: int = 96, every: int = 2) -> Path:
    """Write one demo as a GIF at the control rate (10 Hz) sped up by ``every``."""
    from PIL import Image

    frames = demo_frames(env, expert, seed, image_size)[::every]
    images = [Image.fromarray(f) for f in frames]
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    images[0].save(path, save_all=True, append_images=images[1:], duration=100, loop=0)
    return path
