"""The ``teleop`` expert: a model of a human operator driving the target simulator.

The paper's target data came from people with a gamepad. This operator model keeps what makes
such data different from the planner's: the operator

* sees the slider late (reaction delay) and imprecisely (perception noise);
* picks pushes by eye: a coarse set of contact points, pushes along the normal only, short
  pushes, and little regard for travel distance;
* moves the pusher slower and with a speed limit, with correlated hand noise on every command;
* hesitates: pauses before most pushes and, now and then, in the middle of a motion.

The result reaches the goal (failures are rejected like the planner's) but takes clearly longer
and travels further, which is the action gap of the paper's Table I.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from cotrainctl.experts.planner import PlannerExpert, PlannerSettings
from cotrainctl.sim.quasi_static import QuasiStaticModel


def _operator_planning() -> PlannerSettings:
    return PlannerSettings(push_step_m=0.005, fine_push_step_m=0.0025, travel_step_m=0.009,
                           max_push_m=0.06, contact_spacing_m=0.02, push_angles_rad=(0.0,),
                           goal_position_tol_m=0.005, goal_angle_tol_rad=math.radians(1.8),
                           clearance_m=0.008, approach_m=0.03, retreat_m=0.025,
                           travel_weight=1.0, max_pushes=120)


@dataclass(frozen=True)
class OperatorSettings:
    """Human factors of the operator model."""

    planning: PlannerSettings = field(default_factory=_operator_planning)
    reaction_delay_steps: int = 3
    position_noise_m: float = 0.002
    angle_noise_rad: float = math.radians(1.0)
    hand_noise_m: float = 0.0015
    hand_noise_correlation: float = 0.8
    pause_before_push_probability: float = 0.6
    pause_before_push_steps: tuple[int, int] = (3, 15)
    pause_during_motion_probability: float = 0.02
    pause_during_motion_steps: tuple[int, int] = (2, 8)


class TeleopExpert:
    """Human-like operator; same interface as :class:`PlannerExpert`."""

    name = "teleop"

    def __init__(self, settings: OperatorSettings | None = None) -> None:
        self.settings = settings or OperatorSettings()
        self._planner = PlannerExpert(self.settings.planning)
        self._seen: deque[np.ndarray] = deque()
        self._pause = 0
        self._hand = np.zeros(2)
        self._last_command: np.ndarray | None = None
        self._paused_for_plan = False

    @property
    def gave_up(self) -> bool:
        return self._planner.gave_up

    @property
    def pushes(self) -> int:
        return self._planner.pushes

    def reset(self, model: QuasiStaticModel, goal: np.ndarray, home: np.ndarray,
              rng: np.random.Generator) -> None:
        """Start an episode."""
        self._planner.reset(model, goal, home, rng)
        self.rng = rng
        self._seen.clear()
        self._pause = 0
        self._hand = np.zeros(2)
        self._last_command = None
        self._paused_for_plan = False

    def act(self, slider: np.ndarray, pusher: np.ndarray) -> np.ndarray | None:
        """The operator's next pusher command."""
        s = self.settings
        noisy = np.asarray(slider, float) + np.concatenate([
            self.rng.normal(0, s.position_noise_m, 2), self.rng.normal(0, s.angle_noise_rad, 1)])
        self._seen.append(noisy)
        perceived = self._seen[0]
        if len(self._seen) > s.reaction_delay_steps:
            self._seen.popleft()
        pusher = np.asarray(pusher, float)
        if self._pause > 0:
            self._pause -= 1
            return self._hold(pusher)
        if self._planner.idle and not self._planner.going_home:
            if (self._last_command is not None and not self._paused_for_plan
                    and self.rng.random() < s.pause_before_push_probability):
                self._paused_for_plan = True
                self._pause = int(self.rng.integers(*s.pause_before_push_steps))
                return self._hold(pusher)
        elif self.rng.random() < s.pause_during_motion_probability:
            self._pause = int(self.rng.integers(*s.pause_during_motion_steps))
            return self._hold(pusher)
        waypoint = self._planner.act(perceived, pusher)
        if waypoint is None:
            return None
        self._paused_for_plan = False
        a = s.hand_noise_correlation
        self._hand = a * self._hand + math.sqrt(1 - a * a) * self.rng.normal(0, s.hand_noise_m, 2)
        command = waypoint + self._hand
        self._last_command = command
        return command

    def _hold(self, pusher: np.ndarray) -> np.ndarray:
        command = pusher if self._last_command is None else self._last_command
        return np.asarray(command, float).copy()
