"""A small kinematic pushing world with the environment protocol, for fast rollout tests.

The slider is a disk pushed by a point pusher (no rotation); the pusher moves towards each
commanded position at a bounded speed. Success, failure reasons and the clock follow the
protocol of ``cotrainctl.sim.PushTEnv``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from cotrainctl.evaluate.criteria import is_success, slider_errors

GOAL = (0.587, -0.0355, 0.0)
HOME = (0.587, 0.15)
SLIDER_RADIUS = 0.05
PUSHER_RADIUS = 0.015
TABLE_HALF_EXTENT = 0.4
DT = 0.1
MAX_STEP_M = 0.02


@dataclass
class ToyInfo:
    slider_pose: tuple[float, float, float]
    pusher_xy: tuple[float, float]
    time_s: float
    success: bool
    done: bool
    failure_reason: str | None
    position_error_m: float
    angle_error_rad: float


class ToyPushEnv:
    def __init__(self, image_size: int = 32, time_limit_s: float = 75.0,
                 action_noise: float = 0.0) -> None:
        self.image_size = image_size
        self.time_limit_s = time_limit_s
        self.goal = GOAL
        self.action_noise = action_noise
        self.closed = False

    def reset(self, initial_condition) -> dict[str, np.ndarray]:
        x, y, theta = (float(v) for v in initial_condition)
        self.slider = np.array([x, y])
        self.theta = theta
        self.pusher = np.array(HOME, dtype=np.float64)
        self.time_s = 0.0
        self.rng = np.random.default_rng(int(1e6 * (x + 2 * y)) % (2**31))
        return self._obs()

    def _obs(self) -> dict[str, np.ndarray]:
        image = np.zeros((self.image_size, self.image_size, 3), np.uint8)
        scale = self.image_size / (2 * TABLE_HALF_EXTENT)
        for point, channel in ((self.slider, 0), (self.pusher, 1)):
            u = int(np.clip((point[0] - GOAL[0] + TABLE_HALF_EXTENT) * scale, 0,
                            self.image_size - 1))
            v = int(np.clip((point[1] - GOAL[1] + TABLE_HALF_EXTENT) * scale, 0,
                            self.image_size - 1))
            image[v, u, channel] = 255
        return {"state": np.array([*self.pusher, 0.0], np.float32),
                "target": np.array(GOAL, np.float32),
                "overhead_camera": image, "wrist_camera": image[::-1].copy()}

    def step(self, action):
        action = np.asarray(action, dtype=np.float64)
        if self.action_noise:
            action = action + self.rng.normal(0, self.action_noise, 2)
        move = action - self.pusher
        distance = np.linalg.norm(move)
        if distance > MAX_STEP_M:
            move *= MAX_STEP_M / distance
        self.pusher = self.pusher + move
        offset = self.slider - self.pusher
        gap = np.linalg.norm(offset)
        contact = SLIDER_RADIUS + PUSHER_RADIUS
        if 0 < gap < contact:
            self.slider = self.pusher + offset * (contact / gap)
        self.time_s = round(self.time_s + DT, 10)
        position_error, angle_error = slider_errors((*self.slider, self.theta), GOAL)
        home_error = math.dist(self.pusher, HOME)
        success = is_success(position_error, angle_error, home_error)
        off_table = bool(np.any(np.abs(self.slider - GOAL[:2]) > TABLE_HALF_EXTENT))
        info = ToyInfo((*self.slider, self.theta), tuple(self.pusher), self.time_s, success,
                       success or off_table, "off_table" if off_table else None,
                       position_error, angle_error)
        return self._obs(), info

    def close(self) -> None:
        self.closed = True


@dataclass(frozen=True)
class ToyEnvFactory:
    image_size: int = 32
    time_limit_s: float = 75.0
    action_noise: float = 0.0

    def __call__(self) -> ToyPushEnv:
        return ToyPushEnv(self.image_size, self.time_limit_s, self.action_noise)


def push_to_goal_waypoints(slider_xy) -> list[list[float]]:
    """Waypoints that push the disk onto the goal, then return home around it."""
    slider = np.asarray(slider_xy, dtype=np.float64)
    goal = np.asarray(GOAL[:2])
    direction = goal - slider
    unit = direction / np.linalg.norm(direction)
    side = np.array([-unit[1], unit[0]])
    to_home = np.asarray(HOME) - slider
    if side @ to_home < 0:  # go around the slider on the side the pusher starts from
        side = -side
    contact = SLIDER_RADIUS + PUSHER_RADIUS
    behind = slider - (contact + 0.05) * unit
    stop = goal - contact * unit
    retreat = stop - 0.05 * unit
    detour = retreat + 0.2 * side
    return [list(behind + 0.2 * side), list(behind), list(stop), list(retreat), list(detour),
            list(HOME)]


@dataclass(frozen=True)
class FailingEnvFactory:
    """Builds toy envs whose step raises once the clock passes ``fail_after_s``."""

    fail_after_s: float = 0.5

    def __call__(self) -> ToyPushEnv:
        env = ToyPushEnv()
        step = env.step
        limit = self.fail_after_s

        def failing_step(action):
            if env.time_s >= limit:
                raise FloatingPointError(f"simulated solver failure at t={env.time_s}")
            return step(action)

        env.step = failing_step
        return env
