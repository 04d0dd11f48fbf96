"""The sequential stopping rule calibrated on simulated comparisons: its wrong-decision rate
against the stated error, and its trials against the fixed cap and the Bayesian rule.

Each comparison is one cell's best α against one other α on the same trials: rates drawn
uniformly so that both lie in [0.2, 0.8] (the paper's range of success rates) with a true gap
of 0, 0.05, 0.1, 0.2 or 0.3, at caps of 48 and 200 trials. Three rules see comparisons of the
same rates (each draws its own trials):

* ``sequential`` (``sweep.adaptive.stop.rule: sequential``, error 0.05): the mixture
  e-process of :mod:`cotrainctl.analysis.sequential`, looking after each of its default eight
  equal rounds; it stops when the comparison is decided or cannot be decided by the cap. The
  level of each one-sided test is that of a 2-α cell (0.025) and, in the last rows, that of a
  6-α cell (0.005), where the error is split over five comparisons;
* ``bayesian`` (the default rule, threshold 0.02, rounds 25/25/50): the worse α stops when
  P(p_α > p_best) < 0.02 after a round; it has no stated error and never says "undecidable".

A wrong decision is declaring the truly worse α better (for ``bayesian``: stopping the truly
better one), or either better at equal rates. "Trials" are those of the compared α until its
comparison stops (the cell's best runs on to the cap by default whatever the rule).

    python bench/sim_sequential.py [--comparisons 2000] [--seed 0] [--rounds 8]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import Row, emit  # noqa: E402

from cotrainctl.analysis.adaptive import stop_round  # noqa: E402
from cotrainctl.analysis.sequential import (  # noqa: E402
    FIRST,
    SECOND,
    UNDECIDABLE,
    level_per_test,
    simulate_comparisons,
)
from cotrainctl.evaluate.pruning import CheckpointStats, round_boundaries  # noqa: E402
from cotrainctl.recipe.models import SEQUENTIAL_ROUNDS  # noqa: E402

CAPS = (48, 200)
GAPS = (0.0, 0.05, 0.1, 0.2, 0.3)
LOW, HIGH = 0.2, 0.8
ERROR = 0.05
THRESHOLD = 0.02
BAYES_ROUNDS = (25, 25, 50)


def rates(rng: np.random.Generator, gap: float, n: int) -> tuple[np.ndarray, np.ndarray]:
    """The better and the worse α's rates of ``n`` comparisons."""
    worse = rng.uniform(LOW, HIGH - gap, n)
    return worse + gap, worse


def bayesian(better: np.ndarray, worse: np.ndarray, rng: np.random.Generator, cap: int,
             ) -> dict[str, float]:
    """The Bayesian rule on fresh trials of the same rates: wrong stops and trials."""
    ends = round_boundaries(cap, BAYES_ROUNDS)[:-1]  # no gate after the last round
    wrong, stopped, trials = 0, 0, []
    gap_zero = bool(np.allclose(better, worse))
    for p_better, p_worse in zip(better, worse, strict=True):
        y_better, y_worse = rng.random(cap) < p_better, rng.random(cap) < p_worse
        used = cap
        for end in ends:
            counts = {0: CheckpointStats(int(y_better[:end].sum()), end),
                      1: CheckpointStats(int(y_worse[:end].sum()), end)}
            decision = stop_round(counts, after_trials=end, threshold=THRESHOLD)
            if decision.stopped:
                loser = next(iter(decision.stopped))
                wrong += int(gap_zero or loser == 0)
                stopped += 1
                used = end
                break
        trials.append(used)
    n = len(better)
    return {"wrong": wrong / n, "stopped": stopped / n, "trials": float(np.mean(trials))}


def sequential(better: np.ndarray, worse: np.ndarray, rng: np.random.Generator, cap: int,
               n_alphas: int, rounds: int | None) -> dict[str, float]:
    """The sequential rule in ``rounds`` equal rounds (None: its default): wrong decisions,
    verdicts and trials."""
    looks = round_boundaries(cap, SEQUENTIAL_ROUNDS if rounds is None else [1] * rounds)
    result = simulate_comparisons(better, worse, rng, cap=cap, looks=looks,
                                  level=level_per_test(ERROR, n_alphas))
    gap_zero = bool(np.allclose(better, worse))
    wrong = result.rate(SECOND) + (result.rate(FIRST) if gap_zero else 0.0)
    return {"wrong": wrong, "decided": result.rate(FIRST) + result.rate(SECOND),
            "right": 0.0 if gap_zero else result.rate(FIRST),
            "undecidable": result.rate(UNDECIDABLE), "trials": float(result.trials.mean())}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--comparisons", type=int, default=2000,
                        help="simulated comparisons per cap and gap")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--rounds", type=int, default=None,
                        help="equal rounds of the sequential rule (default: its eight; each "
                             "round is a task per α); at least the cap looks after every trial")
    args = parser.parse_args()
    rows: list[Row] = []
    table = ["| cap | gap | sequential: wrong / decided right / undecidable | sequential "
             "trials | bayesian: wrong / stopped | bayesian trials | sequential trials, "
             "6-α cell |", "|---|---|---|---|---|---|---|"]
    for c, cap in enumerate(CAPS):
        for g, gap in enumerate(GAPS):
            better, worse = rates(np.random.default_rng([args.seed, c, g]), gap,
                                  args.comparisons)
            seq = sequential(better, worse, np.random.default_rng([args.seed, c, g, 1]), cap, 2,
                             args.rounds)
            six = sequential(better, worse, np.random.default_rng([args.seed, c, g, 2]), cap, 6,
                             args.rounds)
            bayes = bayesian(better, worse, np.random.default_rng([args.seed, c, g, 3]), cap)
            where = f"cap {cap}, gap {gap:g}"
            rows += [
                Row(f"{where}: wrong decisions, sequential", "stated error", ERROR,
                    seq["wrong"], "fraction", higher_is_better=False,
                    extra={"cap": cap, "gap": gap, "sequential": seq, "six_alphas": six,
                           "bayesian": bayes}),
                Row(f"{where}: wrong decisions, sequential (6-α cell)", "stated error", ERROR,
                    six["wrong"], "fraction", higher_is_better=False),
                Row(f"{where}: trials of the compared α, sequential", "fixed cap", cap,
                    seq["trials"], "trials", higher_is_better=False),
                Row(f"{where}: trials of the compared α, sequential", "bayesian rule",
                    bayes["trials"], seq["trials"], "trials", higher_is_better=False),
            ]
            table.append(
                f"| {cap} | {gap:g} | {seq['wrong']:.4f} / {seq['right']:.3f} / "
                f"{seq['undecidable']:.3f} | {seq['trials']:.1f} | {bayes['wrong']:.4f} / "
                f"{bayes['stopped']:.3f} | {bayes['trials']:.1f} | {six['trials']:.1f} "
                f"(wrong {six['wrong']:.4f}) |")
    notes = (f"{args.comparisons} comparisons per cap and gap (seed {args.seed}: rates from "
             f"default_rng([seed, cap index, gap index]), trials from [..., 1|2|3]); rates in "
             f"[{LOW}, {HIGH}]; sequential: error {ERROR}, {args.rounds or len(SEQUENTIAL_ROUNDS)} "
             f"equal rounds, level "
             f"{level_per_test(ERROR, 2):g} per one-sided test (2-α cell) and "
             f"{level_per_test(ERROR, 6):g} (6-α cell); bayesian: threshold {THRESHOLD}, "
             f"rounds {list(BAYES_ROUNDS)}.\n\n" + "\n".join(table))
    emit("sim_sequential" + (f"_rounds{args.rounds}" if args.rounds else ""), rows, notes)


if __name__ == "__main__":
    main()
