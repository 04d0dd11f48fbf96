import numpy as np
import pytest

from cotrainctl.experts.generate import (
    episode_initial_condition,
    generate_episode,
    make_expert,
    run_expert,
)
from cotrainctl.sim.env import PushTEnv
from cotrainctl.sim.initial_conditions import sample_initial_conditions
from cotrainctl.sim.success import evaluate_success


@pytest.fixture(scope="module")
def sim_env() -> PushTEnv:
    return PushTEnv("sim", image_size=32, render=False)


def test_planner_demos_reach_the_goal_in_the_sim_they_were_planned_in(sim_env) -> None:
    for k, ic in enumerate(sample_initial_conditions(11, 4)):
        rng = np.random.default_rng(k)
        _, outcome = run_expert(sim_env, make_expert("planner"), ic, rng)
        assert outcome.success, outcome
        verdict = evaluate_success(sim_env.slider_pose, sim_env.pusher_xy, sim_env.goal,
                                   sim_env.time_s, sim_env.limits)
        assert verdict.success and verdict.position_error_m <= 0.015
        assert outcome.steps < 750


def test_generate_episode_gives_dataset_arrays_and_is_reproducible(sim_env) -> None:
    env = PushTEnv("sim", image_size=24, render=True)
    first = generate_episode("sim", "planner", [0, 1], image_size=24, env=env)
    again = generate_episode("sim", "planner", [0, 1], image_size=24, env=env)
    assert first is not None
    n = len(first["action"])
    assert first["overhead_camera"].shape == (n, 24, 24, 3)
    assert first["wrist_camera"].dtype == np.uint8
    assert first["state"].shape == (n, 3) and first["slider_state"].shape == (n, 3)
    for key in first:
        np.testing.assert_array_equal(first[key], again[key])
    # the action is the next pusher position: the next frame's state
    np.testing.assert_allclose(first["action"][:-1], first["state"][1:, :2], atol=1e-9)


def test_unknown_expert_lists_the_choices() -> None:
    with pytest.raises(ValueError, match="unknown expert 'gamepad'; known: operator, planner, teleop"):
        make_expert("gamepad")


@pytest.mark.slow
def test_planner_success_rate_over_100_seeded_initial_conditions(sim_env) -> None:
    successes = 0
    for k, ic in enumerate(sample_initial_conditions(0, 100)):
        _, outcome = run_expert(sim_env, make_expert("planner"), ic, np.random.default_rng(k),
                                record=False)
        successes += outcome.success
    assert successes >= 95


def test_teleop_reaches_the_goal_on_target_physics_and_is_less_efficient() -> None:
    target = PushTEnv("target", render=False)
    sim = PushTEnv("sim", render=False)
    rng = np.random.default_rng([0, 7])
    ic = episode_initial_condition(target.scenario, rng)
    _, teleop = run_expert(target, make_expert("teleop"), ic, np.random.default_rng([0, 7]))
    _, planner = run_expert(sim, make_expert("planner"), ic, np.random.default_rng([0, 7]))
    assert teleop.success and planner.success
    assert teleop.steps > 1.3 * planner.steps
