"""Checkpoint selection: success rates with standard errors and Bayesian pruning.

Every checkpoint of a policy faces the same trials in rounds (default 50, 50, 100). After each
round a checkpoint is dropped when the posterior probability that its success rate beats the
current best's, P(p > p_best), falls below a threshold (0.05), with independent
Beta(s + 1, n − s + 1) posteriors (uniform prior, s successes in n trials). The probability is
computed exactly (a finite sum for integer Beta parameters), so decisions are deterministic.

Everything here is a pure function of counts.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy import special

from cotrainctl.rates import standard_error
from cotrainctl.settings.evaluation import DEFAULT_ROUNDS

DEFAULT_THRESHOLD = 0.05
#: slack below the threshold, so an exact tie at the threshold is kept despite rounding
_THRESHOLD_SLACK = 1e-12


@dataclass(frozen=True)
class CheckpointStats:
    """Successes out of trials for one checkpoint."""

    successes: int
    trials: int

    def __post_init__(self) -> None:
        if self.trials < 0 or not 0 <= self.successes <= self.trials:
            raise ValueError(f"successes must be in [0, trials]; got successes={self.successes}, "
                             f"trials={self.trials}")

    @property
    def rate(self) -> float:
        """The empirical success rate (0 with no trials)."""
        return self.successes / self.trials if self.trials else 0.0

    @property
    def se(self) -> float:
        """The standard error sqrt(p(1 − p)/n) of the rate (0 with no trials)."""
        return standard_error(self.successes, self.trials)


@dataclass(frozen=True)
class PruneDecision:
    """The outcome of one pruning step."""

    round_index: int
    best: str
    kept: list[str]
    dropped: list[str]
    #: P(p > p_best) of every checkpoint that took part
    prob_better: dict[str, float] = field(default_factory=dict)

    def to_json(self) -> dict[str, object]:
        """A JSON-ready dict of the decision."""
        return {"round": self.round_index, "best": self.best, "kept": list(self.kept),
                "dropped": list(self.dropped),
                "prob_better": {k: round(v, 6) for k, v in self.prob_better.items()}}



def round_boundaries(trials: int, rounds: Sequence[int] = DEFAULT_ROUNDS) -> list[int]:
    """Cumulative trial counts at the end of each round, ending exactly at ``trials``.

    The rounds are scaled to the number of trials asked for: 200 trials with (50, 50, 100) give
    [50, 100, 200]; 20 give [5, 10, 20]; 400 give [100, 200, 400]. Rounds that would be empty
    after scaling are merged into the next one.
    """
    if trials < 1:
        raise ValueError(f"trials must be >= 1, got {trials}")
    if not rounds or any(r < 1 for r in rounds):
        raise ValueError(f"rounds must be a non-empty list of positive ints, got {list(rounds)}")
    total = sum(rounds)
    cumulative = np.cumsum(rounds) / total
    boundaries: list[int] = []
    for fraction in cumulative:
        end = min(trials, max(1, round(fraction * trials)))
        if not boundaries or end > boundaries[-1]:
            boundaries.append(end)
    if boundaries[-1] != trials:
        boundaries.append(trials)
    return boundaries


def prob_greater(a: CheckpointStats, b: CheckpointStats) -> float:
    """P(p_a > p_b) for independent Beta(s + 1, n − s + 1) posteriors of two checkpoints.

    Exact for integer Beta parameters (a finite sum of Beta-function ratios, computed in log
    space), so the result does not depend on an integration grid or a random seed.
    """
    alpha_a, beta_a = a.successes + 1, a.trials - a.successes + 1
    alpha_b, beta_b = b.successes + 1, b.trials - b.successes + 1
    i = np.arange(alpha_a)
    log_terms = (special.betaln(alpha_b + i, beta_a + beta_b) - np.log(beta_a + i)
                 - special.betaln(1 + i, beta_a) - special.betaln(alpha_b, beta_b))
    value = float(np.exp(special.logsumexp(log_terms)))
    return min(1.0, max(0.0, value))


def best_checkpoint(results: Mapping[str, CheckpointStats]) -> str:
    """The checkpoint with the highest success rate; ties go to more trials, then the later name.

    Names that are integers (training steps) compare as integers.
    """
    if not results:
        raise ValueError("best_checkpoint needs at least one checkpoint, got none")
    return max(results, key=lambda name: (results[name].rate, results[name].trials,
                                          _name_order(name)))


def prune(results: Mapping[str, CheckpointStats], *, round_index: int = 0,
          threshold: float = DEFAULT_THRESHOLD) -> PruneDecision:
    """Drop the checkpoints with P(p > p_best) < ``threshold``; the best is always kept."""
    if not 0.0 < threshold < 1.0:
        raise ValueError(f"threshold must be in (0, 1), got {threshold}")
    best = best_checkpoint(results)
    prob_better = {name: (0.5 if name == best else prob_greater(results[name], results[best]))
                   for name in results}
    dropped = [name for name in results if name != best and prob_better[name] < threshold - _THRESHOLD_SLACK]
    kept = [name for name in results if name not in dropped]
    return PruneDecision(round_index=round_index, best=best, kept=kept, dropped=dropped,
                         prob_better=prob_better)


@dataclass(frozen=True)
class SweepOutcome:
    """A simulated evaluation sweep over checkpoints with known success rates."""

    kept_true_best: bool
    selected: int
    trials_used: int
    trials_without_pruning: int


def simulate_sweep(true_rates: Sequence[float], trials: int, rng: np.random.Generator, *,
                   rounds: Sequence[int] = DEFAULT_ROUNDS,
                   threshold: float = DEFAULT_THRESHOLD) -> SweepOutcome:
    """Run pruning on synthetic Bernoulli checkpoints; report whether the true best survived."""
    names = [str(i) for i in range(len(true_rates))]
    outcomes = {name: rng.random(trials) < rate for name, rate in zip(names, true_rates, strict=True)}
    active = list(names)
    done = dict.fromkeys(names, 0)
    boundaries = round_boundaries(trials, rounds)
    for index, end in enumerate(boundaries):
        for name in active:
            done[name] = end
        if index < len(boundaries) - 1:
            counts = {n: CheckpointStats(int(outcomes[n][:done[n]].sum()), done[n]) for n in active}
            active = prune(counts, round_index=index, threshold=threshold).kept
    counts = {n: CheckpointStats(int(outcomes[n][:done[n]].sum()), done[n]) for n in names}
    true_best = str(int(np.argmax(true_rates)))
    return SweepOutcome(kept_true_best=true_best in active,
                        selected=int(best_checkpoint({n: counts[n] for n in active})),
                        trials_used=sum(done.values()),
                        trials_without_pruning=trials * len(names))


def _name_order(name: str) -> tuple[int, int | str]:
    return (1, int(name)) if name.lstrip("-").isdigit() else (0, name)
