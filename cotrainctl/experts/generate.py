"""Demonstration episodes: run an expert closed loop in an environment and record it.

Each frame holds the observation before the step and the action taken from it, in the dataset
layout of :mod:`cotrainctl.data.episodes`. An episode is kept only if the environment judges it
a success with the scenario's own checker; otherwise :func:`generate_episode` returns None and
the caller counts a rejection.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import numpy as np

from cotrainctl.experts import new_expert
from cotrainctl.sim.env import PushTEnv
from cotrainctl.sim.geometry import OTHER_SHAPES
from cotrainctl.sim.initial_conditions import InitialCondition, sample_initial_condition
from cotrainctl.sim.quasi_static import QuasiStaticModel
from cotrainctl.sim.scenario import Scenario, load_scenario

#: steps a demo may take after its first success to bring the pusher all the way home
MAX_FINISH_STEPS = 50


class Expert(Protocol):
    name: str

    @property
    def gave_up(self) -> bool: ...

    def reset(self, model: QuasiStaticModel, goal: np.ndarray, home: np.ndarray,
              rng: np.random.Generator) -> None: ...

    def act(self, slider: np.ndarray, pusher: np.ndarray) -> np.ndarray | None: ...


def make_expert(name: str) -> Expert:
    """A fresh expert called ``name``, from the registry :data:`cotrainctl.experts.EXPERTS`
    (``ValueError`` listing the known names otherwise)."""
    expert: Expert = new_expert(name)
    return expert


@dataclass(frozen=True)
class EpisodeOutcome:
    """How one attempt ended (kept or not) and what it cost."""

    success: bool
    failure_reason: str | None
    steps: int
    path_length_m: float


def episode_initial_condition(scenario: Scenario, rng: np.random.Generator,
                              ) -> InitialCondition:
    """The initial condition of a demo, drawn from the episode's own stream."""
    shape = scenario.task.object
    if shape == "mixed":
        shape = str(OTHER_SHAPES[int(rng.integers(len(OTHER_SHAPES)))])
    return sample_initial_condition(rng, shape=shape, goal=scenario.goal,
                                    home=scenario.task.pusher_home,
                                    box=scenario.task.ic_box_size)


def run_expert(env: PushTEnv, expert: Expert, ic: InitialCondition, rng: np.random.Generator,
               *, record: bool = True) -> tuple[dict[str, np.ndarray] | None, EpisodeOutcome]:
    """Run ``expert`` from ``ic`` until the environment says done or the expert stops.

    The success criterion accepts the pusher within 4 cm of home; a demo that stopped there
    would teach a policy to hold still at the edge of the tolerance, so after the first success
    the expert finishes its way home (up to ``MAX_FINISH_STEPS`` steps) and the episode is kept
    only if it is still a success at its last step.

    Returns the recorded arrays (None unless the episode succeeded and ``record``) and the
    outcome.
    """
    obs = env.reset(ic, seed=int(rng.integers(2**31)))
    expert.reset(env.model, env.goal, np.asarray(env.scenario.task.pusher_home), rng)
    frames: dict[str, list[np.ndarray]] = {k: [] for k in (
        "state", "slider_state", "action", "target", "overhead_camera", "wrist_camera")}
    info = None
    path = 0.0
    finishing = 0  # steps taken since the first success (the pusher is then still homing)
    while True:
        action = expert.act(env.slider_pose, env.pusher_xy)
        if action is None or finishing >= MAX_FINISH_STEPS:
            break
        if record:
            frames["state"].append(obs["state"])
            frames["slider_state"].append(env.slider_pose.copy())
            frames["action"].append(np.asarray(action, float))
            frames["target"].append(obs["target"])
            for cam in ("overhead_camera", "wrist_camera"):
                if cam in obs:
                    frames[cam].append(obs[cam])
        before = env.pusher_xy.copy()
        obs, info = env.step(action)
        path += float(np.hypot(*(env.pusher_xy - before)))
        if info.success or finishing:
            finishing += 1  # success counts at 4 cm from home: finish the way home
        elif info.done:
            break
    steps = len(frames["action"]) if record else 0
    if info is None:
        return None, EpisodeOutcome(False, "no_action", 0, 0.0)
    reason = info.failure_reason
    if not info.success and reason is None:
        reason = "expert_gave_up"
    outcome = EpisodeOutcome(info.success, reason, steps, path)
    if not (info.success and record):
        return None, outcome
    arrays = {k: np.stack(v) for k, v in frames.items() if v}
    return arrays, outcome


def generate_episode(scenario: Scenario | str | Path, expert: str,
                     episode_seed: int | Sequence[int], image_size: int = 96, *,
                     env: PushTEnv | None = None, shifts: dict[str, float | str] | None = None,
                     ) -> dict[str, np.ndarray] | None:
    """One demonstration, or None when the expert failed (the caller counts a rejection).

    Args:
        scenario: a :class:`Scenario`, preset name or YAML path.
        expert: ``planner`` or ``teleop``.
        episode_seed: seed (or seed sequence) of the episode's own random stream: it draws the
            initial condition, the visual randomization and the expert's noise.
        image_size: camera image side in pixels.
        env: an environment to reuse (saves rebuilding the Drake diagram every episode).
        shifts: shifts applied when ``scenario`` is a name or a path.

    Returns:
        Arrays ``state, slider_state, action, target, overhead_camera, wrist_camera`` of equal
        length, or None.
    """
    if env is None:
        if not isinstance(scenario, Scenario):
            scenario = load_scenario(scenario, shifts=shifts)
        env = PushTEnv(scenario, image_size=image_size, render=True)
    rng = np.random.default_rng(episode_seed)
    ic = episode_initial_condition(env.scenario, rng)
    arrays, _ = run_expert(env, make_expert(expert), ic, rng)
    return arrays
