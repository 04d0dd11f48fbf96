"""Success criteria, time limits and failure reasons of the paper's evaluation protocol.

Simulation: a trial succeeds when the slider is within 1.5 cm and 3.5° of the goal *and* the
pusher is back within 4 cm of its home position, checked continuously; the time limit is 75 s.
A trial that ends without success has one failure reason: ``off_table`` (the slider left the
table), ``missed_goal`` (at the time limit the slider is within twice the tolerance) or
``timeout``. Real world: 20 fixed initial conditions, judged by an operator, 90 s.

The simulated tolerances are the defaults of the environment's own checker
(:class:`cotrainctl.sim.success.SuccessLimits`); the functions here judge environments that report
poses but no verdict, and classify a trial the rollout stops at its own time limit.
"""

from __future__ import annotations

import math
from typing import Final, Literal

import numpy as np

from cotrainctl.sim.success import SuccessLimits

_SIM_LIMITS = SuccessLimits()
POSITION_TOLERANCE_M: Final = _SIM_LIMITS.position_tolerance_m
ANGLE_TOLERANCE_RAD: Final = _SIM_LIMITS.angle_tolerance_rad
PUSHER_HOME_TOLERANCE_M: Final = _SIM_LIMITS.home_tolerance_m
SIM_TIME_LIMIT_S: Final = _SIM_LIMITS.time_limit_s
REAL_TIME_LIMIT_S: Final = 90.0
#: a timed-out slider within this multiple of the tolerances "missed the goal"
MISSED_GOAL_FACTOR: Final = 2.0

FailureReason = Literal["timeout", "missed_goal", "off_table"]
FAILURE_REASONS: Final[tuple[str, ...]] = ("timeout", "missed_goal", "off_table")


def wrap_angle(angle_rad: float) -> float:
    """The angle mapped into (−π, π]."""
    wrapped = math.remainder(angle_rad, 2.0 * math.pi)
    return math.pi if wrapped == -math.pi else wrapped


def slider_errors(slider_pose: tuple[float, float, float] | list[float],
                  goal: tuple[float, float, float] | list[float]) -> tuple[float, float]:
    """Position error (m) and absolute angle error (rad) of a slider pose to the goal pose."""
    dx, dy = slider_pose[0] - goal[0], slider_pose[1] - goal[1]
    return math.hypot(dx, dy), abs(wrap_angle(slider_pose[2] - goal[2]))


def slider_at_goal(position_error_m: float, angle_error_rad: float, factor: float = 1.0) -> bool:
    """Whether the slider is within ``factor`` times the success tolerances."""
    return (position_error_m <= factor * POSITION_TOLERANCE_M
            and angle_error_rad <= factor * ANGLE_TOLERANCE_RAD)


def is_success(position_error_m: float, angle_error_rad: float, pusher_home_error_m: float) -> bool:
    """The simulation success test: slider at the goal and pusher back home."""
    return (slider_at_goal(position_error_m, angle_error_rad)
            and pusher_home_error_m <= PUSHER_HOME_TOLERANCE_M)


def timeout_reason(position_error_m: float, angle_error_rad: float) -> FailureReason:
    """The failure reason of a trial that ran out of time without success."""
    if slider_at_goal(position_error_m, angle_error_rad, MISSED_GOAL_FACTOR):
        return "missed_goal"
    return "timeout"


def normalized_error(position_error_m: float, angle_error_rad: float,
                     initial_position_error_m: float, initial_angle_error_rad: float) -> float:
    """The behaviour-curve value: slider error relative to its error at the start of the trial.

    Position and angle error are each divided by their initial value and averaged over the
    coordinates that started outside their tolerance (1.0 at the start, 0.0 at the goal). A
    coordinate that started inside its tolerance is scaled by the tolerance instead and only
    counts when both did, so the value stays finite and starts at 1.0 whenever there is work to do.
    """
    position_scale = max(initial_position_error_m, POSITION_TOLERANCE_M)
    angle_scale = max(initial_angle_error_rad, ANGLE_TOLERANCE_RAD)
    terms = [(position_error_m / position_scale, initial_position_error_m > POSITION_TOLERANCE_M),
             (angle_error_rad / angle_scale, initial_angle_error_rad > ANGLE_TOLERANCE_RAD)]
    counted = [value for value, started_outside in terms if started_outside]
    values = counted or [value for value, _ in terms]
    return sum(values) / len(values)


def demo_behaviour_curve(
    slider_states: np.ndarray, goals: np.ndarray, frame_hz: float, sample_hz: float = 1.0
) -> np.ndarray:
    """The behaviour curve of one demonstration, as the rollouts record theirs.

    Args:
        slider_states: (T, 3) slider poses (x, y, θ) of the episode's frames.
        goals: (T, 3) or (3,) goal poses.
        frame_hz: frames per second of the episode (the env's control rate).
        sample_hz: samples per second of the curve (the rollouts' ``behaviour_hz``).

    Returns:
        The normalized slider error (1.0 at the start, 0.0 at the goal) at t = 0, 1/sample_hz, …
        up to the episode's last frame.
    """
    states = np.asarray(slider_states, dtype=float)
    goal = np.broadcast_to(np.asarray(goals, dtype=float), states.shape)
    if states.ndim != 2 or states.shape[1] != 3 or not len(states):
        raise ValueError(f"slider_states must have shape (T, 3), got {states.shape}")
    if frame_hz <= 0 or sample_hz <= 0:
        raise ValueError(f"frame_hz and sample_hz must be > 0, got {frame_hz}, {sample_hz}")
    duration = (len(states) - 1) / frame_hz
    times = np.arange(0.0, duration + 1e-9, 1.0 / sample_hz)
    frames = np.minimum(np.round(times * frame_hz).astype(int), len(states) - 1)
    errors = [slider_errors(states[f].tolist(), goal[f].tolist()) for f in frames]
    first = errors[0]
    return np.array([normalized_error(p, a, *first) for p, a in errors])
