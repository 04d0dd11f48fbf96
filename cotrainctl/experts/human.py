"""A person driving the target simulator: the session behind ``cotrainctl teleop``.

The operator moves a velocity command with the keyboard (arrow keys or WASD); every control
period the commanded pusher position advances by that velocity, the environment steps, and the
frame is recorded. A successful episode is appended to a zarr episode store (resumable:
``EpisodeWriter`` in append mode), a failed one is dropped, and the next episode starts from a
fresh seeded initial condition.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from cotrainctl.data.episodes import EpisodeWriter
from cotrainctl.experts.generate import episode_initial_condition
from cotrainctl.sim.env import PushTEnv, StepInfo
from cotrainctl.sim.initial_conditions import InitialCondition

#: key → unit direction of the pusher command (world x right, y up in the overhead image)
KEY_DIRECTIONS: dict[str, tuple[float, float]] = {
    "up": (0.0, 1.0), "w": (0.0, 1.0), "down": (0.0, -1.0), "s": (0.0, -1.0),
    "left": (-1.0, 0.0), "a": (-1.0, 0.0), "right": (1.0, 0.0), "d": (1.0, 0.0),
}


@dataclass
class TeleopSession:
    """One person's recording session on one environment.

    Args:
        env: the environment to drive (usually the ``target`` preset, rendering on).
        store: the episode store to append successful episodes to.
        seed: episodes draw their initial conditions from ``default_rng([seed, k])``.
        speed_m_s: pusher speed while a direction key is held.
        attrs: provenance written into the store.
    """

    env: PushTEnv
    store: Path
    seed: int = 0
    speed_m_s: float = 0.08
    attrs: Mapping[str, Any] = field(default_factory=dict)
    saved: int = 0
    dropped: int = 0

    def __post_init__(self) -> None:
        self._writer = EpisodeWriter(self.store, {**self.attrs, "expert": "human"}, mode="a")
        self.saved = self._writer.n_episodes
        self._episode = self.saved + self.dropped
        self.obs: dict[str, np.ndarray] = {}
        self.last_info: StepInfo | None = None
        self.new_episode()

    def new_episode(self, ic: InitialCondition | None = None) -> dict[str, np.ndarray]:
        """Start the next episode (from ``ic`` or the seeded stream) and clear the recording."""
        rng = np.random.default_rng([self.seed, self._episode])
        ic = ic or episode_initial_condition(self.env.scenario, rng)
        self.obs = self.env.reset(ic, seed=int(rng.integers(2**31)))
        self._frames: dict[str, list[np.ndarray]] = {}
        self._command = self.env.pusher_xy.copy()
        self.last_info = None
        return self.obs

    def step(self, direction: tuple[float, float]) -> StepInfo:
        """Advance one control period with the pusher moving in ``direction`` (unit or zero).

        When the episode ends it is saved (success) or dropped (failure) and a new one starts.
        """
        vector = np.asarray(direction, dtype=float)
        norm = float(np.hypot(*vector))
        if norm > 1.0:
            vector /= norm
        self._command = self.env.pusher_xy + vector * self.speed_m_s * self.env.control_period_s
        self._record(self._command)
        self.obs, info = self.env.step(self._command)
        self.last_info = info
        if info.done:
            self.finish(info.success)
        return info

    def finish(self, keep: bool) -> None:
        """End the current episode: append it to the store if ``keep``, then start the next."""
        if keep and self._frames:
            self._writer.add({k: np.stack(v) for k, v in self._frames.items()})
            self.saved += 1
        else:
            self.dropped += 1
        self._episode += 1
        self.new_episode()

    def _record(self, action: np.ndarray) -> None:
        frame = {"state": self.obs["state"], "slider_state": self.env.slider_pose.copy(),
                 "action": action.copy(), "target": self.obs["target"]}
        for cam in ("overhead_camera", "wrist_camera"):
            if cam in self.obs:
                frame[cam] = self.obs[cam]
        for key, value in frame.items():
            self._frames.setdefault(key, []).append(np.asarray(value))


def direction_from_keys(pressed: set[str]) -> tuple[float, float]:
    """Sum of the directions of the pressed keys (names as in :data:`KEY_DIRECTIONS`)."""
    x = sum(KEY_DIRECTIONS[k][0] for k in pressed if k in KEY_DIRECTIONS)
    y = sum(KEY_DIRECTIONS[k][1] for k in pressed if k in KEY_DIRECTIONS)
    return (float(np.clip(x, -1, 1)), float(np.clip(y, -1, 1)))
