"""Success rates: the standard error and the smoothed rate, in one place every package may use.

A neutral module (it imports no cotrainctl package): evaluation's pruning, the analyses, the
trackers and the dashboard all quote success ± SE, and must quote the same numbers.
"""

from __future__ import annotations

import math


def standard_error(successes: int, trials: int, *, no_trials: float = 0.0) -> float:
    """sqrt(p(1 − p)/n) with p = successes/trials; ``no_trials`` (0) for no trials.

    The one definition of a success rate's standard error (``analysis.stats.standard_error``
    is this one with NaN for no trials).

    Raises:
        ValueError: for counts that no trials give (successes outside [0, trials]).
    """
    if trials < 0 or not 0 <= successes <= trials:
        raise ValueError(
            f"n_success must be in [0, n_trials] and n_trials >= 0, got "
            f"n_success={successes}, n_trials={trials}"
        )
    if trials == 0:
        return no_trials
    p = successes / trials
    return math.sqrt(p * (1.0 - p) / trials)


def smoothed_rate(n_success: int, n_trials: int) -> float:
    """The Laplace-smoothed success rate p̃ = (s + 1) / (n + 2) (0.5 without trials)."""
    return (n_success + 1.0) / (n_trials + 2.0)


def weighting_se(n_success: int, n_trials: int) -> float:
    """A standard error that is never 0, for weighting: uses p̃ = (s + 1) / (n + 2).

    A rate of 0/200 or 200/200 has SE 0 and would get infinite weight in a weighted fit; the
    Laplace-smoothed rate keeps its weight large but finite.
    """
    p = smoothed_rate(n_success, n_trials)
    return math.sqrt(p * (1.0 - p) / max(n_trials, 1))
