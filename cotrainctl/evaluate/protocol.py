"""The interfaces a rollout needs: an environment, a policy, and what one trial returns.

Rollouts are coded against these protocols only, so that the Drake ``PushTEnv`` and a trained
diffusion policy plug in the same way as the scripted controllers of
:mod:`cotrainctl.evaluate.scripted` (replayed plans, doing nothing, pushing off the table).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np

from cotrainctl.settings.evaluation import DEFAULT_TIME_LIMIT_S

#: observation keys a policy sees, stacked over the observation horizon
OBS_KEYS: tuple[str, ...] = ("state", "target", "slider_state", "overhead_camera",
                             "wrist_camera")
IMAGE_OBS_KEYS: tuple[str, ...] = ("overhead_camera", "wrist_camera")


class StepInfoLike(Protocol):
    """What an environment reports after each step (``cotrainctl.sim`` ``StepInfo``)."""

    slider_pose: Any
    pusher_xy: Any
    time_s: float
    success: bool
    done: bool
    failure_reason: str | None
    position_error_m: float
    angle_error_rad: float


class Env(Protocol):
    """A planar-pushing environment (``cotrainctl.sim.PushTEnv`` has this shape)."""

    goal: Any
    time_limit_s: float

    def reset(self, initial_condition: Any) -> dict[str, np.ndarray]: ...

    def step(self, action: np.ndarray, *, render: bool = True
             ) -> tuple[dict[str, np.ndarray], StepInfoLike]: ...

    def close(self) -> None: ...


#: builds an environment; must be picklable (it is sent to worker processes)
EnvFactory = Callable[[], Env]


@runtime_checkable
class Policy(Protocol):
    """Anything that maps a batch of stacked observations to action chunks.

    ``obs`` holds ``state`` and ``target`` (B, n_obs_steps, 3) float32 and the camera images
    (B, n_obs_steps, H, W, 3) uint8. The result is (B, horizon, 2): the next pusher x, y targets.
    """

    n_obs_steps: int
    n_action_steps: int

    def predict_action(self, obs: Mapping[str, np.ndarray], *, cfg_weight: float | None = None,
                       generator: Any = None) -> Any: ...


@runtime_checkable
class TrialAwarePolicy(Protocol):
    """A policy that needs to know which trial each batch row belongs to (e.g. a replay).

    The rollout calls ``assign_rows`` right before each ``predict_action`` with the trial index
    and the number of actions already executed in that trial, for every row of the batch.
    """

    def assign_rows(self, trials: Sequence[int], steps: Sequence[int]) -> None: ...


@dataclass(frozen=True)
class RolloutConfig:
    """How trials are run."""

    time_limit_s: float = DEFAULT_TIME_LIMIT_S
    #: behaviour-curve sampling rate (Hz of simulated time)
    behaviour_hz: float = 1.0
    cfg_weight: float | None = None
    #: base seed of the per-trial sampling noise of stochastic policies
    seed: int = 0
    #: trials whose camera frames are kept for a video
    video_trials: frozenset[int] = frozenset()

    def __post_init__(self) -> None:
        if self.time_limit_s <= 0:
            raise ValueError(f"time_limit_s must be > 0, got {self.time_limit_s}")
        if self.behaviour_hz <= 0:
            raise ValueError(f"behaviour_hz must be > 0, got {self.behaviour_hz}")


@dataclass(frozen=True)
class VideoFrame:
    """One step of a recorded trial: both camera images and the poses to draw the goal against."""

    overhead: np.ndarray
    wrist: np.ndarray
    slider_pose: tuple[float, float, float]
    pusher_xy: tuple[float, float]


@dataclass
class TrialResult:
    """The outcome of one trial."""

    trial: int
    initial_condition: Any
    success: bool
    failure_reason: str | None
    position_error_m: float
    angle_error_rad: float
    duration_s: float
    steps: int
    #: normalized slider error, sampled at ``behaviour_hz`` from t = 0
    behaviour: list[float] = field(default_factory=list)
    #: frames for a video, one per step, only for video trials
    frames: list[VideoFrame] = field(default_factory=list, repr=False)
    #: the overhead camera's view of the goal (slider at the goal, pusher home), video trials only
    goal_overhead: np.ndarray | None = field(default=None, repr=False)

    def to_json(self) -> dict[str, Any]:
        """A JSON-ready dict of the result, without video frames."""
        data = asdict(self)
        data.pop("frames")
        data.pop("goal_overhead")
        data["behaviour"] = [round(v, 5) for v in self.behaviour]
        return data

    def outcome(self) -> tuple[bool, str | None, int]:
        """What two runs of the same trial must agree on: success, failure reason, steps."""
        return self.success, self.failure_reason, self.steps
