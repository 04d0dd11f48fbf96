"""The settings of sweeps that spend less: promoting α between training rungs, stopping
evaluations early, and searching α instead of a grid (docs/adaptive.md)."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from cotrainctl.settings.common import MAX_SEED, Settings

MAX_FACTOR = 1000.0  # the adaptive eta and margin
MAX_SEARCH_TRIALS = 1_000  # α search trials (each one trains a policy)


class PromotionSettings(Settings):
    """Which α go on after a training rung: the recipe's ``sweep.adaptive`` rule and the
    ``select`` gate's params."""

    keep: Literal["eta", "can_be_best"] = Field(
        "eta", description="eta: keep the best 1/eta of the α at each rung; can_be_best: keep "
                           "every α within `margin` standard errors of the best signal.")
    eta: float = Field(1.5, gt=1, le=MAX_FACTOR, allow_inf_nan=False,
                       description="Reduction factor of the eta rule: the best "
                                   "⌈n/eta⌉ of the ranked α go on.")
    margin: float = Field(2.0, gt=0, le=MAX_FACTOR, allow_inf_nan=False,
                          description="Standard errors of the can_be_best rule.")
    signal: Literal["action_mse", "test_loss"] = Field(
        "action_mse", description="Rank signal (lower is better) on the cell's test windows "
                                  "(action_mse in m², test_loss on the normalizer every α of "
                                  "the cell shares); α = 0 and 1 are always kept.")


class StoppingSettings(Settings):
    """When an α's evaluation stops before its trials run out: the recipe's
    ``sweep.adaptive.stop`` rule and the ``stop`` gate's params."""

    rule: Literal["bayesian", "sequential"] = Field(
        "bayesian",
        description="bayesian: stop an α whose P(p_α > p_best) falls below `threshold`; "
                    "sequential: an anytime-valid test of the best against each other α, "
                    "stopping an α once its comparison is decided against it or cannot be "
                    "decided by the cap, with family-wise error `error` per cell "
                    "(docs/adaptive.md).")
    threshold: float = Field(
        0.02, gt=0, lt=0.5, allow_inf_nan=False,
        description="rule bayesian: an α whose posterior probability of beating the cell's "
                    "best, P(p_α > p_best), falls below this after a round runs no more "
                    "trials; a cell whose best is alone is decided.")
    error: float = Field(
        0.05, gt=0, lt=0.5, allow_inf_nan=False,
        description="rule sequential: the probability, per cell, that any comparison of the "
                    "truly best α with another goes wrong (the worse declared better, or "
                    "either at equal rates).")
    best_to_cap: bool = Field(
        True, description="A decided cell's best α runs on to the cap (its rate keeps the "
                          "full grid's precision for plateau verdicts); false stops it too.")


class SearchSettings(Settings):
    """An α search per cell: the recipe's ``sweep.alpha`` search and its tasks' params."""

    trials: int = Field(gt=0, le=MAX_SEARCH_TRIALS,
                        description="Policies trained per cell by the search (beside "
                                    "the α = 0 and α = 1 baselines it reuses).")
    seed: int = Field(0, ge=0, le=MAX_SEED, description="Seed of the TPE sampler.")
