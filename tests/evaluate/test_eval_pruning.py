"""Checkpoint pruning: exact posterior comparisons, round schedules, simulated sweeps."""

from __future__ import annotations

import numpy as np
import pytest

from cotrainctl.evaluate.pruning import (
    CheckpointStats,
    best_checkpoint,
    prob_greater,
    prune,
    round_boundaries,
    simulate_sweep,
    standard_error,
)


def test_prob_greater_matches_monte_carlo() -> None:
    rng = np.random.default_rng(0)
    for a, b in [((20, 50), (30, 50)), ((140, 200), (45, 50)), ((0, 0), (3, 7)), ((9, 10), (1, 10))]:
        x = rng.beta(a[0] + 1, a[1] - a[0] + 1, 400_000)
        y = rng.beta(b[0] + 1, b[1] - b[0] + 1, 400_000)
        assert prob_greater(CheckpointStats(*a), CheckpointStats(*b)) == pytest.approx(
            float((x > y).mean()), abs=0.004)


def test_prob_greater_closed_forms() -> None:
    # Beta(1, 3) vs Beta(3, 1): 1/20; Beta(1, 4) vs Beta(4, 1): 1/70; equal counts: 1/2
    assert prob_greater(CheckpointStats(0, 2), CheckpointStats(2, 2)) == pytest.approx(1 / 20)
    assert prob_greater(CheckpointStats(0, 3), CheckpointStats(3, 3)) == pytest.approx(1 / 70)
    assert prob_greater(CheckpointStats(7, 20), CheckpointStats(7, 20)) == pytest.approx(0.5)


def test_round_boundaries_scale_to_the_trials_asked() -> None:
    assert round_boundaries(200) == [50, 100, 200]
    assert round_boundaries(20) == [5, 10, 20]
    assert round_boundaries(400) == [100, 200, 400]
    assert round_boundaries(3) == [1, 2, 3]
    assert round_boundaries(1) == [1]
    assert round_boundaries(10, [5]) == [10]
    with pytest.raises(ValueError, match="rounds"):
        round_boundaries(10, [5, 0])
    with pytest.raises(ValueError, match="trials"):
        round_boundaries(0)


def test_prune_drops_only_clearly_worse_checkpoints() -> None:
    counts = {"1000": CheckpointStats(10, 50), "2000": CheckpointStats(30, 50),
              "3000": CheckpointStats(27, 50), "4000": CheckpointStats(31, 50)}
    decision = prune(counts, round_index=0)
    assert decision.best == "4000"
    assert decision.dropped == ["1000"]
    assert decision.kept == ["2000", "3000", "4000"]
    assert decision.prob_better["1000"] < 1e-4 and decision.prob_better["3000"] > 0.05


def test_best_checkpoint_and_standard_error() -> None:
    counts = {"100": CheckpointStats(5, 10), "200": CheckpointStats(5, 10),
              "300": CheckpointStats(4, 10)}
    assert best_checkpoint(counts) == "200"  # tie → the later step
    assert counts["200"].se == pytest.approx(np.sqrt(0.25 / 10))
    assert standard_error(0, 0) == 0.0
    with pytest.raises(ValueError, match="successes"):
        CheckpointStats(6, 5)


@pytest.mark.parametrize("true_rates", [
    [0.2, 0.45, 0.6, 0.75],
    [0.5, 0.55, 0.62, 0.7, 0.8],
    [0.05, 0.1, 0.15, 0.3],
    [0.6, 0.85, 0.9, 0.7],
])
def test_pruning_keeps_the_true_best_in_95_percent_of_sweeps(true_rates) -> None:
    rng = np.random.default_rng(1234)
    sweeps = [simulate_sweep(true_rates, 200, rng) for _ in range(300)]
    kept = np.mean([s.kept_true_best for s in sweeps])
    assert kept >= 0.95
    # and it saves trials against evaluating every checkpoint 200 times
    assert np.mean([s.trials_used for s in sweeps]) < 0.9 * sweeps[0].trials_without_pruning
