"""A store holding one small sweep with known results: trials, training curves and videos.

The plan is a real recipe's; its trains and evals are marked done with fabricated trials and
metrics, and the first evaluation gets two recorded trials (GIFs the way the eval task writes
them, and their per-frame criteria track in the trial records).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from cotrainctl.evaluate.protocol import VideoFrame
from cotrainctl.evaluate.video import criteria_track, write_trial_gif
from cotrainctl.plan.builder import build_plan
from cotrainctl.recipe.grid import expand
from cotrainctl.recipe.loader import load_recipe_text
from cotrainctl.store.db import Store
from cotrainctl.store.events import upsert_metrics, upsert_trials
from cotrainctl.store.models import TaskModel, TaskState
from cotrainctl.store.writes import record_plan

RECIPE = """\
name: fab
policy: {preset: tiny}
train: {steps: 200}
datasets:
  target: {demos: [10], shard_size: 10}
  sim: {env: sim, demos: [100, 400], shard_size: 50}
sweep:
  alpha: [natural, 0.5, 1]
eval: {trials: 4, prune: none, video_trials: 2}
"""
GOAL = (0.587, -0.0355, 0.0)
HOME = (0.587, 0.15)
SUCCESSES = {"natural": 3, "0.5": 2, "1": 1}
#: successes per checkpoint "100" (the best checkpoint "200" has SUCCESSES)
EARLY_SUCCESSES = {"natural": 1, "0.5": 1, "1": 0}
LOG_EVERY = 50
#: the cell whose evaluation recorded videos: one success (trial 0) at checkpoint 200
FILMED = (100, "1")


@dataclass
class Fabricated:
    """What :func:`fabricate` wrote: cell (sim demos, α label) → task ids, and the video trial."""

    trains: dict[tuple[int, str], str] = field(default_factory=dict)
    evals: dict[tuple[int, str], str] = field(default_factory=dict)
    filmed_eval: str = ""
    frames: dict[int, int] = field(default_factory=dict)


def train_loss(alpha_label: str, step: int) -> float:
    """The fabricated training loss of a cell's policy at a step."""
    offset = {"natural": 0.0, "0.5": 0.05, "1": 0.1}[alpha_label]
    return round(1.0 / (1 + step / 50) + offset, 6)


def slide_frames(start: tuple[float, float], end: tuple[float, float], n: int,
                 pusher_end: tuple[float, float]) -> list[VideoFrame]:
    """Frames of a slider moving in a straight line from ``start`` to ``end``."""
    frames = []
    for i in range(n):
        t = i / (n - 1)
        x, y = (start[0] + t * (end[0] - start[0]), start[1] + t * (end[1] - start[1]))
        pusher = (x + (pusher_end[0] - x) * t, y + 0.06 + (pusher_end[1] - y - 0.06) * t)
        image = np.full((32, 32, 3), 200, dtype=np.uint8)
        image[int(16 + 40 * (y - GOAL[1])) % 32, int(16 + 40 * (x - GOAL[0])) % 32] = 0
        frames.append(VideoFrame(overhead=image, wrist=image[::-1].copy(),
                                 slider_pose=(x, y, 0.0), pusher_xy=pusher))
    return frames


def _film(store: Store, eval_id: str) -> tuple[list[dict], dict[int, int]]:
    """Two recorded trials at checkpoint 200: trial 0 succeeds, trial 1 ends far off."""
    folder = store.layout.artifact_dir("eval", eval_id) / "videos" / "200"
    films = {0: slide_frames((0.45, -0.12), GOAL[:2], 12, HOME),
             1: slide_frames((0.45, -0.12), (0.50, -0.10), 9, (0.45, 0.0))}
    records, counts = [], {}
    for trial, frames in films.items():
        write_trial_gif(folder / f"trial_{trial:04d}.gif", frames, GOAL)
        track = criteria_track(frames, GOAL, HOME)
        records.append({"track": track, "position_error_m": track["position_error_m"][-1],
                        "angle_error_rad": track["angle_error_rad"][-1]})
        counts[trial] = len(frames)
    return records, counts


def fabricate(store: Store, *, metrics: bool = True, videos: bool = True) -> Fabricated:
    """Record the plan, then mark trains/evals done with known trials, metrics and videos."""
    loaded = load_recipe_text(RECIPE, "fab.yaml")
    plan = build_plan(loaded.recipe, expand(loaded.recipe, loaded.source))
    record_plan(store, plan, recipe_text=loaded.text)
    made = Fabricated()
    with store.session() as session:
        for cell in plan.cells:
            c = cell.coords
            key = (c.sim_demos, c.alpha_label)
            eval_id, train_id = cell.tasks["eval"], cell.tasks["train"]
            made.trains[key], made.evals[key] = train_id, eval_id
            session.query(TaskModel).filter(TaskModel.id.in_([eval_id, train_id])).update(
                {"state": TaskState.SUCCEEDED}, synchronize_session=False)
            session.query(TaskModel).filter(TaskModel.id == eval_id).update(
                {"summary": {"best_checkpoint": "200"}}, synchronize_session=False)
            filmed: list[dict] = []
            if videos and key == FILMED:
                made.filmed_eval = eval_id
                filmed, made.frames = _film(store, eval_id)
            rows = []
            for checkpoint, wins in (("100", EARLY_SUCCESSES), ("200", SUCCESSES)):
                for i in range(4):
                    success = i < wins[c.alpha_label]
                    row = {"checkpoint": checkpoint, "trial": i, "success": success,
                           "failure_reason": None if success else "timeout",
                           "position_error_m": 0.01 if success else 0.2,
                           "angle_error_rad": 0.01 if success else 0.5,
                           "behaviour": [1.0, 0.5, 0.1]}
                    if checkpoint == "200" and i < len(filmed):
                        row.update(filmed[i])  # trial 0 succeeds, trial 1 fails, as filmed
                    rows.append(row)
            upsert_trials(session, eval_id, rows)
            if metrics:
                values = {("test_loss", 100): 0.5, ("test_loss", 200): 0.25,
                          ("action_mse", 100): 0.02, ("action_mse", 200): 0.01}
                values.update({("train_loss", s): train_loss(c.alpha_label, s)
                               for s in range(LOG_EVERY, 201, LOG_EVERY)})
                upsert_metrics(session, train_id, values)
    return made


def gif_frame_count(path: Path) -> int:
    from PIL import Image

    with Image.open(path) as gif:
        return int(gif.n_frames)
