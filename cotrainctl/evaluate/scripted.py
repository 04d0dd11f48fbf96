"""Scripted controllers with known behaviour, behind the same :class:`Policy` protocol.

They check the evaluation itself: a replayed plan that reaches the goal must count as a
success, holding still must time out, and pushing the slider off the table must fail with that
reason. They are deterministic and ignore the sampling generator.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

PREDICTION_HORIZON = 16


class _ScriptedPolicy:
    """Shared shape of the scripted controllers: horizons and batch bookkeeping."""

    def __init__(self, n_obs_steps: int = 2, n_action_steps: int = 8,
                 horizon: int = PREDICTION_HORIZON) -> None:
        if horizon < n_obs_steps - 1 + n_action_steps:
            raise ValueError(f"horizon must be >= n_obs_steps - 1 + n_action_steps = "
                             f"{n_obs_steps - 1 + n_action_steps}, got {horizon}")
        self.n_obs_steps = n_obs_steps
        self.n_action_steps = n_action_steps
        self.horizon = horizon
        self._trials: list[int] = []
        self._steps: list[int] = []

    def assign_rows(self, trials: Sequence[int], steps: Sequence[int]) -> None:
        """Remember which trial and step each row of the next batch belongs to."""
        self._trials, self._steps = list(trials), list(steps)


class HoldPolicy(_ScriptedPolicy):
    """Keeps the pusher where it is: never touches the slider, so every trial times out."""

    def predict_action(self, obs: Mapping[str, np.ndarray], *, cfg_weight: float | None = None,
                       generator: Any = None) -> np.ndarray:
        """The pusher's current x, y repeated over the horizon."""
        current = np.asarray(obs["state"], dtype=np.float64)[:, -1, :2]
        return np.repeat(current[:, None, :], self.horizon, axis=1)


class ReplayPolicy(_ScriptedPolicy):
    """Replays a fixed action sequence per trial (e.g. the planner's plan), open loop.

    ``plans`` maps a trial index to its (T, 2) actions; after the last action it holds the last.
    """

    def __init__(self, plans: Mapping[int, np.ndarray], **horizons: int) -> None:
        super().__init__(**horizons)
        self.plans = {int(k): np.asarray(v, dtype=np.float64).reshape(-1, 2)
                      for k, v in plans.items()}
        for trial, plan in self.plans.items():
            if len(plan) == 0:
                raise ValueError(f"plans[{trial}] is empty; a plan needs at least one action")

    def predict_action(self, obs: Mapping[str, np.ndarray], *, cfg_weight: float | None = None,
                       generator: Any = None) -> np.ndarray:
        """The next actions of each row's plan, aligned so execution starts at the next action."""
        batch = len(np.asarray(obs["state"]))
        if len(self._trials) != batch:
            raise ValueError(f"ReplayPolicy needs assign_rows() for each batch; got "
                             f"{len(self._trials)} rows for a batch of {batch}")
        first = self.n_obs_steps - 1
        out = np.empty((batch, self.horizon, 2))
        for row, (trial, step) in enumerate(zip(self._trials, self._steps, strict=True)):
            if trial not in self.plans:
                raise ValueError(f"ReplayPolicy has no plan for trial {trial}; "
                                 f"plans cover {sorted(self.plans)}")
            plan = self.plans[trial]
            index = np.clip(step - first + np.arange(self.horizon), 0, len(plan) - 1)
            out[row] = plan[index]
        return out


class WaypointPolicy(ReplayPolicy):
    """Moves the pusher through waypoints per trial at a fixed speed (a plan built on the fly)."""

    def __init__(self, waypoints: Mapping[int, Sequence[Sequence[float]]], *, start_xy:
                 Sequence[float], speed_m_s: float = 0.1, control_hz: float = 10.0,
                 **horizons: int) -> None:
        if speed_m_s <= 0 or control_hz <= 0:
            raise ValueError(f"speed_m_s and control_hz must be > 0, got {speed_m_s}, "
                             f"{control_hz}")
        plans = {trial: waypoint_plan([start_xy, *points], speed_m_s / control_hz)
                 for trial, points in waypoints.items()}
        super().__init__(plans, **horizons)


def waypoint_plan(points: Sequence[Sequence[float]], step_m: float) -> np.ndarray:
    """Straight segments through ``points``, sampled every ``step_m`` metres; (T, 2)."""
    path = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    samples = [path[:1]]
    for a, b in zip(path[:-1], path[1:], strict=True):
        n = max(1, int(np.ceil(np.linalg.norm(b - a) / step_m)))
        samples.append(a + (b - a) * (np.arange(1, n + 1)[:, None] / n))
    return np.concatenate(samples)


def push_through_waypoints(slider_xy: Sequence[float], direction: Sequence[float], *,
                           distance_m: float, standoff_m: float = 0.12,
                           clearance_m: float = 0.25) -> list[list[float]]:
    """Waypoints that go around to behind the slider and push it ``distance_m`` along ``direction``.

    The pusher first moves sideways by ``clearance_m`` so that it does not touch the slider on
    its way, then to ``standoff_m`` behind the slider's centre, then straight through.
    """
    unit = np.asarray(direction, dtype=np.float64)
    norm = np.linalg.norm(unit)
    if norm == 0:
        raise ValueError("direction must be a non-zero 2-vector")
    unit = unit / norm
    side = np.array([-unit[1], unit[0]])
    centre = np.asarray(slider_xy, dtype=np.float64)
    behind = centre - standoff_m * unit
    return [list(behind + clearance_m * side), list(behind), list(centre + distance_m * unit)]


def sweep_off_table_waypoints(slider_xy: Sequence[float], *, beyond_x_m: float,
                              lane_offsets_m: Sequence[float] = (0.0, 0.05, -0.05, 0.1, -0.1),
                              approach_m: float = 0.22, return_lane_m: float = 0.4,
                              ) -> list[list[float]]:
    """Waypoints that sweep the table in +x through the slider until it is pushed off the edge.

    A single point push slips off a rotating slider, so the pusher makes passes along lanes
    around the slider's starting y, each from ``approach_m`` before the slider to
    ``beyond_x_m``, and returns along a lane ``return_lane_m`` to the side so that it never
    pushes the slider back.
    """
    x, y = float(slider_xy[0]), float(slider_xy[1])
    back_y = y + return_lane_m
    points: list[list[float]] = [[x - approach_m, back_y]]
    for offset in lane_offsets_m:
        points += [[x - approach_m, y + offset], [beyond_x_m, y + offset], [beyond_x_m, back_y],
                   [x - approach_m, back_y]]
    return points
