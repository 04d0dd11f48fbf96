"""Adaptive α selection and stopping at paper cost, simulated on success rates and offline
metrics measured from real policies, with shared baselines and the sequential stopping rule.

Two scenarios, each simulated study drawing its trials anew:

* ``measured``: the 9 cells of the CPU-scale study of the paper's findings (sweep
  ``cpu-scaling``: |D_T| ∈ {2, 4, 8} × |D_S| ∈ {25, 100, 400}, α ∈ {natural, 0.5, 1}, state
  policies trained 3000 steps, two seeds, 24 trials each). A policy's true success rate is its
  measured rate pooled over the two seeds (48 trials); every study redraws 200 trials per
  policy from it (binomial). The CPU study kept one checkpoint per policy, so there is **no
  measured curve over training steps**: the rank signal at every rung is the policy's measured
  final action MSE (the mean of its two seeds) plus Gaussian noise of the measured
  seed-to-seed SD, and that SD is the signal's SE. This keeps the measured, policy-specific
  relation between action MSE and success — including where MSE ranks the α against success —
  and assumes the ranking does not drift over training (the quickstart's gates saw it drift:
  ``docs/adaptive.md``). The study has no α = 0; α = 1 was trained once per |D_T| and seed
  and serves every |D_S| of its |D_T|.
* ``invented``: ``bench/sim_adaptive.py``'s paper grid and its invented, paper-shaped success
  curves and biased rank signal (15 cells, 6–7 α each), labelled so. The sim-only (α = 0)
  rate, which that bench draws per cell, is drawn once per |D_S| (its |D_T| = 10 cell's), so
  that a shared α = 0 policy has one rate; it is never a cell's best.

Both are costed at the paper's scale as ``bench/sim_adaptive.py`` does: 60k steps × the train
kind's prior seconds per step (paper preset, CUDA, batch 128) and 30 s per rendered trial,
200 trials per policy. Plans: the full grid; today's adaptive rules (rungs 1/9 and 1/3,
eta 1.5, natural α protected, Bayesian stopping at 0.02 in rounds 50/50/100, the best to the
cap); the sequential stopping rule instead (``stop.rule: sequential``, error 0.05 in eight
equal rounds); the natural α ranked with eta 2 (:data:`PLANS`); each also with **shared
baselines** (α = 1 trained and evaluated once per |D_T|, α = 0 once per |D_S|: a shared
policy trains to the end once, and its evaluation runs as many trials as the cell that runs it
longest; each cell's gates decide as before and the report reads the shared evaluation's
trials); and the floor of the design (a rule knowing every α's
success, :func:`cotrainctl.analysis.adaptive.oracle_cost`, per policy).

    python bench/sim_adaptive_measured.py [--studies 200] [--seed 0] [--scenario both]
    python bench/sim_adaptive_measured.py --from-store runs/cs   # refresh the snapshot
"""

from __future__ import annotations

import argparse
import csv
import math
import sys
from collections import Counter, defaultdict
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import Row, emit  # noqa: E402
from sim_adaptive import (  # noqa: E402
    ERROR,
    ETA,
    ROUNDS,
    RUNGS,
    SIM,
    STEPS,
    TARGET,
    THRESHOLD,
    TRIALS,
    alphas,
    hours,
    success_model,
)

from cotrainctl.analysis.adaptive import (  # noqa: E402
    BASELINES,
    Candidate,
    oracle_cost,
    promote,
    stop_round,
    stop_round_sequential,
)
from cotrainctl.evaluate.pruning import CheckpointStats, round_boundaries  # noqa: E402
from cotrainctl.recipe.models import SEQUENTIAL_ROUNDS  # noqa: E402

#: the measured policies (one row per policy and seed), refreshed by ``--from-store``
SNAPSHOT = Path(__file__).resolve().parent / "data" / "cpu_scaling_policies.csv"
COLUMNS = ("target_demos", "sim_demos", "alpha_label", "alpha", "seed", "n_success",
           "n_trials", "action_mse", "action_mse_se", "test_loss")

Signal = Callable[[float, float, np.random.Generator], tuple[float, float]]


@dataclass(frozen=True)
class Cell:
    """One cell of a simulated study: its α, each α's true success rate and the rank signal
    (α, training fraction, rng) → (value, SE), lower is better."""

    target: int
    sim: int
    alphas: tuple[float, ...]
    final: Mapping[float, float]
    signal: Signal
    natural: float


@dataclass(frozen=True)
class Plan:
    """One adaptive plan: the promotion rule and the stopping rule."""

    name: str
    rule: str = "bayesian"
    eta: float = ETA
    protect_natural: bool = True


#: today's rules with either stopping rule, and the natural α ranked with eta 2 (as
#: ``recipes/quickstart_adaptive.yaml``): the one plan where the measured rung signal decides
#: between the CPU study's two cotrained α (with the natural α protected, 0.5 is ranked
#: alone and eta 1.5 keeps it)
PLANS = (Plan("adaptive, Bayesian stop"), Plan("adaptive, sequential stop", rule="sequential"),
         Plan("adaptive, natural α ranked, eta 2, Bayesian stop", eta=2.0,
              protect_natural=False))


# -- the measured curves -------------------------------------------------------------------
def read_snapshot(path: Path = SNAPSHOT) -> list[dict[str, object]]:
    """The measured policies of the snapshot, numbers parsed."""
    with path.open() as f:
        rows = list(csv.DictReader(f))
    numeric = {"alpha": float, "action_mse": float, "action_mse_se": float, "test_loss": float,
               "target_demos": int, "sim_demos": int, "seed": int, "n_success": int,
               "n_trials": int}
    return [{k: numeric[k](v) if k in numeric else v for k, v in row.items()} for row in rows]


def write_snapshot(store: str, sweep: str, path: Path = SNAPSHOT) -> int:
    """Write the sweep's policies (their chosen checkpoints) to ``path``; return the rows."""
    import cotrainctl

    frame = cotrainctl.results(sweep, store=store)
    frame = frame[frame["is_best"].astype(bool)] if "is_best" in frame else frame
    path.parent.mkdir(exist_ok=True)
    frame.loc[:, list(COLUMNS)].sort_values(list(COLUMNS[:5])).to_csv(path, index=False)
    return len(frame)


def seed_sd(rows: Sequence[Mapping[str, object]], metric: str = "action_mse") -> float:
    """The seed-to-seed SD of ``metric``, pooled over the policies measured with two or more
    seeds (the within-group variance, averaged over groups with equal weight per degree of
    freedom)."""
    groups: dict[tuple[object, ...], list[float]] = defaultdict(list)
    for row in rows:
        groups[(row["target_demos"], row["sim_demos"], row["alpha_label"])].append(
            float(row[metric]))  # type: ignore[arg-type]
    squares = dof = 0.0
    for values in groups.values():
        if len(values) > 1:
            squares += float(np.var(values, ddof=1)) * (len(values) - 1)
            dof += len(values) - 1
    if not dof:
        raise ValueError(f"no policy has two seeds: the seed-to-seed SD of {metric} is unknown")
    return math.sqrt(squares / dof)


@dataclass(frozen=True)
class MeasuredPolicy:
    """One (|D_T|, |D_S|, α) policy pooled over its seeds."""

    alpha: float
    successes: int
    trials: int
    metric: float

    @property
    def rate(self) -> float:
        return self.successes / self.trials


def pooled_policies(rows: Sequence[Mapping[str, object]], metric: str = "action_mse"
                    ) -> dict[tuple[int, int, str], MeasuredPolicy]:
    """(|D_T|, |D_S|, α label) → the policy's successes and trials summed over its seeds and
    its mean ``metric``."""
    groups: dict[tuple[int, int, str], list[Mapping[str, object]]] = defaultdict(list)
    for row in rows:
        key = (int(row["target_demos"]), int(row["sim_demos"]), str(row["alpha_label"]))  # type: ignore[call-overload]
        groups[key].append(row)
    return {key: MeasuredPolicy(
        alpha=float(group[0]["alpha"]),  # type: ignore[arg-type]
        successes=sum(int(r["n_success"]) for r in group),  # type: ignore[call-overload]
        trials=sum(int(r["n_trials"]) for r in group),  # type: ignore[call-overload]
        metric=float(np.mean([float(r[metric]) for r in group])))  # type: ignore[arg-type]
        for key, group in groups.items()}


def measured_cells(rows: Sequence[Mapping[str, object]], metric: str = "action_mse"
                   ) -> list[Cell]:
    """The cells with cotrained α, each with the α = 1 policy of its |D_T| (measured at any
    |D_S|: its sim data enters only its normalizer) and a signal of the measured metric plus
    the seed-to-seed noise."""
    policies = pooled_policies(rows, metric)
    sd = seed_sd(rows, metric)
    target_only = {t: p for (t, _, label), p in policies.items() if p.alpha == 1.0}
    cells = []
    for t, s in sorted({(t, s) for (t, s, label), p in policies.items() if p.alpha < 1.0}):
        if t not in target_only:
            raise ValueError(f"|D_T| = {t} has no α = 1 policy")
        members = {p.alpha: p for (ct, cs, _), p in policies.items()
                   if (ct, cs) == (t, s) and p.alpha < 1.0}
        members[1.0] = target_only[t]
        natural = next(p.alpha for (ct, cs, label), p in policies.items()
                       if (ct, cs, label) == (t, s, "natural"))
        cells.append(Cell(t, s, tuple(sorted(members)), {a: p.rate for a, p in members.items()},
                          metric_signal({a: p.metric for a, p in members.items()}, sd), natural))
    return cells


def metric_signal(metric: Mapping[float, float], sd: float) -> Signal:
    """The rung signal of the measured scenario: the measured final metric plus N(0, sd) at
    every rung, with SE ``sd``."""
    def signal(alpha: float, fraction: float, rng: np.random.Generator) -> tuple[float, float]:
        return metric[alpha] + sd * float(rng.standard_normal()), sd

    return signal


def invented_cells(rng: np.random.Generator) -> list[Cell]:
    """``bench/sim_adaptive.py``'s paper-grid cells and their invented curves."""
    cells = []
    sim_only: dict[int, float] = {}
    for t in TARGET:
        for s in SIM:
            success, signal = success_model(t, s, rng)
            grid = tuple(alphas(t, s))
            final = {a: success(a, 1.0) for a in grid}
            final[0.0] = sim_only.setdefault(s, final[0.0])
            cells.append(Cell(t, s, grid, final, signal, t / (t + s)))
    return cells


# -- one study -----------------------------------------------------------------------------
def policy_key(cell: Cell, alpha: float, shared: bool) -> tuple[object, ...]:
    """Which policy trains α of ``cell``: with shared baselines α = 1 is one policy per |D_T|
    and α = 0 one per |D_S|."""
    if shared and alpha == 1.0:
        return ("target-only", cell.target)
    if shared and alpha == 0.0:
        return ("sim-only", cell.sim)
    return (cell.target, cell.sim, alpha)


def shared_rates(cells: Sequence[Cell]) -> dict[tuple[object, ...], float]:
    """Each policy's success rate, a shared baseline's once (its cells agree on it)."""
    rates: dict[tuple[object, ...], float] = {}
    for cell in cells:
        for alpha in cell.alphas:
            rates.setdefault(policy_key(cell, alpha, True), cell.final[alpha])
    return rates


@dataclass(frozen=True)
class Spend:
    """What one plan spent on each α of one cell: steps trained and trials run."""

    steps: Mapping[float, int]
    trials: Mapping[float, int]


def run_family(cell: Cell, outcomes: Mapping[float, np.ndarray], rng: np.random.Generator,
               plan: Plan, *, steps: int = STEPS, rungs: Sequence[float] = RUNGS,
               trials: int = TRIALS) -> Spend:
    """One cell under ``plan``: successive halving at the rungs on the cell's signal, then the
    stopping rule's rounds on ``outcomes`` (α → the trial outcomes of its policy)."""
    protected = (cell.natural,) if plan.protect_natural else ()
    alive = list(cell.alphas)
    trained = dict.fromkeys(cell.alphas, 0)
    for fraction in sorted(rungs):
        for alpha in alive:
            trained[alpha] = max(1, round(fraction * steps))
        measured = [Candidate(a, *cell.signal(a, fraction, rng)) for a in alive]
        alive = promote(measured, keep="eta", eta=plan.eta,
                        baselines=(*BASELINES, *protected)).promoted
    for alpha in alive:
        trained[alpha] = steps
    done = dict.fromkeys(cell.alphas, 0)
    running = list(alive)
    rounds = SEQUENTIAL_ROUNDS if plan.rule == "sequential" else ROUNDS
    for end in round_boundaries(trials, rounds):
        for alpha in running:
            done[alpha] = end
        counts = {a: CheckpointStats(int(outcomes[a][:end].sum()), end) for a in running}
        if plan.rule == "sequential":
            decision = stop_round_sequential(counts, after_trials=end, cap=trials, error=ERROR,
                                             n_alphas=len(alive))
        else:
            decision = stop_round(counts, after_trials=end, threshold=THRESHOLD)
        running = decision.go_on
        if not running:
            break
    return Spend(trained, done)


def full_spend(cell: Cell, *, steps: int = STEPS, trials: int = TRIALS) -> Spend:
    """The full grid: every α trained to the end and given every trial."""
    return Spend(dict.fromkeys(cell.alphas, steps), dict.fromkeys(cell.alphas, trials))


def floor_spend(cell: Cell, *, steps: int = STEPS, rungs: Sequence[float] = RUNGS,
                trials: int = TRIALS, rounds: Sequence[int] = ROUNDS) -> Spend:
    """:func:`oracle_cost` per α: the baselines, the protected natural α and the best α train
    to the end, the others to the first rung; the best runs every trial, the other fully
    trained α one first round."""
    best = max(cell.alphas, key=lambda a: cell.final[a])
    full = {a for a in cell.alphas if a in BASELINES or a in (cell.natural, best)}
    first_rung = max(1, round(min(rungs) * steps))
    first_round = round_boundaries(trials, rounds)[0]
    return Spend({a: steps if a in full else first_rung for a in cell.alphas},
                 {a: trials if a == best else first_round if a in full else 0
                  for a in cell.alphas})


def total(cells: Sequence[Cell], spends: Sequence[Spend], shared: bool) -> tuple[int, int]:
    """Steps and trials of a study; a shared policy counts once, at the most any of its cells
    spent on it."""
    steps: dict[tuple[object, ...], int] = {}
    trials: dict[tuple[object, ...], int] = {}
    for cell, spend in zip(cells, spends, strict=True):
        for alpha in cell.alphas:
            key = policy_key(cell, alpha, shared)
            steps[key] = max(steps.get(key, 0), spend.steps[alpha])
            trials[key] = max(trials.get(key, 0), spend.trials[alpha])
    return sum(steps.values()), sum(trials.values())


def shared_trials(cells: Sequence[Cell], spends: Sequence[Spend], shared: bool
                  ) -> list[dict[float, int]]:
    """The trials the report reads for each α of each cell: a shared baseline's evaluation
    holds the trials of the cell that ran it longest."""
    most: dict[tuple[object, ...], int] = {}
    for cell, spend in zip(cells, spends, strict=True):
        for alpha in cell.alphas:
            key = policy_key(cell, alpha, shared)
            most[key] = max(most.get(key, 0), spend.trials[alpha])
    return [{a: most[policy_key(cell, a, shared)] for a in cell.alphas} for cell in cells]


def trainings(cells: Sequence[Cell], shared: bool) -> int:
    """How many policies a study trains."""
    return len({policy_key(c, a, shared) for c in cells for a in c.alphas})


def best_of(counts: Mapping[float, CheckpointStats]) -> float:
    """The best α by rate (ties: more trials, then the order given); α without trials left
    out."""
    ran = {a: c for a, c in counts.items() if c.trials}
    return max(ran, key=lambda a: (ran[a].rate, ran[a].trials))


def clearly_apart(a: CheckpointStats, b: CheckpointStats) -> bool:
    """The report's tie rule: rates more than 2 SE of the difference apart."""
    return abs(a.rate - b.rate) > 2 * math.hypot(a.se, b.se)


def disagreements(full: Sequence[Mapping[float, CheckpointStats]],
                  other: Sequence[Mapping[float, CheckpointStats]]) -> tuple[int, int]:
    """Cells whose best α differs from the full grid's, and those whose two best rates are
    also more than 2 SE apart."""
    differs = apart = 0
    for f, o in zip(full, other, strict=True):
        fb, ob = best_of(f), best_of(o)
        if fb != ob:
            differs += 1
            apart += clearly_apart(f[fb], o[ob])
    return differs, apart


def counts_of(outcomes: Mapping[float, np.ndarray], read: Mapping[float, int]
              ) -> dict[float, CheckpointStats]:
    """Successes and trials of each α from the first ``read[α]`` of its outcomes."""
    return {a: CheckpointStats(int(outcomes[a][:n].sum()), n) for a, n in read.items()}


def study(cells: Sequence[Cell], rng: np.random.Generator, plans: Sequence[Plan] = PLANS
          ) -> Counter[str]:
    """One simulated study: every plan's steps and trials, unshared and shared, and its
    disagreements with the full grid; the full grid again on fresh trials (the noise floor)."""
    rates = shared_rates(cells)
    # the policies' trials: one stream per policy; a shared baseline's stream is each of its
    # cells' stream, so per-cell decisions are those of either design
    streams = {key: rng.random(TRIALS) < rate for key, rate in rates.items()}
    fresh = {key: rng.random(TRIALS) < rate for key, rate in rates.items()}
    outcomes = [{a: streams[policy_key(c, a, True)] for a in c.alphas} for c in cells]
    again = [{a: fresh[policy_key(c, a, True)] for a in c.alphas} for c in cells]
    everything = [dict.fromkeys(c.alphas, TRIALS) for c in cells]
    full = [counts_of(o, n) for o, n in zip(outcomes, everything, strict=True)]
    rerun = [counts_of(o, n) for o, n in zip(again, everything, strict=True)]
    out: Counter[str] = Counter(cells=len(cells))
    out["rerun_differs"], out["rerun_apart"] = disagreements(full, rerun)
    fixed = {"full": [full_spend(c) for c in cells], "floor": [floor_spend(c) for c in cells]}
    for name, spends in fixed.items():
        for shared in (False, True):
            out[f"{name}|{shared}|steps"], out[f"{name}|{shared}|trials"] = total(
                cells, spends, shared)
    oracle = [oracle_cost(c.alphas, c.final, steps=STEPS, rung_fractions=RUNGS, trials=TRIALS,
                          rounds=ROUNDS, protected=(c.natural,)) for c in cells]
    out["oracle_steps"] = sum(s for s, _ in oracle)
    out["oracle_trials"] = sum(t for _, t in oracle)
    for plan in plans:
        spends = [run_family(c, o, rng, plan)
                  for c, o in zip(cells, outcomes, strict=True)]
        for shared in (False, True):
            key = f"{plan.name}|{shared}"
            out[f"{key}|steps"], out[f"{key}|trials"] = total(cells, spends, shared)
            read = shared_trials(cells, spends, shared)
            seen = [counts_of(o, r) for o, r in zip(outcomes, read, strict=True)]
            out[f"{key}|differs"], out[f"{key}|apart"] = disagreements(full, seen)
    return out


# -- the table -----------------------------------------------------------------------------
def rows_of(scenario: str, totals: Counter[str], n: int, plans: Sequence[Plan]) -> list[Row]:
    """The bench's rows: GPU-hours of every plan against the full grid, then the agreement of
    every plan against the noise floor."""
    def h(name: str, shared: bool) -> float:
        return hours(totals[f"{name}|{shared}|steps"], totals[f"{name}|{shared}|trials"]) / n

    full = h("full", False)
    rows = [Row(f"{scenario}: GPU-hours per study, full grid with shared baselines", "full grid",
                full, h("full", True), "h", higher_is_better=False)]
    for plan in plans:
        for shared in (False, True):
            rows.append(Row(f"{scenario}: GPU-hours per study, {plan.name}"
                            + (", shared baselines" if shared else ""), "full grid", full,
                            h(plan.name, shared), "h", higher_is_better=False))
    for shared in (False, True):
        rows.append(Row(f"{scenario}: GPU-hours per study, floor of this design"
                        + (", shared baselines" if shared else ""), "full grid", full,
                        h("floor", shared), "h", higher_is_better=False))
    cells = totals["cells"]
    for plan in plans:
        for shared in (False, True):
            name = plan.name + (", shared baselines" if shared else "")
            rows.append(Row(f"{scenario}: cells (of {cells}) whose best α differs from the "
                            f"full grid's, {name}", "the full grid on fresh trials",
                            totals["rerun_differs"], totals[f"{plan.name}|{shared}|differs"],
                            "cells", higher_is_better=False))
            rows.append(Row(f"{scenario}: … beyond 2 SE of the difference, {name}",
                            "the full grid on fresh trials", totals["rerun_apart"],
                            totals[f"{plan.name}|{shared}|apart"], "cells",
                            higher_is_better=False))
    return rows


def simulate(scenario: str, studies: int, seed: int, plans: Sequence[Plan],
             snapshot: Path = SNAPSHOT) -> Counter[str]:
    """Sum of ``studies`` simulated studies of ``scenario``; study k draws from
    ``default_rng([seed, k])``."""
    measured = measured_cells(read_snapshot(snapshot)) if scenario == "measured" else None
    totals: Counter[str] = Counter()
    for k in range(studies):
        rng = np.random.default_rng([seed, k])
        cells = measured if measured is not None else invented_cells(rng)
        totals.update(study(cells, rng, plans))
    oracle = hours(totals["oracle_steps"], totals["oracle_trials"])
    floor = hours(totals["floor|False|steps"], totals["floor|False|trials"])
    if not math.isclose(oracle, floor):
        raise AssertionError(f"the per-α floor ({floor} h) is not oracle_cost's ({oracle} h)")
    return totals


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--studies", type=int, default=200)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--scenario", choices=["measured", "invented", "both"], default="both")
    parser.add_argument("--from-store", metavar="DIR",
                        help="refresh the measured snapshot from this store's sweep first")
    parser.add_argument("--sweep", default="cpu-scaling")
    args = parser.parse_args()
    if args.from_store:
        print(f"{write_snapshot(args.from_store, args.sweep)} policies → {SNAPSHOT}")
    plans = list(PLANS)
    sd = seed_sd(read_snapshot())
    for scenario in (["measured", "invented"] if args.scenario == "both" else [args.scenario]):
        totals = simulate(scenario, args.studies, args.seed, plans)
        cells = (measured_cells(read_snapshot()) if scenario == "measured"
                 else invented_cells(np.random.default_rng(args.seed)))
        grid = {shared: trainings(cells, shared) for shared in (False, True)}
        label = ("measured curves (CPU-scale study)" if scenario == "measured"
                 else "invented paper-shaped curves")
        notes = (f"{label}; {args.studies} simulated studies (seeds [{args.seed}, k]), "
                 f"{totals['cells'] // args.studies} cells each, {TRIALS} trials and {STEPS} "
                 f"steps per policy, rungs {[round(r, 3) for r in RUNGS]}, natural α "
                 "protected unless said, Bayesian stop threshold "
                 f"{THRESHOLD} in rounds {list(ROUNDS)}, sequential stop error {ERROR} in "
                 f"{len(SEQUENTIAL_ROUNDS)} equal rounds, best α to the cap; {grid[False]} "
                 f"trainings per study, {grid[True]} with shared baselines. "
                 + (f"Rung signal: measured final action MSE + N(0, {sd:.3g}) (seed-to-seed "
                    "SD); no curve over training steps was measured." if scenario == "measured"
                    else "Success curves and signal invented (bench/sim_adaptive.py)."))
        emit("sim_adaptive_measured" + ("" if scenario == "measured" else "_invented"),
             rows_of(scenario, totals, args.studies, plans), notes)


if __name__ == "__main__":
    main()
