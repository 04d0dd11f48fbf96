"""The workspace bounds contain what the experts record, so a normalizer fixed by them never
has to extrapolate for generated demos."""

from __future__ import annotations

import math

import numpy as np
import pytest

from cotrainctl.experts.generate import generate_episode
from cotrainctl.sim.env import PushTEnv
from cotrainctl.sim.scenario import SHIFTS, load_scenario
from cotrainctl.sim.workspace import WORKSPACE_FIELDS, union_bounds, workspace_bounds

#: policies normalize every dimension of these fields; of ``slider_state`` only x, y (its
#: angle, not wrapped as the slider turns, is observed as cos θ, sin θ)
CHECKED_DIMS = {"state": 3, "target": 3, "action": 2, "slider_state": 2}


def _outside(scenario_name: str, expert: str, demos: int, seed: int) -> dict[str, float]:
    """Per field, how far (m or rad) the recorded values of ``demos`` demos leave the bounds."""
    scenario = load_scenario(scenario_name)
    bounds = workspace_bounds(scenario)
    env = PushTEnv(scenario, render=False)
    excess = dict.fromkeys(CHECKED_DIMS, 0.0)
    kept = 0
    for g in range(demos):
        arrays = generate_episode(scenario, expert, [seed, g], env=env)
        if arrays is None:
            continue
        kept += 1
        for key, dims in CHECKED_DIMS.items():
            values = arrays[key][:, :dims]
            low = np.asarray(bounds[key][0][:dims])
            high = np.asarray(bounds[key][1][:dims])
            excess[key] = max(excess[key], float(np.max(low - values)),
                              float(np.max(values - high)))
    assert kept >= demos // 2, f"only {kept} of {demos} {expert} demos in {scenario_name}"
    return excess


@pytest.mark.parametrize(("scenario", "expert", "demos"),
                         [("sim", "planner", 4), ("target", "teleop", 2)])
def test_generated_demos_lie_inside_the_workspace(scenario: str, expert: str,
                                                  demos: int) -> None:
    excess = _outside(scenario, expert, demos, seed=3)
    assert all(value <= 0.0 for value in excess.values()), excess


@pytest.mark.slow
@pytest.mark.parametrize(("scenario", "expert"),
                         [("sim", "planner"), ("target", "planner"), ("target", "teleop")])
def test_many_generated_demos_lie_inside_the_workspace(scenario: str, expert: str) -> None:
    excess = _outside(scenario, expert, 40, seed=11)
    assert all(value <= 0.0 for value in excess.values()), excess


def test_the_bounds_are_the_table_and_the_angle_range() -> None:
    bounds = workspace_bounds(load_scenario("target"))
    assert set(bounds) == set(WORKSPACE_FIELDS)
    assert bounds["action"] == ((0.187, -0.5), (0.987, 0.5))
    assert bounds["state"][0][2] <= -math.pi and bounds["state"][1][2] >= math.pi
    # every shift keeps the table: sim, target and every shifted scenario share the bounds
    assert workspace_bounds(load_scenario("sim")) == bounds
    for name, (_, _, levels) in SHIFTS.items():
        for level in levels:
            assert workspace_bounds(load_scenario("sim", {name: level})) == bounds, (name, level)


def test_shifted_goals_lie_inside_the_workspace() -> None:
    for level in SHIFTS["goal_y_offset"][2]:
        scenario = load_scenario("target", {"goal_y_offset": level})
        (low, high) = workspace_bounds(scenario)["target"]
        assert all(lo <= g <= hi for lo, g, hi in zip(low, scenario.goal, high, strict=True))


def test_union_bounds_spans_every_part() -> None:
    a = {"action": ((0.0, -1.0), (1.0, 0.0)), "state": ((0.0,), (1.0,))}
    b = {"action": ((-0.5, -0.5), (0.5, 2.0))}
    assert union_bounds([a, b]) == {"action": ((-0.5, -1.0), (1.0, 2.0))}
    with pytest.raises(ValueError, match="at least one"):
        union_bounds([])
    with pytest.raises(ValueError, match="different dimensions"):
        union_bounds([a, {"action": ((0.0,), (1.0,))}])
