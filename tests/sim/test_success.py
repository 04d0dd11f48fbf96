import math

import numpy as np
import pytest

from cotrainctl.sim.success import SuccessLimits, evaluate_success

GOAL = np.array([0.587, -0.0355, 0.0])
HOME = np.array([0.587, 0.15])
LIMITS = SuccessLimits()


def test_success_needs_pose_and_pusher_home() -> None:
    close = GOAL + [0.01, 0.0, math.radians(3.0)]
    assert evaluate_success(close, HOME + [0.0, 0.03], GOAL, 10.0, LIMITS).success
    away = evaluate_success(close, HOME + [0.0, 0.05], GOAL, 10.0, LIMITS)
    assert not away.success and not away.done


def test_tolerances_are_the_papers() -> None:
    assert not evaluate_success(GOAL + [0.016, 0, 0], HOME, GOAL, 1.0, LIMITS).success
    assert not evaluate_success(GOAL + [0, 0, math.radians(3.6)], HOME, GOAL, 1.0,
                                LIMITS).success


def test_angle_error_wraps_around() -> None:
    result = evaluate_success(GOAL + [0, 0, 2 * math.pi - 0.01], HOME, GOAL, 1.0, LIMITS)
    assert result.angle_error_rad == pytest.approx(0.01, abs=1e-9)
    assert result.success


def test_failure_reasons() -> None:
    near = evaluate_success(GOAL + [0.025, 0, 0], HOME, GOAL, 75.0, LIMITS)
    assert near.done and near.failure_reason == "missed_goal"
    far = evaluate_success(GOAL + [0.1, 0, 1.0], HOME, GOAL, 75.0, LIMITS)
    assert far.failure_reason == "timeout"
    off = evaluate_success(np.array([2.0, 0.0, 0.0]), HOME, GOAL, 3.0, LIMITS)
    assert off.done and off.failure_reason == "off_table"
    running = evaluate_success(GOAL + [0.1, 0, 0], HOME, GOAL, 3.0, LIMITS)
    assert not running.done and running.failure_reason is None
