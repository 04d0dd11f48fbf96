"""The ``operator`` expert: a person's push strategy, not the planner's.

``teleop`` is the planner with coarser settings, a reaction delay and hand noise: it still
searches every contact and push angle for the push that lowers the whole pose error most. A
person at a gamepad works differently, and this model keeps that difference in the actions:

1. **Translate first.** While the slider is more than ``translate_until_m`` from the goal,
   push it straight toward the goal: contacts on the far side, push direction along the line
   to the goal (not the face normal), long strokes; the orientation is left for later.
2. **Then turn it.** Pushes perpendicular to a face far from the centre (a lever), chosen for
   the angle error first.
3. **Correct with small taps.** Near the goal, 1 cm taps along face normals.
4. **Look.** After most pushes the operator holds still to look (0.4–1.2 s).

Each push is the best of its phase's few candidates on the quasi-static model (a person's
feel for the slider); when a phase has nothing that helps, the next one is tried, and when
the taps cannot improve either the operator gives up (the episode is rejected and counted, as
the planner's failures are). The pusher travels to each push around the slider as the planner
does (a shortest clear path), with a little hand noise on every command.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from cotrainctl.experts.planner import (
    ANGLE_SCALE_RAD,
    POSITION_SCALE_M,
    Roadmap,
    WaypointExpert,
    pose_cost,
    rotate,
    stroke_waypoints,
    to_world,
)
from cotrainctl.sim.quasi_static import QuasiStaticModel, wrap_angle


@dataclass(frozen=True)
class OperatorStrategySettings:
    """Knobs of the operator's strategy and habits."""

    translate_until_m: float = 0.02
    contact_spacing_m: float = 0.012
    translate_push_m: float = 0.10
    translate_step_m: float = 0.007
    turn_push_m: float = 0.05
    turn_step_m: float = 0.004
    min_lever_m: float = 0.025
    tap_m: float = 0.01
    tap_step_m: float = 0.0025
    goal_position_tol_m: float = 0.005
    goal_angle_tol_rad: float = math.radians(1.8)
    final_noise_m: float = 0.006
    final_noise_rad: float = math.radians(1.0)
    clearance_m: float = 0.006
    approach_m: float = 0.025
    retreat_m: float = 0.02
    travel_step_m: float = 0.012
    hand_noise_m: float = 0.001
    look_probability: float = 0.7
    look_steps: tuple[int, int] = (4, 13)
    max_pushes: int = 150
    ring_nodes: int = 16


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """z of the cross product of rows of 2-D vectors."""
    return a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]


@dataclass(frozen=True)
class _Stroke:
    travel: np.ndarray
    push: np.ndarray
    step_m: float


class OperatorExpert(WaypointExpert):
    """A person's translate–turn–tap strategy; same interface as :class:`PlannerExpert`."""

    name = "operator"

    def __init__(self, settings: OperatorStrategySettings | None = None) -> None:
        self.settings: OperatorStrategySettings = settings or OperatorStrategySettings()
        super().__init__()
        self._look = 0
        self.phases: list[str] = []
        self._last: np.ndarray | None = None

    def reset(self, model: QuasiStaticModel, goal: np.ndarray, home: np.ndarray,
              rng: np.random.Generator) -> None:
        """Start an episode: the operator's own idea of the goal, an empty plan."""
        super().reset(model, goal, home, rng)
        self._look = 0
        self.phases = []
        self._last = None

    def act(self, slider: np.ndarray, pusher: np.ndarray) -> np.ndarray | None:
        """The next pusher command."""
        pusher = np.asarray(pusher, float)
        if self._look > 0:
            self._look -= 1
            return pusher.copy()
        if not self._queue:
            if self._last is not None and not self._going_home \
                    and self.rng.random() < self.settings.look_probability:
                self._look = int(self.rng.integers(*self.settings.look_steps)) - 1
                self._last = None
                return pusher.copy()
            self._plan(np.asarray(slider, float), pusher)
        if not self._queue:
            return None
        point = self._queue.popleft()
        self._last = point
        return point + self.rng.normal(0.0, self.settings.hand_noise_m, 2)

    # -- planning ---------------------------------------------------------------------------
    def _done(self, slider: np.ndarray) -> bool:
        s = self.settings
        return (float(np.hypot(*(slider[:2] - self.goal[:2]))) <= s.goal_position_tol_m
                and abs(float(wrap_angle(slider[2] - self.goal[2]))) <= s.goal_angle_tol_rad)

    def _plan(self, slider: np.ndarray, pusher: np.ndarray) -> None:
        if self._going_home or self._gave_up:
            return
        if self._done(slider):
            self._go_home(slider, pusher)
            return
        if self.pushes >= self.settings.max_pushes:
            self._gave_up = True
            return
        roadmap = Roadmap(self.model, slider, self.settings.clearance_m, self.settings.ring_nodes)
        distance = float(np.hypot(*(slider[:2] - self.goal[:2])))
        phases = ["translate", "turn", "tap"] if distance > self.settings.translate_until_m \
            else ["turn", "tap"]
        for phase in phases:
            stroke = self._stroke(phase, slider, pusher, roadmap)
            if stroke is not None:
                self._queue_stroke(stroke, pusher)
                self.pushes += 1
                self.phases.append(phase)
                return
        self._gave_up = True

    def _candidates(self, phase: str, slider: np.ndarray,
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
        """(start points (B, 2), directions (B, 2), levers (B,), step) of a phase's pushes."""
        s = self.settings
        points, normals = self.model.shape.boundary_samples(s.contact_spacing_m)
        contact = to_world(slider, points)
        inward = -rotate(slider, normals)
        if phase == "translate":
            to_goal = self.goal[:2] - slider[:2]
            direction = np.broadcast_to(to_goal / max(float(np.linalg.norm(to_goal)), 1e-9),
                                        inward.shape).copy()
            keep = np.einsum("ij,ij->i", inward, direction) > 0.6
            step = s.translate_step_m
        else:
            direction = inward
            lever = np.abs(_cross(contact - slider[:2], inward))
            keep = lever >= s.min_lever_m if phase == "turn" else np.ones(len(contact), bool)
            step = s.turn_step_m if phase == "turn" else s.tap_step_m
        start = contact[keep] - direction[keep] * (self.model.pusher_radius + 0.002)
        lever = np.abs(_cross(contact[keep] - slider[:2], direction[keep]))
        return start, direction[keep], lever, step

    def _score(self, phase: str, poses: np.ndarray) -> np.ndarray:
        position = np.linalg.norm(poses[..., :2] - self.goal[:2], axis=-1) / POSITION_SCALE_M
        angle = np.abs(wrap_angle(poses[..., 2] - self.goal[2])) / ANGLE_SCALE_RAD
        if phase == "translate":
            return position + 0.2 * angle
        if phase == "turn":
            return angle + 0.5 * position
        return pose_cost(poses, self.goal)

    def _stroke(self, phase: str, slider: np.ndarray, pusher: np.ndarray,
                roadmap: Roadmap) -> _Stroke | None:
        s = self.settings
        start, direction, _, step = self._candidates(phase, slider)
        if len(start) == 0:
            return None
        length = {"translate": s.translate_push_m, "turn": s.turn_push_m, "tap": s.tap_m}[phase]
        if phase == "translate":
            length = min(length, float(np.hypot(*(self.goal[:2] - slider[:2]))) + 0.01)
        approach = start - direction * s.approach_m
        clear = roadmap.gap(approach) >= s.clearance_m
        start, direction, approach = start[clear], direction[clear], approach[clear]
        if len(start) == 0:
            return None
        n_steps = max(2, int(math.ceil(length / step)))
        offsets = np.arange(n_steps + 1)[None, :, None] * step
        paths = start[:, None] + offsets * direction[:, None]
        poses = self.model.rollout(np.tile(slider, (len(paths), 1)), paths)
        score = self._score(phase, poses)
        now = float(self._score(phase, slider[None])[0])
        score[:, :2] = np.inf
        order = np.argsort(score.ravel())
        tried: set[int] = set()
        for flat in order[:40]:
            b, t = divmod(int(flat), score.shape[1])
            if b in tried or score[b, t] >= now - 0.05:
                continue
            tried.add(b)
            travel = roadmap.path(pusher, approach[b])
            if travel is not None:
                return _Stroke(travel=travel, push=paths[b, : t + 1], step_m=step)
        return None

    def _queue_stroke(self, stroke: _Stroke, pusher: np.ndarray) -> None:
        s = self.settings
        self._queue.extend(stroke_waypoints(pusher, stroke.travel, stroke.push, stroke.step_m,
                                            s.travel_step_m, s.retreat_m))
