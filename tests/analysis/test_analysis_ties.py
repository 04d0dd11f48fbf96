"""The separation rule: a best is crowned only beyond 2 standard errors of the difference."""

from __future__ import annotations

import math

import pytest

from cotrainctl.analysis.alpha import alpha_cells
from cotrainctl.analysis.offline import offline_cells
from cotrainctl.analysis.results import PolicyResult
from cotrainctl.analysis.stats import (
    Difference,
    PlateauTest,
    plateau_verdict,
    rate_difference,
    rate_variance,
    trials_to_separate,
    weighting_se,
)
from cotrainctl.settings.coords import CellCoords


def _smoothed_se(successes: int, trials: int) -> float:
    rate = (successes + 1) / (trials + 2)
    return math.sqrt(rate * (1 - rate) / trials)


def test_rate_difference_uses_smoothed_standard_errors():
    difference = rate_difference(60, 100, 45, 100)
    assert difference.value == pytest.approx(0.15)
    assert difference.se == pytest.approx(math.hypot(_smoothed_se(60, 100), _smoothed_se(45, 100)))
    assert weighting_se(60, 100) == pytest.approx(_smoothed_se(60, 100))
    assert math.isnan(rate_difference(1, 0, 1, 10).value)


@pytest.mark.parametrize(
    ("best", "runner_up", "separated"),
    [
        ((60, 100), (45, 100), True),  # Δ 0.15 > 2 × 0.070
        ((55, 100), (45, 100), False),  # Δ 0.10 < 2 × 0.070
        ((5, 5), (0, 5), True),  # 0 % and 100 % are not exact, but 5 trials each suffice
        ((1, 1), (0, 1), False),  # one trial each decides nothing
        ((1, 100), (0, 100), False),  # the old rule starred any difference at all
    ],
)
def test_difference_is_separated_only_beyond_two_se(best, runner_up, separated):
    difference = rate_difference(*best, *runner_up)
    assert difference.positive is separated
    assert (difference.value > 2 * difference.se) is separated


def test_difference_directions_and_unknown_se():
    assert Difference(0.3, 0.1).positive and not Difference(0.3, 0.1).negative
    assert Difference(-0.3, 0.1).negative and Difference(-0.3, 0.1).separated
    assert not Difference(0.19, 0.1).separated
    assert not Difference(0.5, math.nan).known and not Difference(0.5, math.nan).separated


def test_trials_to_separate_is_where_the_interval_excludes_zero():
    variances = [rate_variance(50, 100), rate_variance(40, 100)]
    needed = trials_to_separate(variances, 0.10)
    assert needed == math.floor(4 * sum(variances) / 0.01) + 1
    assert 0.10 > 2 * math.sqrt(sum(variances) / needed)
    assert 0.10 <= 2 * math.sqrt(sum(variances) / (needed - 1))
    assert trials_to_separate(variances, 0.0) is None


def test_cell_with_difference_inside_two_se_is_a_tie(make_policy):
    (cell,) = alpha_cells(
        [make_policy(10, 500, 0.25, 45), make_policy(10, 500, 0.5, 55), make_policy(10, 500, 1, 20)]
    )
    assert cell.best.alpha == 0.5 and cell.runner_up.alpha == 0.25
    assert cell.margin.value == pytest.approx(0.10)
    assert cell.rankable and cell.verdict == "tie" and cell.ranked_best is None


def test_cell_with_difference_outside_two_se_has_a_best(make_policy):
    (cell,) = alpha_cells(
        [make_policy(10, 500, 0.25, 45), make_policy(10, 500, 0.5, 60), make_policy(10, 500, 1, 20)]
    )
    assert cell.verdict == "best" and cell.ranked_best.alpha == 0.5
    assert cell.margin.value > 2 * cell.margin.se


def test_pooling_seeds_can_decide_a_tie(make_policy):
    """The same rates from twice the trials (two seeds each) separate."""
    one_seed = [make_policy(10, 500, 0.25, 45), make_policy(10, 500, 0.5, 57)]
    (tied,) = alpha_cells(one_seed)
    two_seeds = one_seed + [
        make_policy(10, 500, 0.25, 45, seed=1),
        make_policy(10, 500, 0.5, 57, seed=1),
    ]
    (decided,) = alpha_cells(two_seeds)
    assert tied.verdict == "tie" and decided.verdict == "best"
    assert decided.best.pooled.n_trials == 200 and decided.best.pooled.n_seeds == 2


def _offline(index: int, alpha: float, value: float, seed: int = 0) -> PolicyResult:
    return PolicyResult(
        f"p{index}",
        f"e{index}",
        CellCoords(target_demos=10, sim_demos=500, alpha=alpha, seed=seed),
        n_trials=10,
        n_success=0,
        action_mse_curve={1000: value},
    )


def test_offline_best_needs_seeds_and_separation():
    single = [_offline(0, 0.25, 0.3), _offline(1, 0.5, 0.2)]
    (untested,) = offline_cells(single, "action_mse")
    assert untested.lowest.alpha == 0.5 and untested.verdict == "untested"
    assert untested.best is None
    # seeds 0.20/0.22 at α=0.5: SD 0.0141 pooled onto the single seed at α=0.25
    separated = [*single, _offline(2, 0.5, 0.22, seed=1)]
    (cell,) = offline_cells(separated, "action_mse")
    assert cell.seed_sd == pytest.approx(math.sqrt(0.0002))
    assert cell.point_se(cell.points[0]) == pytest.approx(cell.seed_sd)
    assert cell.verdict == "best" and cell.best.alpha == 0.5
    noisy = [*single, _offline(2, 0.5, 0.36, seed=1)]  # mean 0.28 ± 0.08 vs 0.3
    (tie,) = offline_cells(noisy, "action_mse")
    assert tie.lowest.alpha == 0.5 and tie.verdict == "tie" and tie.best is None


def _test(slope: float, slope_se: float) -> PlateauTest:
    return PlateauTest((500, 2000, 4000), slope, slope_se, slope / slope_se, 0.5, True, 0.05)


@pytest.mark.parametrize(
    ("slope", "slope_se", "verdict"),
    [
        (0.20, 0.05, "rising"),
        (-0.20, 0.05, "falling"),
        (0.01, 0.01, "plateau"),  # interval [-0.01, 0.03] below +0.05 per decade
        (0.01, 0.05, "undecided"),  # the old test called this a plateau (p ≥ 0.05)
    ],
)
def test_plateau_verdict_reads_the_two_se_interval(slope, slope_se, verdict):
    assert plateau_verdict(_test(slope, slope_se)) == verdict
