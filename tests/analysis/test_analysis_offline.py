"""Offline metrics per cell: last-checkpoint values, seeds averaged, baselines and the ratio."""

import math

import pytest

from cotrainctl.analysis.alpha import alpha_cells
from cotrainctl.analysis.offline import last_checkpoint_value, offline_cells


def _with_mse(policy, curve=None, scalar=None, best_checkpoint=None):
    policy.action_mse_curve = dict(curve or {})
    policy.action_mse = scalar
    policy.best_checkpoint = best_checkpoint
    return policy


def test_last_checkpoint_is_the_largest_step_not_the_chosen_one(make_policy):
    policy = _with_mse(
        make_policy(10, 500, 0.5, 30),
        curve={3000: 0.2, 1000: 0.5, 2000: 0.1},
        scalar=0.1,
        best_checkpoint=2000,
    )
    value = last_checkpoint_value(policy, "action_mse")
    assert (value.step, value.value, value.from_curve) == (3000, 0.2, True)


def test_last_checkpoint_falls_back_to_the_recorded_value(make_policy):
    policy = _with_mse(make_policy(10, 500, 0.5, 30), scalar=0.3, best_checkpoint=800)
    value = last_checkpoint_value(policy, "action_mse")
    assert (value.step, value.value, value.from_curve) == (800, 0.3, False)
    assert last_checkpoint_value(make_policy(10, 500, 0.5, 30), "test_loss") is None
    diverged = _with_mse(make_policy(10, 500, 0.5, 30), curve={100: 0.3, 200: math.nan})
    assert last_checkpoint_value(diverged, "action_mse") is None
    with pytest.raises(ValueError, match="metric must be one of"):
        last_checkpoint_value(policy, "success")


def test_seeds_are_averaged_and_a_policy_evaluated_twice_counts_once(make_policy):
    seed0 = _with_mse(make_policy(10, 500, 0.5, 30, seed=0), curve={1: 0.9, 2: 0.3})
    again = _with_mse(make_policy(10, 500, 0.5, 5, real=True), curve={1: 0.9, 2: 0.3})
    again.policy_id = seed0.policy_id  # the same policy, evaluated in the real world too
    seed1 = _with_mse(make_policy(10, 500, 0.5, 40, seed=1), curve={1: 0.8, 2: 0.2})
    target = _with_mse(make_policy(10, 500, 1.0, 10), curve={1: 0.4, 2: 0.5})
    (cell,) = offline_cells([seed0, again, seed1, target], "action_mse")
    half = next(p for p in cell.points if p.alpha == 0.5)
    assert len(half.values) == 2
    assert half.mean == pytest.approx(0.25)
    assert half.se == pytest.approx(0.05)  # std([0.3, 0.2], ddof=1) / sqrt(2)
    assert cell.best is half and cell.best_cotrained is half
    assert cell.target_only.mean == pytest.approx(0.5)
    assert cell.ratio == pytest.approx(0.5)


def test_target_only_baseline_from_a_policy_without_sim_data(make_policy):
    policies = [
        _with_mse(make_policy(10, 500, 0.5, 30), curve={5: 0.3}),
        _with_mse(make_policy(10, None, 1.0, 10), curve={5: 0.6}),
        _with_mse(make_policy(10, 500, 0.5, 30, strategy="onehot"), curve={5: 0.9}),
    ]
    vanilla, onehot = offline_cells(policies, "action_mse")
    assert vanilla.config == "vanilla" and vanilla.ratio == pytest.approx(0.5)
    # one-hot has no target-only policy of its own: the vanilla one stands in
    assert onehot.config == "one_hot" and onehot.ratio == pytest.approx(1.5)


def test_no_baseline_no_ratio_and_ties_have_no_best(make_policy):
    policies = [
        _with_mse(make_policy(10, 500, 0.25, 30), curve={5: 0.3}),
        _with_mse(make_policy(10, 500, 0.5, 30), curve={5: 0.3}),
    ]
    (cell,) = offline_cells(policies, "action_mse")
    assert cell.target_only is None and math.isnan(cell.ratio)
    assert cell.best is None
    assert cell.best_cotrained.alpha == 0.25


def test_unevaluated_policies_still_have_offline_metrics(make_policy):
    policy = _with_mse(make_policy(10, 500, 0.5, 0, n_trials=0), curve={5: 0.3})
    assert alpha_cells([policy]) == []
    (cell,) = offline_cells([policy], "action_mse")
    assert cell.points[0].mean == pytest.approx(0.3)
