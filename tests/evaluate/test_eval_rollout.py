"""Rollouts against a kinematic pushing world: outcomes, failure reasons, vectorized == sequential."""

from __future__ import annotations

import numpy as np
import pytest
from eval_toy_env import GOAL, HOME, ToyEnvFactory, push_to_goal_waypoints

from cotrainctl.evaluate.protocol import RolloutConfig
from cotrainctl.evaluate.rollout import RolloutEngine, TrialRunner, TrialSpec, run_trials
from cotrainctl.evaluate.scripted import (
    HoldPolicy,
    ReplayPolicy,
    WaypointPolicy,
    push_through_waypoints,
)

INITIAL_CONDITIONS = [(0.45, -0.05, 0.0), (0.70, -0.12, 0.0), (0.55, -0.20, 0.0),
                      (0.66, 0.02, 0.0)]


def goal_policy(ics=INITIAL_CONDITIONS) -> WaypointPolicy:
    waypoints = {i: push_to_goal_waypoints(ic[:2]) for i, ic in enumerate(ics)}
    return WaypointPolicy(waypoints, start_xy=HOME, speed_m_s=0.15)


def specs(ics=INITIAL_CONDITIONS) -> list[TrialSpec]:
    return [TrialSpec(i, ic) for i, ic in enumerate(ics)]


def test_scripted_push_to_goal_succeeds() -> None:
    results = run_trials(goal_policy(), ToyEnvFactory(), specs(), RolloutConfig(time_limit_s=30))
    assert [r.success for r in results] == [True] * len(INITIAL_CONDITIONS)
    for r in results:
        assert r.failure_reason is None
        assert r.position_error_m <= 0.015
        assert r.duration_s < 30
        assert r.behaviour[0] == pytest.approx(1.0, abs=0.05)
        assert len(r.behaviour) == int(r.duration_s) + 1


def test_hold_policy_times_out_at_the_limit() -> None:
    results = run_trials(HoldPolicy(), ToyEnvFactory(), specs()[:2], RolloutConfig(time_limit_s=4))
    for r in results:
        assert not r.success
        assert r.failure_reason == "timeout"
        assert r.duration_s == pytest.approx(4.0)
        assert r.steps == 40
        # 1 Hz from t = 0 to t = 4; the slider never moves, so the curve stays at its start
        assert r.behaviour == pytest.approx([1.0] * 5, abs=1e-9)


def test_hold_near_goal_is_missed_goal() -> None:
    near = [(GOAL[0] + 0.02, GOAL[1], 0.0)]
    [result] = run_trials(HoldPolicy(), ToyEnvFactory(), specs(near), RolloutConfig(time_limit_s=2))
    assert result.failure_reason == "missed_goal"


def test_push_off_the_table_fails_with_that_reason() -> None:
    waypoints = {i: push_through_waypoints(ic[:2], (1.0, 0.0), distance_m=0.6)
                 for i, ic in enumerate(INITIAL_CONDITIONS)}
    policy = WaypointPolicy(waypoints, start_xy=HOME, speed_m_s=0.15)
    results = run_trials(policy, ToyEnvFactory(), specs(), RolloutConfig(time_limit_s=60))
    assert [r.failure_reason for r in results] == ["off_table"] * len(INITIAL_CONDITIONS)
    assert all(r.duration_s < 60 for r in results)


def test_receding_horizon_executes_from_the_newest_observation() -> None:
    plan = np.stack([np.full(2, 0.5 + 0.001 * k) for k in range(40)])
    env = ToyEnvFactory()()
    runner = TrialRunner(env, RolloutConfig(time_limit_s=100), n_obs_steps=2)
    policy = ReplayPolicy({0: plan})
    obs = runner.start(TrialSpec(0, (0.45, -0.2, 0.0)))
    assert obs["state"].shape == (2, 3)
    np.testing.assert_array_equal(obs["state"][0], obs["state"][1])  # padded history
    policy.assign_rows([0], [0])
    chunk = policy.predict_action({k: v[None] for k, v in obs.items()})[0]
    np.testing.assert_allclose(chunk[1:9], plan[:8])


def test_vectorized_matches_sequential() -> None:
    config = RolloutConfig(time_limit_s=25)
    factory = ToyEnvFactory(action_noise=0.002)
    ics = INITIAL_CONDITIONS + [(0.5, -0.25, 0.0), (0.62, -0.06, 0.0)]
    sequential = run_trials(goal_policy(ics), factory, specs(ics), config, n_envs=1)
    vectorized = run_trials(goal_policy(ics), factory, specs(ics), config, n_envs=2)
    assert [r.outcome() for r in vectorized] == [r.outcome() for r in sequential]
    for a, b in zip(sequential, vectorized, strict=True):
        assert a.position_error_m == b.position_error_m
        assert a.behaviour == b.behaviour


def test_engine_reports_each_result_and_reuses_envs() -> None:
    seen = []
    with RolloutEngine(ToyEnvFactory(), RolloutConfig(time_limit_s=2), n_envs=1) as engine:
        engine.run(HoldPolicy(), specs()[:2], on_result=seen.append)
        engine.run(HoldPolicy(), specs()[2:], on_result=seen.append)
    assert sorted(r.trial for r in seen) == [0, 1, 2, 3]


def test_video_frames_only_for_chosen_trials() -> None:
    config = RolloutConfig(time_limit_s=1, video_trials=frozenset({1}))
    results = run_trials(HoldPolicy(), ToyEnvFactory(), specs()[:2], config)
    assert results[0].frames == []
    assert len(results[1].frames) == 10  # one per step
    assert results[1].frames[0].overhead.shape == (32, 32, 3)
    assert results[1].frames[-1].pusher_xy == pytest.approx(HOME)


def test_a_failing_worker_surfaces_its_traceback_and_stops_the_others() -> None:
    from eval_toy_env import FailingEnvFactory

    from cotrainctl.evaluate.rollout import RolloutWorkerError

    engine = RolloutEngine(FailingEnvFactory(), RolloutConfig(time_limit_s=5), n_envs=2)
    processes = [slot._process for slot in engine._slots]
    with pytest.raises(RolloutWorkerError, match="simulated solver failure"):
        with engine:
            engine.run(HoldPolicy(), specs()[:2])
    assert all(not p.is_alive() for p in processes)


def test_inputs_are_checked() -> None:
    with pytest.raises(ValueError, match="n_envs"):
        RolloutEngine(ToyEnvFactory(), RolloutConfig(), n_envs=0)
    with pytest.raises(ValueError, match="time_limit_s"):
        RolloutConfig(time_limit_s=0)
    with RolloutEngine(ToyEnvFactory(), RolloutConfig(), n_obs_steps=2) as engine:
        with pytest.raises(ValueError, match="n_obs_steps is 3"):
            engine.run(HoldPolicy(n_obs_steps=3), specs()[:1])
