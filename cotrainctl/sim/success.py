"""Success as the paper's simulation evaluation defines it, with failure reasons.

A trial succeeds when the slider is within 1.5 cm and 3.5° of the goal and the pusher is back
within 4 cm of home; this is checked at every step. It fails when the slider leaves the table
(``off_table``), or when time runs out: ``missed_goal`` if the slider ended within twice the
tolerances (a near miss), ``timeout`` otherwise.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from cotrainctl.sim.quasi_static import wrap_angle
from cotrainctl.sim.scenario import Scenario

FAILURE_REASONS: tuple[str, ...] = ("timeout", "missed_goal", "off_table")


@dataclass(frozen=True)
class SuccessLimits:
    """Tolerances, time limit, home and table bounds of one environment."""

    position_tolerance_m: float = 0.015
    angle_tolerance_rad: float = math.radians(3.5)
    home_tolerance_m: float = 0.04
    time_limit_s: float = 75.0
    pusher_home: tuple[float, float] = (0.587, 0.15)
    table_center: tuple[float, float] = (0.587, 0.0)
    table_size: tuple[float, float] = (0.8, 1.0)

    @classmethod
    def from_scenario(cls, scenario: Scenario) -> SuccessLimits:
        task = scenario.task
        return cls(position_tolerance_m=task.position_tolerance_m,
                   angle_tolerance_rad=task.angle_tolerance_rad,
                   home_tolerance_m=task.home_tolerance_m, time_limit_s=task.time_limit_s,
                   pusher_home=task.pusher_home, table_center=task.table_center,
                   table_size=task.table_size)


@dataclass(frozen=True)
class SuccessResult:
    """The verdict at one instant."""

    success: bool
    done: bool
    failure_reason: str | None
    position_error_m: float
    angle_error_rad: float
    home_error_m: float


def pose_errors(slider_pose: np.ndarray, goal: np.ndarray) -> tuple[float, float]:
    """(position error in m, absolute wrapped angle error in rad) of a slider pose."""
    slider_pose, goal = np.asarray(slider_pose, float), np.asarray(goal, float)
    position = float(np.hypot(*(slider_pose[:2] - goal[:2])))
    angle = float(abs(wrap_angle(slider_pose[2] - goal[2])))
    return position, angle


def on_table(slider_pose: np.ndarray, limits: SuccessLimits) -> bool:
    """Whether the slider's centre is above the table."""
    half = np.asarray(limits.table_size) / 2
    offset = np.abs(np.asarray(slider_pose[:2], float) - np.asarray(limits.table_center))
    return bool(np.all(offset <= half))


def evaluate_success(slider_pose: np.ndarray, pusher_xy: np.ndarray, goal: np.ndarray,
                     time_s: float, limits: SuccessLimits) -> SuccessResult:
    """Judge one instant of a trial.

    Args:
        slider_pose: (3,) slider x, y, θ.
        pusher_xy: (2,) pusher centre.
        goal: (3,) goal slider pose.
        time_s: time since the start of the trial.
        limits: tolerances and bounds.

    Returns:
        The verdict; ``done`` is True on success or on a failure.
    """
    position, angle = pose_errors(slider_pose, goal)
    home = float(np.hypot(*(np.asarray(pusher_xy, float) - np.asarray(limits.pusher_home))))
    at_goal = position <= limits.position_tolerance_m and angle <= limits.angle_tolerance_rad
    if at_goal and home <= limits.home_tolerance_m:
        return SuccessResult(True, True, None, position, angle, home)
    if not on_table(slider_pose, limits):
        return SuccessResult(False, True, "off_table", position, angle, home)
    if time_s >= limits.time_limit_s - 1e-9:
        near = (position <= 2 * limits.position_tolerance_m
                and angle <= 2 * limits.angle_tolerance_rad)
        return SuccessResult(False, True, "missed_goal" if near else "timeout", position, angle,
                             home)
    return SuccessResult(False, False, None, position, angle, home)
