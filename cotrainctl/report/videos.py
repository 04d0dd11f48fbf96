"""The report's rollout videos: each evaluated policy's best and worst recorded trial.

An evaluation with ``video_trials: N`` writes a GIF of its first N trials at every checkpoint
(both cameras side by side and a top-down panel of the slider against the goal). The report
takes the chosen checkpoint's recorded trials, picks the best (a success, closest to the goal)
and the worst (a failure, furthest from it), draws the success criteria under every frame and
writes them beside the report: MP4 where ``imageio-ffmpeg`` is installed, GIF otherwise.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from cotrainctl.analysis.alpha import config_label
from cotrainctl.analysis.results import PolicyResult, RolloutVideo, SweepResults
from cotrainctl.evaluate.criteria import ANGLE_TOLERANCE_RAD, POSITION_TOLERANCE_M
from cotrainctl.evaluate.video import (
    criteria_lines,
    criteria_strip,
    mp4_available,
    read_gif_frames,
    write_video,
)
from cotrainctl.report.section import Section, VideoItem

SECTION_ID = "rollout-videos"
VIDEO_DIR = "videos"
#: policies whose videos a report carries at most (the rest are named under Missing)
MAX_VIDEO_POLICIES = 50
PICKS = ("best", "worst")
LAYOUT_TEXT = (
    "Each video shows, left to right, the overhead camera (the goal pose as a faint ghost), the "
    "wrist camera and a top-down drawing (slider filled, goal outlined in green, pusher as the "
    "orange dot); one frame per control step at 10 frames per second."
)
TRACK_TEXT = (
    "The strip under each frame gives the success criteria at that moment: slider position "
    "error (limit 1.5 cm) and angle error (limit 3.5°) to the goal, and the pusher's distance "
    "to its home (limit 4 cm), green where met and red where not."
)


def _badness(video: RolloutVideo) -> float:
    """How far from the goal a trial ended, in multiples of the tolerances (inf unknown)."""
    if video.position_error_m is None or video.angle_error_rad is None:
        return math.inf
    return max(video.position_error_m / POSITION_TOLERANCE_M,
               video.angle_error_rad / ANGLE_TOLERANCE_RAD)


def pick_rollouts(videos: Sequence[RolloutVideo]) -> list[tuple[str, RolloutVideo]]:
    """The best (a success, else the closest to the goal) and the worst (a failure, else the
    furthest) recorded trial; one entry labelled "only" when they are the same trial."""
    if not videos:
        return []
    successes = [v for v in videos if v.success]
    failures = [v for v in videos if not v.success]
    best = min(successes or videos, key=lambda v: (_badness(v), v.trial))
    worst = max(failures or videos, key=lambda v: (_badness(v), -v.trial))
    if worst is best:
        return [("only", best)]
    return [("best", best), ("worst", worst)]


def _outcome(video: RolloutVideo) -> str:
    return "success" if video.success else f"failure ({video.failure_reason or 'unknown'})"


def frame_lines(video: RolloutVideo) -> list[list[tuple[str, bool | None]]]:
    """The criteria text per frame, from the track the eval recorded with the video."""
    names = ("position_error_m", "angle_error_rad", "home_error_m")
    return [criteria_lines(*values)
            for values in zip(*(video.track.get(n, []) for n in names), strict=False)]


def _policy_title(policy: PolicyResult) -> str:
    return (f"|D_T|={policy.target_demos} |D_S|={policy.sim_demos} α={policy.alpha_label} "
            f"{config_label(policy)}")


def _slug(text: str) -> str:
    cleaned = "".join(ch if ch.isascii() and ch.isalnum() else "_" for ch in text.lower())
    return "_".join(part for part in cleaned.split("_") if part) or "x"


def _missing_text(results: SweepResults) -> str:
    recorded = [p for p in results.policies if not p.real and p.eval_params.get("video_trials")]
    if not recorded:
        return ("no evaluation recorded videos (set eval.video_trials in the recipe to record "
                "the first N trials of every checkpoint)")
    return (f"{len(recorded)} evaluations recorded videos but none of the chosen checkpoints' "
            "video files were found in the store's artifacts")


def videos_section(results: SweepResults) -> Section:
    """Each evaluated policy's best and worst recorded rollout at its chosen checkpoint."""
    section = Section(
        id=SECTION_ID,
        title="Rollout videos",
        text=["The best (a success, closest to the goal) and the worst (a failure, furthest "
              "from it) of the recorded trials at each policy's chosen checkpoint. "
              + LAYOUT_TEXT],
    )
    policies = [p for p in results.policies if p.videos and not p.real]
    if not policies:
        return section.lacking(_missing_text(results))
    policies.sort(key=lambda p: (config_label(p) != "vanilla", config_label(p),
                                 p.target_demos or 0, p.sim_demos or 0, p.alpha, p.seed))
    if len(policies) > MAX_VIDEO_POLICIES:
        section.missing.append(f"{len(policies) - MAX_VIDEO_POLICIES} more policies have videos "
                               f"(the report carries the first {MAX_VIDEO_POLICIES})")
        policies = policies[:MAX_VIDEO_POLICIES]
    for policy in policies:
        title = _policy_title(policy)
        picks = pick_rollouts(policy.videos)
        for pick, video in picks:
            label = f"{pick}: trial {video.trial}, {_outcome(video)}"
            section.videos.append(VideoItem(
                name=f"{_slug(title)}_{policy.eval_id[:8]}_{pick}",
                caption=f"{title} (seed {policy.seed}, checkpoint {video.checkpoint}) — {label}",
                source=Path(video.path),
                lines=frame_lines(video),
                heading=label,
            ))
    section.text.append(TRACK_TEXT)
    return section


def video_suffix() -> str:
    """``.mp4`` where imageio-ffmpeg is installed, else ``.gif``."""
    return ".mp4" if mp4_available() else ".gif"


def render_video(item: VideoItem, path: Path) -> Path:
    """Write one video: the recorded frames with the criteria strip under each."""
    frames, fps = read_gif_frames(item.source)
    strips: dict[tuple, np.ndarray] = {}
    out = []
    for index, frame in enumerate(frames):
        lines = item.lines[min(index, len(item.lines) - 1)] if item.lines else []
        key = tuple(lines)
        if key not in strips:
            strips[key] = criteria_strip(frame.shape[1], lines, item.heading)
        out.append(np.concatenate([frame, strips[key]], axis=0))
    return write_video(path, out, fps)


def write_videos(items: Sequence[VideoItem], out_dir: Path,
                 on_video: Callable[[VideoItem], None] | None = None) -> dict[str, str]:
    """Write every video into ``out_dir/videos``; returns name → path relative to ``out_dir``.

    A video whose recording cannot be read or encoded is left out (its name is not in the
    result).
    """
    suffix = video_suffix()
    written: dict[str, str] = {}
    for item in items:
        target = out_dir / VIDEO_DIR / f"{item.name}{suffix}"
        try:
            render_video(item, target)
        except (OSError, ValueError, RuntimeError):  # unreadable recording, encoder failure
            target.unlink(missing_ok=True)
        else:
            written[item.name] = f"{VIDEO_DIR}/{target.name}"
        if on_video is not None:
            on_video(item)
    return written
