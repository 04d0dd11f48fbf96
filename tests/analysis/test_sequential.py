"""The sequential comparison of two success rates: the e-process is an e-variable under the
null, its anytime error is within its level (exactly, by dynamic programming over the counts,
and on simulated comparisons), "cannot be decided" is exact, and the test has power."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from scipy import stats

from cotrainctl.analysis.sequential import (
    FIRST,
    OPEN,
    SECOND,
    UNDECIDABLE,
    decide,
    level_per_test,
    log_evalue,
    log_reachable,
    simulate_comparisons,
)


def _expected_evalue(p_first: float, p_second: float, trials: int) -> float:
    """E[E_n] exactly: the sum over both counts' binomial distributions."""
    s = np.arange(trials + 1)
    weights = np.outer(stats.binom.pmf(s, trials, p_first), stats.binom.pmf(s, trials, p_second))
    values = np.exp(log_evalue(s[:, None], s[None, :], trials))
    return float((weights * values).sum())


def test_the_evalue_has_expectation_at_most_one_on_the_whole_null() -> None:
    grid = np.linspace(0.01, 0.99, 15)
    worst = max(_expected_evalue(a, b, n) for a, b in itertools.product(grid, grid) if a <= b
                for n in (1, 5, 20))
    assert worst <= 1 + 1e-9
    # and it grows under the alternative: the test has something to find
    assert _expected_evalue(0.7, 0.3, 20) > 10


def _exact_anytime_error(p_first: float, p_second: float, cap: int, level: float) -> float:
    """P(E_n ≥ 1/level for some n ≤ cap), looking after every pair: a dynamic programme over
    the counts (s_first, s_second), removing the paths that crossed."""
    alive = np.zeros((cap + 1, cap + 1))
    alive[0, 0] = 1.0
    crossed = 0.0
    for n in range(1, cap + 1):
        moved = np.zeros_like(alive)
        moved[1:, :] += alive[:-1, :] * p_first
        moved[:, :] += alive * (1 - p_first)
        alive = np.zeros_like(moved)
        alive[:, 1:] += moved[:, :-1] * p_second
        alive += moved * (1 - p_second)
        s = np.arange(n + 1)
        over = log_evalue(s[:, None], s[None, :], n) >= -math.log(level)
        crossed += alive[: n + 1, : n + 1][over].sum()
        alive[: n + 1, : n + 1][over] = 0.0
    return crossed


@pytest.mark.parametrize(("p_first", "p_second"), [(0.5, 0.5), (0.2, 0.2), (0.8, 0.8),
                                                   (0.4, 0.6)])
def test_the_anytime_error_under_continuous_looking_is_within_the_level(
        p_first: float, p_second: float) -> None:
    level = 0.025
    error = _exact_anytime_error(p_first, p_second, cap=60, level=level)
    assert error <= level
    # the bound is not vacuous here: a level of 0.5 (an e-value of 2) is crossed more often
    # than a fixed level would allow under repeated looks at equal rates
    if p_first == p_second == 0.5:
        assert _exact_anytime_error(0.5, 0.5, cap=60, level=0.5) > 0.05


def test_reachable_is_the_most_any_continuation_reaches() -> None:
    cap = 12
    for s_a, s_b, n in [(3, 4, 8), (8, 0, 8), (0, 8, 8), (4, 4, 8)]:
        best = -math.inf
        for path in itertools.product([(1, 0), (0, 1), (1, 1), (0, 0)], repeat=cap - n):
            a, b = s_a, s_b
            for k, (y_a, y_b) in enumerate(path):
                a, b = a + y_a, b + y_b
                best = max(best, float(log_evalue(a, b, n + k + 1)))
        assert float(log_reachable(s_a, s_b, n, cap)) == pytest.approx(best, abs=1e-9)


def test_the_verdicts() -> None:
    level = level_per_test(0.05, 2)
    assert level == 0.025 and level_per_test(0.05, 4) == pytest.approx(0.05 / 6)
    found = decide([40, 5, 20, 6], [5, 40, 20, 7], [48, 48, 47, 10], cap=48, level=level)
    assert list(found.verdict) == [FIRST, SECOND, UNDECIDABLE, OPEN]
    assert math.exp(found.log_e_first[0]) >= 1 / level > math.exp(found.log_e_second[0])
    # the open comparison can still be decided either way, the undecidable one neither way
    assert min(found.reachable_first[3], found.reachable_second[3]) >= -math.log(level)
    assert max(found.reachable_first[2], found.reachable_second[2]) < -math.log(level)
    with pytest.raises(ValueError, match="in \\[0, trials\\]"):
        log_evalue(5, 1, 4)
    with pytest.raises(ValueError, match="at least 2"):
        level_per_test(0.05, 1)


def _wrong(result, gap: float) -> float:
    """Declaring the worse better, or either better at equal rates."""
    return result.rate(SECOND) + (result.rate(FIRST) if gap == 0 else 0.0)


@pytest.mark.parametrize("gap", [0.0, 0.1])
def test_simulated_wrong_decisions_stay_below_the_stated_error(gap: float) -> None:
    rng = np.random.default_rng(2024 + int(gap * 100))
    p_second = rng.uniform(0.2, 0.8 - gap, 2000)
    error = 0.05
    result = simulate_comparisons(p_second + gap, p_second, rng, cap=48,
                                  looks=np.arange(1, 49), level=level_per_test(error, 2))
    assert _wrong(result, gap) <= error
    if gap == 0:
        # a budget mis-set to a level of 0.5 per test (an e-value of 2 decides) is caught by
        # the same check: it decides wrongly far more often than the stated error
        lax = simulate_comparisons(p_second, p_second, rng, cap=48, looks=np.arange(1, 49),
                                   level=0.5)
        assert _wrong(lax, 0.0) > error


def test_a_large_gap_is_found_early_at_paper_scale() -> None:
    rng = np.random.default_rng(7)
    p_second = rng.uniform(0.2, 0.5, 2000)
    result = simulate_comparisons(p_second + 0.3, p_second, rng, cap=200,
                                  looks=np.arange(25, 201, 25), level=level_per_test(0.05, 2))
    assert result.rate(FIRST) >= 0.95
    assert result.trials.mean() < 0.5 * 200
    assert result.rate(OPEN) + result.rate(SECOND) < 0.02
