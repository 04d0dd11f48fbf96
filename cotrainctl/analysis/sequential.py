"""Anytime-valid sequential comparison of two success rates from paired trials.

Two policies a and b face the same sequence of evaluation trials; after n trials of each, a
has s_a successes and b has s_b. The question "is p_a > p_b?" is answered by a test whose
error bound holds however often it is looked at and whenever it stops.

**The e-process.** For one pair of trials (y_a, y_b) and an alternative (θ_a, θ_b) with
θ_a > θ_b, let m = (θ_a + θ_b)/2 and

    S(y_a, y_b) = θ_a^y_a (1 − θ_a)^(1 − y_a) θ_b^y_b (1 − θ_b)^(1 − y_b)
                  / (m^y_a (1 − m)^(1 − y_a) m^y_b (1 − m)^(1 − y_b)),

the likelihood of the alternative over that of its reverse-information projection onto the
null, the point (m, m) (Turner, Ly & Grünwald, "Generic e-variables for exact sequential
k-sample tests that allow for optional stopping", 2024; the safe test for 2 × 2 tables with one
trial per group and block). Under any (p_a, p_b) with p_a ≤ p_b, E[S] = 1 − u² ≤ 1 with
u = (p − m)(θ_a − m)/(m(1 − m)) at p_a = p_b = p, and E[S] only falls as p_a drops or p_b
rises, so S is an e-variable for the whole one-sided null H0: p_a ≤ p_b. The product of S over
the pairs is a nonnegative supermartingale under H0; the e-process is its mixture over a
uniform prior on a grid of alternatives θ_a > θ_b (:data:`GRID` midpoints per axis: a mixture
SPRT). It depends on the counts only:

    E_n = mean over (θ_a, θ_b) of (θ_a/m)^s_a ((1−θ_a)/(1−m))^(n−s_a)
                                   (θ_b/m)^s_b ((1−θ_b)/(1−m))^(n−s_b).

**The rule and its guarantee.** By Ville's inequality P(E_n ≥ 1/δ for some n) ≤ δ under H0,
so rejecting H0 the first time E_n ≥ 1/δ is a level-δ test at any stopping time. A comparison
of a and b runs both one-sided tests (p_a ≤ p_b and p_b ≤ p_a); it is *decided* for a (or b)
when that test rejects. It *cannot be decided* when neither test can reach 1/δ by the cap even
if every remaining pair went its most favourable way (a succeeds, b fails, for "a better"):
that pair's factor is the largest of the four for every alternative of the grid and is at least
1, so the e-value at counts (s_a + r, s_b, n + r) bounds every continuation of r pairs, at
the cap and at every look before it (:func:`log_reachable`).

A cell of K α compares its best with each of the K − 1 others; with δ = error / (2(K − 1))
per one-sided test (:func:`level_per_test`: Bonferroni over the K − 1 comparisons and their two
directions), the probability that a comparison ever declares the worse α better — or, at equal
rates, either better — is at most error / (K − 1), so the probability that any of the K − 1
comparisons of the truly best α goes wrong (in particular that it is stopped as worse) is at
most ``error``: the family-wise error per cell.

**Assumptions.** The pairs are independent across trials with fixed rates (the evaluation set's
initial conditions are drawn at random, independently of the policies), and within a pair the
two outcomes are independent or positively correlated: a shared initial condition that makes
both succeed or both fail lowers E[S] (S rises with y_a and falls with y_b), so the bound
holds, conservatively; a negative correlation within pairs would break it. The stream of an α
is one checkpoint's: where an evaluation picks its best of several checkpoints as it goes, the
picked stream is data-selected and the bound is not proven for it. The rates compared are the
policies' own success rates on the evaluation's distribution of initial conditions.

Everything here is a pure function of counts (numpy arrays broadcast).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cache

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import special

#: midpoints per axis of the grid of alternatives (θ_a, θ_b), θ_a > θ_b, of the mixture
GRID = 20
#: verdicts of :func:`decide`
OPEN, FIRST, SECOND, UNDECIDABLE = 0, 1, 2, 3


@cache
def _alternatives(grid: int = GRID) -> tuple[NDArray[np.float64], ...]:
    """Per component of the mixture: the log-ratios of the four outcomes and the log weight."""
    values = (np.arange(grid) + 0.5) / grid
    first, second = np.meshgrid(values, values, indexing="ij")
    keep = first > second
    a, b = first[keep], second[keep]
    m = (a + b) / 2
    log_weight = np.full(a.shape, -math.log(a.size))
    return (np.log(a / m), np.log((1 - a) / (1 - m)), np.log(b / m), np.log((1 - b) / (1 - m)),
            log_weight)


def log_evalue(successes_first: ArrayLike, successes_second: ArrayLike,
               trials: ArrayLike) -> NDArray[np.float64]:
    """log E_n against H0: p_first ≤ p_second after ``trials`` pairs (broadcast arrays)."""
    s_a = np.asarray(successes_first, dtype=float)[..., None]
    s_b = np.asarray(successes_second, dtype=float)[..., None]
    n = np.asarray(trials, dtype=float)[..., None]
    if np.any(s_a < 0) or np.any(s_b < 0) or np.any(s_a > n) or np.any(s_b > n):
        raise ValueError("successes must be in [0, trials]")
    win_a, lose_a, win_b, lose_b, log_weight = _alternatives()
    log_products = s_a * win_a + (n - s_a) * lose_a + s_b * win_b + (n - s_b) * lose_b
    return np.asarray(special.logsumexp(log_products + log_weight, axis=-1), dtype=float)


def log_reachable(successes_first: ArrayLike, successes_second: ArrayLike, trials: ArrayLike,
                  cap: ArrayLike) -> NDArray[np.float64]:
    """The largest log E against p_first ≤ p_second that any continuation to ``cap`` pairs can
    reach at any look: the e-value had every remaining pair gone (success, failure)."""
    remaining = np.asarray(cap) - np.asarray(trials)
    if np.any(remaining < 0):
        raise ValueError("trials must be <= cap")
    return log_evalue(np.asarray(successes_first) + remaining, successes_second, cap)


def level_per_test(error: float, n_alphas: int) -> float:
    """δ of each one-sided test: ``error`` split over the K − 1 comparisons of a cell's best
    with the other α and their two directions."""
    if not 0 < error < 1:
        raise ValueError(f"error must be in (0, 1), got {error}")
    if n_alphas < 2:
        raise ValueError(f"a comparison needs at least 2 α, got {n_alphas}")
    return error / (2 * (n_alphas - 1))


@dataclass(frozen=True)
class Decisions:
    """:func:`decide` on arrays: the log e-values, what they can still reach, the verdicts."""

    log_e_first: NDArray[np.float64]
    log_e_second: NDArray[np.float64]
    reachable_first: NDArray[np.float64]
    reachable_second: NDArray[np.float64]
    verdict: NDArray[np.int64]


def decide(successes_first: ArrayLike, successes_second: ArrayLike, trials: ArrayLike, *,
           cap: int, level: float) -> Decisions:
    """Both one-sided tests at level ``level`` after ``trials`` pairs of at most ``cap``.

    ``verdict``: :data:`FIRST` (p_first > p_second: E ≥ 1/level), :data:`SECOND`,
    :data:`UNDECIDABLE` (neither test can reach 1/level by the cap) or :data:`OPEN`.
    """
    if not 0 < level < 1:
        raise ValueError(f"level must be in (0, 1), got {level}")
    threshold = -math.log(level)
    e_first = log_evalue(successes_first, successes_second, trials)
    e_second = log_evalue(successes_second, successes_first, trials)
    reach_first = log_reachable(successes_first, successes_second, trials, cap)
    reach_second = log_reachable(successes_second, successes_first, trials, cap)
    verdict = np.full(e_first.shape, OPEN, dtype=np.int64)
    verdict[(reach_first < threshold) & (reach_second < threshold)] = UNDECIDABLE
    verdict[e_second >= threshold] = SECOND
    verdict[(e_first >= threshold) & (e_first >= e_second)] = FIRST
    return Decisions(e_first, e_second, reach_first, reach_second, verdict)


@dataclass(frozen=True)
class SimulatedComparisons:
    """Comparisons of simulated pairs of policies: each one's verdict and the trials it used."""

    verdict: NDArray[np.int64]
    trials: NDArray[np.int64]

    def rate(self, verdict: int) -> float:
        """The fraction of comparisons that ended with ``verdict``."""
        return float(np.mean(self.verdict == verdict))


def simulate_comparisons(p_first: ArrayLike, p_second: ArrayLike, rng: np.random.Generator, *,
                         cap: int, looks: ArrayLike, level: float,
                         chunk: int = 250) -> SimulatedComparisons:
    """Run the rule on Bernoulli pairs with known rates, one comparison per element.

    Each comparison looks after the cumulative trial counts ``looks`` (the last is ``cap``)
    and stops at the first look where it is decided or undecidable (at the cap a comparison
    not decided is undecidable). The trials are drawn independently within each pair.
    """
    p_a, p_b = np.broadcast_arrays(np.asarray(p_first, float), np.asarray(p_second, float))
    points = np.unique(np.append(np.asarray(looks, dtype=np.int64), cap))
    if points[0] < 1 or points[-1] > cap:
        raise ValueError(f"looks must be in [1, cap = {cap}]")
    verdicts, used = [], []
    for start in range(0, p_a.size, chunk):
        rows = slice(start, start + chunk)
        a, b = p_a.ravel()[rows, None], p_b.ravel()[rows, None]
        s_a = np.cumsum(rng.random((a.shape[0], cap)) < a, axis=1)[:, points - 1]
        s_b = np.cumsum(rng.random((b.shape[0], cap)) < b, axis=1)[:, points - 1]
        found = decide(s_a, s_b, points[None, :], cap=cap, level=level).verdict
        stops = found != OPEN
        first = np.where(stops.any(axis=1), stops.argmax(axis=1), len(points) - 1)
        verdicts.append(found[np.arange(len(first)), first])
        used.append(points[first])
    return SimulatedComparisons(np.concatenate(verdicts), np.concatenate(used))
