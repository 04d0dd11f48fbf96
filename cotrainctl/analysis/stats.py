"""Statistics on success rates: standard errors, plateau tests, equivalent target data."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy import stats as scipy_stats

from cotrainctl.rates import smoothed_rate, weighting_se  # noqa: F401  (the analyses' names)
from cotrainctl.rates import standard_error as _standard_error


def standard_error(n_success: int, n_trials: int) -> float:
    """Standard error sqrt(p(1-p)/n) of a success rate p = n_success / n_trials.

    Args:
        n_success: Successful trials.
        n_trials: All trials; NaN is returned when it is 0.

    Returns:
        The standard error (:func:`cotrainctl.rates.standard_error`, the one definition,
        with NaN for no trials).
    """
    return _standard_error(n_success, n_trials, no_trials=math.nan)


@dataclass(frozen=True)
class PlateauTest:
    """Weighted least-squares slope of success vs log10 |D_S| over the last sizes.

    Attributes:
        sizes: The |D_S| values used.
        slope: Change of the success rate per decade of |D_S|.
        slope_se: Standard error of the slope.
        z: slope / slope_se.
        p_value: Two-sided p-value of the slope being 0.
        plateau: True when the slope is not distinguishable from 0 at the test's level.
        level: Significance level of the test.
    """

    sizes: tuple[int, ...]
    slope: float
    slope_se: float
    z: float
    p_value: float
    plateau: bool
    level: float


def plateau_test(
    sizes: Sequence[int],
    n_success: Sequence[int],
    n_trials: Sequence[int],
    last: int = 3,
    level: float = 0.05,
) -> PlateauTest:
    """Test whether success stops growing with |D_S| over the ``last`` largest sizes.

    Fits success = a + b·log10(|D_S|) by weighted least squares with weights 1/SE² (the
    binomial variance of each point is known, so the slope's SE is sqrt((XᵀWX)⁻¹) and the
    test is a z-test). The curve has plateaued when b is not distinguishable from 0
    (two-sided p ≥ ``level``). Few trials make every slope look flat: read ``slope_se``.

    Args:
        sizes: |D_S| per point (any order).
        n_success: Successes per point.
        n_trials: Trials per point.
        last: How many of the largest sizes to fit (at least 2).
        level: Significance level.

    Returns:
        The test's result.
    """
    if not len(sizes) == len(n_success) == len(n_trials):
        raise ValueError(
            f"sizes, n_success and n_trials must have the same length, got "
            f"{len(sizes)}, {len(n_success)}, {len(n_trials)}"
        )
    if last < 2:
        raise ValueError(f"last must be >= 2, got {last}")
    if len(sizes) < 2:
        raise ValueError(f"plateau_test needs at least 2 sizes, got {len(sizes)}")
    order = np.argsort(np.asarray(sizes))[-last:]
    x = np.log10(np.asarray(sizes, dtype=float)[order])
    successes = np.asarray(n_success)[order]
    trials = np.asarray(n_trials)[order]
    y = successes / np.maximum(trials, 1)
    se = np.array([weighting_se(int(s), int(n)) for s, n in zip(successes, trials, strict=True)])
    design = np.column_stack([np.ones_like(x), x])
    weights = 1.0 / se**2
    normal = design.T @ (design * weights[:, None])
    coef = np.linalg.solve(normal, design.T @ (weights * y))
    slope_se = float(math.sqrt(np.linalg.inv(normal)[1, 1]))
    slope = float(coef[1])
    z = slope / slope_se
    p_value = float(2.0 * scipy_stats.norm.sf(abs(z)))
    return PlateauTest(
        sizes=tuple(int(s) for s in np.asarray(sizes)[order]),
        slope=slope,
        slope_se=slope_se,
        z=float(z),
        p_value=p_value,
        plateau=p_value >= level,
        level=level,
    )


@dataclass(frozen=True)
class EquivalentData:
    """How many target demos a target-only policy would need to reach a given success rate.

    Attributes:
        target_demos: |D_T| of the cotrained policy.
        success: The success rate to match.
        equivalent_target_demos: Interpolated |D_T| of a target-only policy with that success.
        multiplier: equivalent_target_demos / target_demos.
        bound: ``"exact"`` when interpolated; ``"lower"`` when the success exceeds every
            target-only point (the multiplier is at least the value given); ``"upper"`` when it
            is below every point (at most the value given).
    """

    target_demos: int
    success: float
    equivalent_target_demos: float
    multiplier: float
    bound: str


def equivalent_target_data(
    target_only_demos: Sequence[int],
    target_only_success: Sequence[float],
    target_demos: int,
    success: float,
) -> EquivalentData:
    """Invert the target-only curve (success vs log |D_T|) at ``success``.

    The curve is made non-decreasing first (running maximum over increasing |D_T|), then
    interpolated linearly in log |D_T|; flat stretches resolve to their smallest |D_T|.

    Args:
        target_only_demos: |D_T| of the target-only policies.
        target_only_success: Their success rates.
        target_demos: |D_T| of the cotrained policy being compared.
        success: Its success rate.

    Returns:
        The equivalent amount of target data and the multiplier over ``target_demos``.
    """
    if len(target_only_demos) != len(target_only_success) or not target_only_demos:
        raise ValueError(
            "target_only_demos and target_only_success must be non-empty and of equal length, "
            f"got {len(target_only_demos)} and {len(target_only_success)}"
        )
    if target_demos <= 0:
        raise ValueError(f"target_demos must be > 0, got {target_demos}")
    order = np.argsort(np.asarray(target_only_demos))
    demos = np.asarray(target_only_demos, dtype=float)[order]
    if demos[0] <= 0:
        raise ValueError(f"target_only_demos must be > 0, got {demos[0]:g}")
    curve = np.maximum.accumulate(np.asarray(target_only_success, dtype=float)[order])
    if success > curve[-1]:
        equivalent, bound = float(demos[-1]), "lower"
    elif success <= curve[0]:
        equivalent, bound = float(demos[0]), "upper" if success < curve[0] else "exact"
    else:
        upper = int(np.searchsorted(curve, success, side="left"))
        lower = upper - 1
        x0, x1 = np.log(demos[lower]), np.log(demos[upper])
        y0, y1 = curve[lower], curve[upper]
        equivalent = float(np.exp(x0 + (success - y0) / (y1 - y0) * (x1 - x0)))
        bound = "exact"
    return EquivalentData(
        target_demos=int(target_demos),
        success=float(success),
        equivalent_target_demos=equivalent,
        multiplier=equivalent / target_demos,
        bound=bound,
    )


def equivalent_multiplier_interval(
    target_only_demos: Sequence[int],
    target_only_successes: Sequence[int],
    target_only_trials: Sequence[int],
    target_demos: int,
    n_success: int,
    n_trials: int,
    n_bootstrap: int = 1000,
    seed: int = 0,
    level: float = 0.95,
) -> tuple[float, float]:
    """A bootstrap interval of the equivalent-target-data multiplier.

    Every success count (the target-only curve's and the cotrained policy's) is redrawn from
    a binomial with its smoothed rate p̃ = (s + 1)/(n + 2) and its trials, and the multiplier
    of :func:`equivalent_target_data` is recomputed; the interval holds the central ``level``
    of the draws. A draw in which the cotrained policy beats every target-only size bounds the
    multiplier from below only: it counts with that bound for the interval's lower end and as
    unbounded (``inf``) for its upper end, so an interval ending at ``inf`` says the target-only
    curve does not reach far enough to bound it.

    Returns:
        (low, high); (nan, nan) without trials.
    """
    trials = np.asarray(target_only_trials, dtype=int)
    if not n_trials or not len(trials) or (trials <= 0).any():
        return math.nan, math.nan
    rng = np.random.default_rng(seed)
    base_p = np.array([smoothed_rate(s, n) for s, n in zip(target_only_successes, trials,
                                                           strict=True)])
    policy_p = smoothed_rate(n_success, n_trials)
    at_least = np.empty(n_bootstrap)  # a beyond-the-curve draw as its lower bound
    at_most = np.empty(n_bootstrap)  # ... and as unbounded
    base = rng.binomial(trials, base_p, size=(n_bootstrap, len(trials))) / trials
    policy = rng.binomial(n_trials, policy_p, size=n_bootstrap) / n_trials
    for k in range(n_bootstrap):
        found = equivalent_target_data(list(target_only_demos), list(base[k]), target_demos,
                                       float(policy[k]))
        at_least[k] = found.multiplier
        at_most[k] = math.inf if found.bound == "lower" else found.multiplier
    tail = (1.0 - level) / 2.0 * 100.0
    low = np.percentile(at_least, tail, method="lower")
    high = np.percentile(at_most, 100.0 - tail, method="higher")  # actual draws: inf stays inf
    return float(low), float(high)


def two_proportion_z(s1: int, n1: int, s2: int, n2: int) -> tuple[float, float]:
    """z statistic and two-sided p-value of p1 − p2 (unpooled SE); (nan, nan) without data."""
    if n1 == 0 or n2 == 0:
        return math.nan, math.nan
    p1, p2 = s1 / n1, s2 / n2
    se = math.sqrt(p1 * (1 - p1) / n1 + p2 * (1 - p2) / n2)
    if se == 0:
        return (0.0, 1.0) if p1 == p2 else (math.copysign(math.inf, p1 - p2), 0.0)
    z = (p1 - p2) / se
    return z, float(2.0 * scipy_stats.norm.sf(abs(z)))


#: A best (α, configuration, …) is crowned only when it beats the runner-up by more than this
#: many standard errors of the difference; otherwise the two are a "tie within SE".
SEPARATION_FACTOR = 2.0
#: The largest rise of the success rate per decade of |D_S| that still counts as a plateau.
PLATEAU_MAX_RISE = 0.05


def difference_se(first_se: float, second_se: float) -> float:
    """Standard error sqrt(se₁² + se₂²) of the difference of two independent estimates."""
    return math.sqrt(first_se**2 + second_se**2)


@dataclass(frozen=True)
class Difference:
    """A difference of two estimates with its standard error.

    Attributes:
        value: first − second.
        se: Standard error of the difference (NaN when unknown).
        factor: How many SEs the difference must exceed to count as separated.
    """

    value: float
    se: float
    factor: float = SEPARATION_FACTOR

    @property
    def known(self) -> bool:
        """True when both the difference and its SE are finite numbers."""
        return math.isfinite(self.value) and math.isfinite(self.se)

    @property
    def positive(self) -> bool:
        """True when first > second by more than ``factor`` × SE."""
        return self.known and self.value > self.factor * self.se

    @property
    def negative(self) -> bool:
        """True when first < second by more than ``factor`` × SE."""
        return self.known and self.value < -self.factor * self.se

    @property
    def separated(self) -> bool:
        """True when the difference is outside ± ``factor`` × SE."""
        return self.positive or self.negative


def rate_variance(n_success: int, n_trials: int) -> float:
    """p̃(1 − p̃) with p̃ = (s + 1)/(n + 2): the per-trial variance used by the separation rule."""
    smoothed = smoothed_rate(n_success, n_trials)
    return smoothed * (1.0 - smoothed)


def rate_difference(
    first_success: int, first_trials: int, second_success: int, second_trials: int
) -> Difference:
    """p₁ − p₂ of two success rates and its SE, from the smoothed rates p̃ = (s + 1)/(n + 2).

    The smoothed SE (as in the plateau test's weights) keeps a 0/20 or 20/20 rate from
    counting as exact, so two rates from a handful of trials are never separated by a zero SE.
    NaN without trials on either side.
    """
    if not first_trials or not second_trials:
        return Difference(math.nan, math.nan)
    value = first_success / first_trials - second_success / second_trials
    se = difference_se(
        weighting_se(first_success, first_trials), weighting_se(second_success, second_trials)
    )
    return Difference(value, se)


def trials_to_separate(
    variances: Sequence[float], difference: float, factor: float = SEPARATION_FACTOR
) -> int | None:
    """Trials per rate at which ``factor`` · sqrt(Σ vᵢ / n) falls below ``|difference|``.

    This is the number of trials per policy at which the observed difference would exclude 0
    at ``factor`` standard errors, if the rates stayed as observed.

    Args:
        variances: The per-trial variance p(1 − p) of each rate the difference combines.
        difference: The observed difference.
        factor: Standard errors the difference must exceed.

    Returns:
        The trials per rate, or None when the difference is 0 (no number of trials decides it).
    """
    if not math.isfinite(difference) or difference == 0:
        return None
    return int(math.floor(factor**2 * sum(variances) / difference**2)) + 1


def plateau_verdict(
    test: PlateauTest, max_rise: float = PLATEAU_MAX_RISE, factor: float = SEPARATION_FACTOR
) -> str:
    """Read a plateau test without crowning noise.

    With the interval slope ± ``factor`` × SE: ``"rising"`` when it lies above 0, ``"falling"``
    when below 0, ``"plateau"`` when its upper end is below ``max_rise`` (success grows by less
    than ``max_rise`` per decade of |D_S|), else ``"undecided"`` (the SE is too large to tell).

    Args:
        test: The plateau test.
        max_rise: The largest rise per decade that counts as a plateau.
        factor: Standard errors of the interval.

    Returns:
        One of ``"rising"``, ``"falling"``, ``"plateau"``, ``"undecided"``.
    """
    low = test.slope - factor * test.slope_se
    high = test.slope + factor * test.slope_se
    if low > 0:
        return "rising"
    if high < 0:
        return "falling"
    if high < max_rise:
        return "plateau"
    return "undecided"
