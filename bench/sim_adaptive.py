"""Adaptive α selection and stopping at paper scale, simulated: how much compute it saves
against the full grid and how often it changes the study's answers.

The grid is the paper's sim-and-sim scaling study (``recipes/paper/sim_sim_scaling.yaml``):
|D_T| ∈ {10, 50, 150}, |D_S| ∈ {100, 250, 500, 2000, 4000}, α ∈ {0, natural, 0.1 (where the
recipe keeps it), 0.25, 0.5, 0.75, 1}, 60k steps per policy, 200 trials per policy. Every
simulated study draws each cell's trials once; the full grid and the adaptive plan see the
same trials (the adaptive plan sees a prefix), so differences come from what it left out.

**The success curves are invented**, shaped after the paper's qualitative results: target-only
success grows with |D_T|; sim-only success is low (the sim-to-target gap); cotraining at a
well-chosen α beats both, by less as |D_T| grows; the best α grows with |D_T|; the gain grows
with |D_S| and flattens past ~500 sim demos (the plateau); success grows with training and
saturates. The rung signal (offline action MSE) is a noisy, per-policy biased reading of the
success a policy would reach, as offline metrics are. Nothing here is a measurement of a
policy; the figures say what the rules do on curves of that shape.

GPU-hours: steps × the train kind's prior seconds per step (paper preset, CUDA, batch 128)
plus trials × the eval kind's prior seconds per trial (rendered rollouts), the priors
``cotrainctl cost`` uses where a store has no measurements.

    python bench/sim_adaptive.py [--studies 200] [--seed 0]
"""

from __future__ import annotations

import argparse
import math
import sys
from collections import Counter
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import Row, emit  # noqa: E402

from cotrainctl.analysis.adaptive import simulate_family  # noqa: E402
from cotrainctl.analysis.stats import plateau_test, plateau_verdict  # noqa: E402
from cotrainctl.evaluate.pruning import CheckpointStats  # noqa: E402
from cotrainctl.recipe.models import SEQUENTIAL_ROUNDS  # noqa: E402
from cotrainctl.tasks.train import step_seconds  # noqa: E402

TARGET = (10, 50, 150)
SIM = (100, 250, 500, 2000, 4000)
STEPS, BATCH, TRIALS = 60_000, 128, 200
RUNGS = (1 / 9, 1 / 3)
ETA = 1.5
ROUNDS = (50, 50, 100)
THRESHOLD = 0.02
#: the family-wise error per cell of ``--rule sequential`` (in its default eight rounds)
ERROR = 0.05
#: the eval kind's prior seconds per rendered trial (EvalTask.estimate)
TRIAL_S = 30.0


def alphas(n_target: int, n_sim: int) -> list[float]:
    """The recipe's α of one cell (0.1 where its only_if keeps it)."""
    values = {0.0, n_target / (n_target + n_sim), 0.25, 0.5, 0.75, 1.0}
    if n_target in (10, 50) or (n_target == 150 and n_sim >= 500):
        values.add(0.1)
    return sorted(values)


def success_model(n_target: int, n_sim: int, rng: np.random.Generator):
    """An invented success curve (α, training fraction) → rate, and a noisy rung signal."""
    target_only = 0.85 * (1 - math.exp(-n_target / 70))
    sim_only = 0.12 + 0.04 * rng.standard_normal()
    gain = 0.35 * math.exp(-n_target / 120) * (1 - math.exp(-n_sim / 400))
    best_alpha = min(0.9, 0.08 + 0.0035 * n_target) + 0.05 * rng.standard_normal()
    width = 1.6
    bias = {}  # the offline metric's per-policy bias: it is not the success rate

    def final(alpha: float) -> float:
        if alpha == 0.0:
            return max(0.01, sim_only)
        peak = target_only + gain
        value = peak - width * (alpha - best_alpha) ** 2 * (1 + gain)
        if alpha == 1.0:
            value = target_only
        return float(np.clip(value, 0.01, 0.97))

    def success(alpha: float, fraction: float) -> float:
        return final(alpha) * (1 - math.exp(-6 * fraction)) / (1 - math.exp(-6))

    def signal(alpha: float, fraction: float, g: np.random.Generator) -> tuple[float, float]:
        if alpha not in bias:
            bias[alpha] = 0.04 * g.standard_normal()
        se = 0.015
        return 1.0 - success(alpha, fraction) + bias[alpha] + se * g.standard_normal(), se

    return success, signal


def plateau_reading(best: dict[int, CheckpointStats]) -> str:
    """The plateau verdict over the three largest |D_S| of one |D_T| row (the best α's
    successes and trials per |D_S|)."""
    sizes = sorted(best)
    successes = [best[s].successes for s in sizes]
    trials = [best[s].trials for s in sizes]
    return plateau_verdict(plateau_test(sizes, successes, trials, last=3))


def study(rng: np.random.Generator, best_to_cap: bool, *, keep: str = "eta", eta: float = ETA,
          margin: float = 2.0, protect_natural: bool = True,
          rungs: tuple[float, ...] = RUNGS, rule: str = "bayesian") -> dict[str, object]:
    """One simulated study: every cell under the full grid and the adaptive plan."""
    steps = {"full": 0, "adaptive": 0, "oracle": 0}
    trials = {"full": 0, "adaptive": 0, "oracle": 0}
    best_differs = best_outside_se = cells = rerun_differs = rerun_outside_se = 0
    rows = {"full": {}, "adaptive": {}, "rerun": {}}
    for n_target in TARGET:
        for plan in rows.values():
            plan[n_target] = {}
        for n_sim in SIM:
            success, signal = success_model(n_target, n_sim, rng)
            # the recipe's report fits power laws on the natural-α policies, so the planner
            # protects the natural α (sweep.adaptive.protect's default)
            natural = [n_target / (n_target + n_sim)] if protect_natural else []
            out = simulate_family(alphas(n_target, n_sim), success, signal, rng, steps=STEPS,
                                  rung_fractions=rungs, trials=TRIALS,
                                  rounds=ROUNDS if rule == "bayesian" else SEQUENTIAL_ROUNDS,
                                  threshold=THRESHOLD, keep=keep, eta=eta, margin=margin,
                                  best_to_cap=best_to_cap, protected=natural, rule=rule,
                                  error=ERROR)
            cells += 1
            steps["full"] += out.full_steps
            steps["adaptive"] += out.adaptive_steps
            trials["full"] += out.full_trials
            trials["adaptive"] += out.adaptive_trials
            steps["oracle"] += out.oracle_steps
            trials["oracle"] += out.oracle_trials
            if out.adaptive_best != out.full_best:
                best_differs += 1
                # the report's tie rule: a difference counts beyond 2 SE of the difference
                full, adaptive = out.full_counts, out.adaptive_counts
                if abs(full.rate - adaptive.rate) > 2 * math.hypot(full.se, adaptive.se):
                    best_outside_se += 1
            rows["full"][n_target][n_sim] = out.full_counts
            rows["adaptive"][n_target][n_sim] = out.adaptive_counts
            # the noise floor: the full grid again on fresh trials of the same policies
            again = {a: CheckpointStats(int(rng.binomial(TRIALS, success(a, 1.0))), TRIALS)
                     for a in alphas(n_target, n_sim)}
            rerun_best = max(again, key=lambda a: again[a].rate)
            rows["rerun"][n_target][n_sim] = again[rerun_best]
            if rerun_best != out.full_best:
                rerun_differs += 1
                full, other = out.full_counts, again[rerun_best]
                if abs(full.rate - other.rate) > 2 * math.hypot(full.se, other.se):
                    rerun_outside_se += 1
    verdicts = {plan: [plateau_reading(rows[plan][t]) for t in TARGET] for plan in rows}

    def differ(plan: str, opposite: bool = False) -> int:
        pairs = zip(verdicts["full"], verdicts[plan], strict=True)
        if opposite:  # both decided, and not the same
            return sum(a != b and "undecided" not in (a, b) for a, b in pairs)
        return sum(a != b for a, b in pairs)

    return {"steps": steps, "trials": trials, "cells": cells, "best_differs": best_differs,
            "best_outside_se": best_outside_se, "rerun_differs": rerun_differs,
            "rerun_outside_se": rerun_outside_se, "plateau_differs": differ("adaptive"),
            "plateau_rerun_differs": differ("rerun"),
            "plateau_opposite": differ("adaptive", True),
            "plateau_rerun_opposite": differ("rerun", True),
            "plateaus": len(TARGET), "verdicts": verdicts}


def hours(steps: int, trials: int) -> float:
    return (steps * step_seconds("paper", "cuda", BATCH) + trials * TRIAL_S) / 3600


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--studies", type=int, default=200)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--keep", choices=["eta", "can_be_best"], default="eta")
    parser.add_argument("--eta", type=float, default=ETA)
    parser.add_argument("--margin", type=float, default=2.0)
    parser.add_argument("--rungs", type=lambda text: tuple(float(x) for x in text.split(",")),
                        default=RUNGS, help="rungs as fractions of the steps, e.g. 0.333")
    parser.add_argument("--no-protect", action="store_true",
                        help="rank the natural α too (sweep.adaptive.protect: []); the "
                             "power-law points are then no longer all trained to the end")
    parser.add_argument("--best-stops", action="store_true",
                        help="stop a decided cell's best α too (stop.best_to_cap: false)")
    parser.add_argument("--rule", choices=["bayesian", "sequential"], default="bayesian",
                        help=f"stop.rule (sequential: error {ERROR} in eight equal rounds)")
    args = parser.parse_args()
    totals: Counter[str] = Counter()
    readings: Counter[tuple[str, str]] = Counter()
    for k in range(args.studies):
        result = study(np.random.default_rng([args.seed, k]), not args.best_stops,
                       keep=args.keep, eta=args.eta, margin=args.margin,
                       protect_natural=not args.no_protect, rungs=args.rungs, rule=args.rule)
        for plan in ("full", "adaptive", "oracle"):
            totals[f"steps_{plan}"] += result["steps"][plan]
            totals[f"trials_{plan}"] += result["trials"][plan]
        for key in ("cells", "best_differs", "best_outside_se", "rerun_differs",
                    "rerun_outside_se", "plateau_differs", "plateau_rerun_differs",
                    "plateau_opposite", "plateau_rerun_opposite", "plateaus"):
            totals[key] += result[key]
        for a, b in zip(result["verdicts"]["full"], result["verdicts"]["adaptive"], strict=True):
            readings[(a, b)] += 1
    n = args.studies
    full_h = hours(totals["steps_full"], totals["trials_full"]) / n
    adaptive_h = hours(totals["steps_adaptive"], totals["trials_adaptive"]) / n
    oracle_h = hours(totals["steps_oracle"], totals["trials_oracle"]) / n
    rows = [
        Row("training steps per study", "full grid", totals["steps_full"] / n,
            totals["steps_adaptive"] / n, "steps", higher_is_better=False),
        Row("evaluation trials per study", "full grid", totals["trials_full"] / n,
            totals["trials_adaptive"] / n, "trials", higher_is_better=False),
        Row("GPU-hours per study (steps + trials, kind priors)", "full grid", full_h,
            adaptive_h, "h", higher_is_better=False),
        Row("GPU-hours per study, the floor of this design (a rule knowing every α's success)",
            "full grid", full_h, oracle_h, "h", higher_is_better=False),
        Row(f"cells (of {totals['cells']}) whose best α differs from the full grid's",
            "the full grid on fresh trials", totals["rerun_differs"], totals["best_differs"],
            "cells", higher_is_better=False),
        Row("… with rates more than 2 SE of the difference apart",
            "the full grid on fresh trials", totals["rerun_outside_se"],
            totals["best_outside_se"], "cells", higher_is_better=False),
        Row(f"plateau verdicts (of {totals['plateaus']}) that differ from the full grid's",
            "the full grid on fresh trials", totals["plateau_rerun_differs"],
            totals["plateau_differs"], "verdicts", higher_is_better=False),
        Row("… decided both times and opposite (rising vs plateau/falling)",
            "the full grid on fresh trials", totals["plateau_rerun_opposite"],
            totals["plateau_opposite"], "verdicts", higher_is_better=False),
    ]
    pairs = ", ".join(f"{a}→{b}: {c}" for (a, b), c in sorted(readings.items()))
    rule = f"eta {args.eta:g}" if args.keep == "eta" else f"can_be_best, margin {args.margin:g}"
    notes = (f"{n} simulated studies (seed {args.seed}), {totals['cells'] // n} cells each; "
             f"rungs {[round(r, 3) for r in args.rungs]} of {STEPS} steps, {rule}, stopping "
             + (f"threshold {THRESHOLD} in rounds {list(ROUNDS)}" if args.rule == "bayesian"
                else f"rule sequential, error {ERROR} in {len(SEQUENTIAL_ROUNDS)} equal rounds")
             + f" of {TRIALS} trials, best α "
             f"{'stops when decided' if args.best_stops else 'runs to the cap'}, natural α "
             f"{'ranked' if args.no_protect else 'protected (trains to the end)'}. Row 4 is the "
             "floor of any promotion and stopping rule of this design: the baselines, the "
             "protected α and the best α train to the end, every other α to the first rung, "
             "and every fully trained α runs one first round. Rows 5-8 "
             "count disagreements with the full grid; their reference is the noise floor, the "
             "same count for a second full grid of the same policies on fresh trials "
             "(× better < 1: the adaptive plan disagrees more often than trial noise alone "
             "makes a full grid disagree with itself). Plateau verdicts full→adaptive: "
             + pairs + ". "
             "Success curves are invented (see the docstring).")
    suffix = "" if (args.keep, args.eta) == ("eta", ETA) and not args.best_stops else (
        f"_{args.keep}{args.eta:g}" if args.keep == "eta" else f"_margin{args.margin:g}")
    emit("sim_adaptive" + suffix + ("_best_stops" if args.best_stops else "")
         + ("_unprotected" if args.no_protect else "")
         + ("" if args.rungs == RUNGS else "_rungs" + "-".join(f"{r:g}" for r in args.rungs))
         + ("" if args.rule == "bayesian" else "_sequential"), rows, notes)


if __name__ == "__main__":
    main()
