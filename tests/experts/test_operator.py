"""The ``operator`` expert: a strategy of its own (translate, turn, tap, look)."""

from __future__ import annotations

import numpy as np

from cotrainctl.analysis.action_gap import action_gap
from cotrainctl.experts import EXPERTS
from cotrainctl.experts.action_gap import demos
from cotrainctl.experts.generate import episode_initial_condition, make_expert, run_expert
from cotrainctl.sim.env import PushTEnv
from cotrainctl.sim.scenario import load_scenario


def test_operator_is_an_expert_that_pushes_with_its_own_phases() -> None:
    assert "operator" in EXPERTS
    scenario = load_scenario("sim")
    env = PushTEnv(scenario, render=False)
    accepted, phases = 0, []
    for g in range(4):
        rng = np.random.default_rng([11, g])
        ic = episode_initial_condition(scenario, rng)
        expert = make_expert("operator")
        arrays, outcome = run_expert(env, expert, ic, rng)
        accepted += arrays is not None
        phases.append(expert.phases)
        if arrays is not None:
            assert outcome.success and len(arrays["action"]) == outcome.steps
    assert accepted >= 3
    # far from the goal it translates first, then turns; taps only ever after a turn
    assert all(p[0] == "translate" for p in phases if p)
    assert any("turn" in p for p in phases)


def test_operator_actions_are_further_from_the_planner_than_the_planner_is() -> None:
    env = PushTEnv(load_scenario("sim"), render=False)
    planner_a, planner_b = demos("planner", env, 4, 0), demos("planner", env, 4, 1)
    operator = demos("operator", env, 4, 2)
    floor = action_gap(planner_a.episodes, planner_b.episodes)
    gap = action_gap(planner_a.episodes, operator.episodes)
    assert gap.energy_m > 1.5 * floor.energy_m
    assert gap.speed_w1_m_s > 2 * floor.speed_w1_m_s
    assert gap.still_share[1] > 0.03 and gap.still_share[0] < 0.01  # it stops to look
    assert 0.0 <= operator.rejection_rate < 0.5


def test_datagen_runs_the_operator_and_reports_its_rejections(tmp_path) -> None:
    import json

    from cotrainctl.data.episodes import EpisodeDataset
    from cotrainctl.tasks.execute import run_inline

    params = {"env": "sim", "expert": "operator", "seed": 2, "image_size": 16, "shard": 0,
              "shard_size": 2, "images": False}
    art = run_inline("datagen", params, tmp_path, task_id="op")
    stats = json.loads((art / "stats.json").read_text())
    assert stats["expert"] == "operator" and stats["episodes"] == 2
    assert stats["planned"] == 2 + stats["rejected"]
    assert EpisodeDataset.open(art / "episodes.zarr").attrs["expert"] == "operator"
