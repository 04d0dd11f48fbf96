"""Trial videos: both cameras side by side with a top-down panel of the slider against the goal."""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from cotrainctl.evaluate.protocol import VideoFrame

if TYPE_CHECKING:
    from cotrainctl.sim.geometry import Box2D

PANEL_PX = 160
#: half-width of the world area the top-down panel shows, around the goal (m)
PANEL_HALF_EXTENT_M = 0.3
GOAL_COLOR = (40, 200, 60)
SLIDER_COLOR = (60, 60, 60)
PUSHER_COLOR = (255, 88, 26)


def write_trial_gif(path: Path | str, frames: Sequence[VideoFrame],
                    goal: Sequence[float], *, shape: str = "T", fps: float = 10.0,
                    goal_overhead: np.ndarray | None = None) -> Path:
    """Write a GIF of one trial: overhead camera, wrist camera, top-down goal panel.

    With ``goal_overhead`` (the overhead camera's image of the goal pose) the goal also shows
    as a translucent ghost in the overhead view.

    Args:
        path: output file (``.gif``).
        frames: the trial's recorded frames, one per control step.
        goal: goal slider pose (x, y, θ), drawn as an outline in the top-down panel.
        shape: slider shape name (``cotrainctl.sim.geometry``), to draw its footprint.
        fps: playback rate; 10 plays the 10 Hz control rate in real time.
        goal_overhead: the overhead camera's view of the goal, blended into each overhead frame.

    Returns:
        The path written.
    """
    from PIL import Image

    if not frames:
        raise ValueError(f"cannot write {path}: the trial has no recorded frames")
    if fps <= 0:
        raise ValueError(f"fps must be > 0, got {fps}")
    images = [Image.fromarray(compose_frame(frame, goal, shape=shape,
                                            goal_overhead=goal_overhead)) for frame in frames]
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    images[0].save(path, save_all=True, append_images=images[1:], loop=0,
                   duration=max(20, round(1000 / fps)), optimize=False)
    return path


def compose_frame(frame: VideoFrame, goal: Sequence[float], *, shape: str = "T",
                  goal_overhead: np.ndarray | None = None) -> np.ndarray:
    """One video frame (H, W, 3) uint8: the two cameras scaled to the panel height, then the panel."""
    from PIL import Image

    panel = top_down_panel(frame, goal, shape=shape)
    overhead = np.asarray(frame.overhead, dtype=np.uint8)
    if goal_overhead is not None and goal_overhead.shape == overhead.shape:
        overhead = ghost(overhead, goal_overhead)
    cameras = [np.asarray(Image.fromarray(np.asarray(image, dtype=np.uint8)).resize(
        (PANEL_PX, PANEL_PX), Image.Resampling.NEAREST)) for image in (overhead, frame.wrist)]
    return np.concatenate([*cameras, panel], axis=1)


def ghost(image: np.ndarray, goal_image: np.ndarray, opacity: float = 0.4) -> np.ndarray:
    """``image`` with ``goal_image`` blended in where the two differ (the goal as a ghost)."""
    image_f, goal_f = image.astype(np.float32), goal_image.astype(np.float32)
    differs = np.abs(image_f - goal_f).max(axis=-1, keepdims=True) > 24
    blended = np.where(differs, (1 - opacity) * image_f + opacity * goal_f, image_f)
    return blended.clip(0, 255).astype(np.uint8)


def top_down_panel(frame: VideoFrame, goal: Sequence[float], *, shape: str = "T") -> np.ndarray:
    """A top-down drawing of the slider (filled), the goal (outline) and the pusher (dot)."""
    from PIL import Image, ImageDraw

    from cotrainctl.sim.geometry import get_shape

    footprint = get_shape(shape)
    image = Image.new("RGB", (PANEL_PX, PANEL_PX), (235, 235, 235))
    draw = ImageDraw.Draw(image)
    centre = (float(goal[0]), float(goal[1]))
    for box in footprint.boxes:
        draw.polygon(_box_pixels(box, frame.slider_pose, centre), fill=SLIDER_COLOR)
    for box in footprint.boxes:
        draw.polygon(_box_pixels(box, goal, centre), outline=GOAL_COLOR, width=2)
    u, v = _to_pixel(frame.pusher_xy, centre)
    radius = max(2.0, 0.015 * PANEL_PX / (2 * PANEL_HALF_EXTENT_M))
    draw.ellipse([u - radius, v - radius, u + radius, v + radius], fill=PUSHER_COLOR)
    return np.asarray(image)


def _box_pixels(box: Box2D, pose: Sequence[float], centre: tuple[float, float],
                ) -> list[tuple[float, float]]:
    cos, sin = math.cos(pose[2]), math.sin(pose[2])
    half_w, half_h = box.width / 2, box.height / 2
    points = []
    for sx, sy in ((1, 1), (1, -1), (-1, -1), (-1, 1)):
        bx, by = box.cx + sx * half_w, box.cy + sy * half_h
        world = (pose[0] + cos * bx - sin * by, pose[1] + sin * bx + cos * by)
        points.append(_to_pixel(world, centre))
    return points


def _to_pixel(xy: Sequence[float], centre: tuple[float, float]) -> tuple[float, float]:
    scale = PANEL_PX / (2 * PANEL_HALF_EXTENT_M)
    # image rows grow downwards; world +y is drawn upwards
    return ((xy[0] - centre[0] + PANEL_HALF_EXTENT_M) * scale,
            (centre[1] - xy[1] + PANEL_HALF_EXTENT_M) * scale)
