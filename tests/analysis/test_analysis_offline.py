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


# -- intervals and the stand-still baseline -----------------------------------------------------
def _windowed(make_policy, alpha, mse, se, still=None, still_se=None, seed=0):
    """A policy of cell (10, 500) with its last-checkpoint action MSE, window SE and baseline."""
    policy = _with_mse(make_policy(10, 500, alpha, 30, seed=seed), curve={1000: 9.0, 2000: mse})
    policy.action_mse_se_curve = {1000: 1.0, 2000: se}
    if still is not None:
        policy.stand_still_mse_curve = {1000: still, 2000: still}
        policy.stand_still_mse_se_curve = {1000: still_se, 2000: still_se}
    return policy


@pytest.mark.parametrize(
    ("better", "verdict"),
    [
        (0.28, "tie"),  # Δ 0.02 < 2 · sqrt(0.01² + 0.01²) = 0.028
        (0.26, "best"),  # Δ 0.04 > 0.028
    ],
)
def test_one_seed_ranks_by_the_window_se(make_policy, better, verdict):
    policies = [_windowed(make_policy, 0.25, 0.30, 0.01), _windowed(make_policy, 0.5, better, 0.01)]
    (cell,) = offline_cells(policies, "action_mse")
    low = cell.points[1]
    assert (low.se, low.se_source, low.window_se) == (0.01, "windows", 0.01)
    assert cell.se_basis == "windows"
    assert cell.margin.se == pytest.approx(math.hypot(0.01, 0.01))
    assert cell.verdict == verdict
    assert (cell.best is low) is (verdict == "best")


def test_the_window_se_is_the_one_at_the_last_checkpoint(make_policy):
    policy = _windowed(make_policy, 0.5, 0.3, 0.02)
    value = last_checkpoint_value(policy, "action_mse")
    assert (value.step, value.value, value.se) == (2000, 0.3, 0.02)
    # without a curve the scalars recorded at the evaluated checkpoint stand in
    bare = _with_mse(make_policy(10, 500, 0.5, 30), scalar=0.4, best_checkpoint=800)
    bare.action_mse_se = 0.03
    assert last_checkpoint_value(bare, "action_mse").se == 0.03
    bare.action_mse_se = math.nan
    assert last_checkpoint_value(bare, "action_mse").se is None


def test_seed_spread_takes_precedence_over_window_se(make_policy):
    policies = [
        _windowed(make_policy, 0.25, 0.30, 0.001),
        _windowed(make_policy, 0.5, 0.20, 0.001, seed=0),
        _windowed(make_policy, 0.5, 0.36, 0.001, seed=1),
    ]
    (cell,) = offline_cells(policies, "action_mse")
    single, pair = cell.points
    assert pair.se_source == "seeds" and pair.se == pytest.approx(0.08)
    # the single seed shows its window SE but is ranked with the cell's seed spread
    assert single.se == 0.001 and cell.point_se(single) == pytest.approx(cell.seed_sd)
    assert cell.se_basis == "seeds" and cell.verdict == "tie"


def test_without_window_se_a_single_seed_stays_untested(make_policy):
    policies = [_windowed(make_policy, 0.25, 0.30, 0.01), _windowed(make_policy, 0.5, 0.1, 0.01)]
    policies[1].action_mse_se_curve = {}  # a policy without window SEs
    (cell,) = offline_cells(policies, "action_mse")
    assert math.isnan(cell.points[1].se) and cell.points[1].se_source is None
    assert cell.se_basis is None and cell.verdict == "untested"


def test_stand_still_flag(make_policy):
    policies = [
        # 0.30 ± 0.01 vs 0.31 ± 0.005: Δ 0.01 < 2 · 0.0112, no better than standing still
        _windowed(make_policy, 0.25, 0.30, 0.01, still=0.31, still_se=0.005),
        # 0.20 ± 0.01: Δ 0.11, clearly better
        _windowed(make_policy, 0.5, 0.20, 0.01, still=0.31, still_se=0.005),
        # worse than standing still
        _windowed(make_policy, 0.75, 0.40, 0.01, still=0.31, still_se=0.005),
    ]
    (cell,) = offline_cells(policies, "action_mse")
    flags = [p.no_better_than_still for p in cell.points]
    assert flags == [True, False, True]
    assert [p.alpha for p in cell.no_better_than_still] == [0.25, 0.75]
    assert cell.points[0].stand_still_margin.se == pytest.approx(math.hypot(0.01, 0.005))
    assert (cell.stand_still.mean, cell.stand_still.se) == (pytest.approx(0.31), 0.005)
    # the test loss has no stand-still baseline
    for policy in policies:
        policy.test_loss_curve = {2000: 0.1}
    (loss,) = offline_cells(policies, "test_loss")
    assert loss.stand_still is None and loss.no_better_than_still == ()


def test_policies_without_a_baseline_have_no_flag(make_policy):
    policies = [
        _with_mse(make_policy(10, 500, 0.25, 30), curve={5: 0.3}),
        _with_mse(make_policy(10, 500, 0.5, 30), curve={5: 0.2}),
    ]
    (cell,) = offline_cells(policies, "action_mse")
    assert cell.stand_still is None and cell.no_better_than_still == ()
    assert [p.no_better_than_still for p in cell.points] == [None, None]
    # a baseline but no SE anywhere: only values at or above it can be flagged
    for policy, still in zip(policies, (0.25, 0.25), strict=True):
        policy.stand_still_mse_curve = {5: still}
    (cell,) = offline_cells(policies, "action_mse")
    assert [p.no_better_than_still for p in cell.points] == [True, None]
