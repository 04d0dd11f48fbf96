"""Adaptive α selection and evaluation stopping: the decisions, as pure functions of numbers.

* :func:`promote` — successive halving over the α of one family (cells identical except α):
  after a training rung, rank the α by a cheap signal (offline test loss or action MSE on the
  family's shared normalizer and test windows, lower is better) and keep the best ``1/η`` of
  them (``eta``) or every α whose signal is within ``margin`` standard errors of the best
  (``can_be_best``). α = 0 and α = 1 (the baselines) are always kept and take no place
  of the ``1/η``.
* :func:`stop_round` — Bayesian stopping of a cell's evaluation between rounds: the exact
  Beta-posterior rule of checkpoint pruning (:func:`cotrainctl.evaluate.pruning.prune`)
  applied to the α of a cell; an α with P(p_α > p_best) below the threshold runs no more
  trials, and when only the best is left the cell is decided.
* :func:`stop_round_sequential` — the anytime-valid alternative
  (:mod:`cotrainctl.analysis.sequential`): the best is compared with each other α by a
  mixture e-process on the paired trials, an α stops when its comparison is decided against it
  or cannot be decided by the cap, with a stated family-wise error per cell.
* :func:`simulate_family` — the two rules on synthetic success curves, for the stopping
  rule's coverage test and ``bench/sim_adaptive.py``; :func:`oracle_cost` — the floor of what
  any rule of this design spends.

Nothing here reads files or the store.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from cotrainctl.analysis import sequential
from cotrainctl.evaluate.pruning import CheckpointStats, prob_greater, prune, round_boundaries

BASELINES = (0.0, 1.0)


@dataclass(frozen=True)
class Candidate:
    """One α at a rung: its rank signal (lower is better) and that signal's standard error."""

    alpha: float
    value: float
    se: float = 0.0
    label: str = ""


@dataclass(frozen=True)
class Promotion:
    """A rung's decision: the α promoted to the next rung and why each other one stopped."""

    promoted: list[float]
    pruned: dict[float, str] = field(default_factory=dict)
    best: float | None = None

    def to_json(self) -> dict[str, Any]:
        return {"promoted": list(self.promoted), "best": self.best,
                "pruned": [{"alpha": a, "reason": r} for a, r in self.pruned.items()]}


def promote(candidates: Sequence[Candidate], *, keep: str = "eta", eta: float = 2.0,
            margin: float = 2.0, baselines: Sequence[float] = BASELINES) -> Promotion:
    """Which α go on to the next rung (see the module docstring).

    A candidate whose signal is not finite ranks last. Ties keep the order given.
    """
    if keep not in ("eta", "can_be_best"):
        raise ValueError(f"keep must be 'eta' or 'can_be_best', got {keep!r}")
    if not candidates:
        return Promotion([])

    def key(c: Candidate) -> float:
        return c.value if math.isfinite(c.value) else math.inf

    ranked = sorted(candidates, key=key)
    best = ranked[0]
    if keep == "eta":
        # the baselines go on anyway: the rule ranks the other α
        others = [c for c in ranked if c.alpha not in baselines]
        n_keep = max(1, math.ceil(len(others) / eta))
        kept = {c.alpha for c in others[:n_keep]}
        why = f"not in the best {n_keep} of {len(others)} by the signal (eta = {eta:g})"
    else:
        def reachable(c: Candidate) -> bool:
            spread = margin * math.hypot(_finite(c.se), _finite(best.se))
            return key(c) - key(best) <= spread

        kept = {c.alpha for c in ranked if reachable(c)}
        why = f"signal more than {margin:g} SE above the best α's ({best.value:.4g})"
    kept |= {c.alpha for c in candidates if c.alpha in baselines}
    promoted = [c.alpha for c in candidates if c.alpha in kept]
    pruned = {c.alpha: why for c in candidates if c.alpha not in kept}
    return Promotion(promoted, pruned, best.alpha)


@dataclass(frozen=True)
class Comparison:
    """The sequential rule's comparison of a cell's best with one other α."""

    alpha: float
    #: e-values against "p_best ≤ p_α" (evidence for the best) and "p_α ≤ p_best"
    e_best: float
    e_alpha: float
    #: the largest each could still reach by the cap
    reachable_best: float
    reachable_alpha: float
    verdict: str

    def to_json(self) -> dict[str, Any]:
        return {"alpha": self.alpha, "e_best": _rounded(self.e_best),
                "e_alpha": _rounded(self.e_alpha),
                "reachable_best": _rounded(self.reachable_best),
                "reachable_alpha": _rounded(self.reachable_alpha), "verdict": self.verdict}


@dataclass(frozen=True)
class StopDecision:
    """A cell's evaluation after a round: who goes on, who stopped with P(p_α > p_best)."""

    after_trials: int
    best: float | None
    go_on: list[float]
    stopped: dict[float, float]
    #: P(p_α > p_best) of every α that took part (0.5 for the best)
    prob_better: dict[float, float] = field(default_factory=dict)
    #: only the best is left: no other α runs more trials
    decided: bool = False
    #: ``bayesian`` (:func:`stop_round`) or ``sequential`` (:func:`stop_round_sequential`)
    rule: str = "bayesian"
    #: the sequential rule: the family-wise error per cell, each one-sided test's level, the
    #: comparisons of the best with the other α
    error: float | None = None
    level: float | None = None
    comparisons: list[Comparison] = field(default_factory=list)
    #: why each stopped α stopped (the sequential rule)
    reasons: dict[float, str] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        out = {"after_trials": self.after_trials, "best": self.best, "go_on": self.go_on,
               "decided": self.decided, "rule": self.rule,
               "stopped": [{"alpha": a, "p": round(p, 6),
                            **({"reason": self.reasons[a]} if a in self.reasons else {})}
                           for a, p in self.stopped.items()],
               "prob_better": [{"alpha": a, "p": round(p, 6)}
                               for a, p in self.prob_better.items()]}
        if self.rule == "sequential":
            out.update({"error": self.error, "level": self.level,
                        "e_threshold": _rounded(1 / self.level) if self.level else None,
                        "comparisons": [c.to_json() for c in self.comparisons]})
        return out


def stop_round(counts: Mapping[float, CheckpointStats], *, after_trials: int,
               threshold: float, best_to_cap: bool = True) -> StopDecision:
    """Stop the α that cannot be the cell's best. Once the best is alone the cell is decided:
    the best runs on to the cap (``best_to_cap``, so its rate — what plateau verdicts and
    comparisons across cells read — keeps the full grid's precision) or stops too.

    ``counts``: α → successes and trials of its chosen checkpoint, for the α still running.
    """
    if not counts:
        return StopDecision(after_trials, None, [], {})
    names = {f"{i}": alpha for i, alpha in enumerate(counts)}
    decision = prune({n: counts[a] for n, a in names.items()}, threshold=threshold)
    prob = {names[n]: p for n, p in decision.prob_better.items()}
    best = names[decision.best]
    go_on = [names[n] for n in decision.kept]
    stopped = {names[n]: prob[names[n]] for n in decision.dropped}
    decided = len(go_on) == 1
    if decided and not best_to_cap:
        # the best stops too; its p is how likely the strongest other α beats it
        others = [p for a, p in prob.items() if a != best]
        stopped[best] = max(others, default=0.0)
        go_on = []
    return StopDecision(after_trials, best, go_on, stopped, prob, decided)


#: the sequential verdicts of a comparison (the best first), as the decision records them
_VERDICTS = {sequential.FIRST: "best better", sequential.SECOND: "α better",
             sequential.UNDECIDABLE: "undecidable", sequential.OPEN: "open"}
#: e-values are written up to e^690 (about 1e300), within what a JSON float holds
_LOG_E_MAX = 690.0


def stop_round_sequential(counts: Mapping[float, CheckpointStats], *, after_trials: int,
                          cap: int, error: float, n_alphas: int | None = None,
                          best_to_cap: bool = True) -> StopDecision:
    """Stop the α whose comparison with the cell's best is decided against it or cannot be
    decided by ``cap`` trials (:mod:`cotrainctl.analysis.sequential`); the cell is decided
    once the best is alone, as in :func:`stop_round`.

    ``counts``: α → successes and trials of the α still running, all after the same
    ``after_trials`` trials of the same evaluation set. ``error``: the family-wise error per
    cell, split over the comparisons of ``n_alphas`` α (default: those in ``counts``; give
    every α of the cell that is evaluated, so that the split stays the same round after
    round). ``p`` of a stopped α is its posterior P(p_α > p_best), for the reports.
    """
    if not counts:
        return StopDecision(after_trials, None, [], {}, rule="sequential", error=error)
    if any(c.trials != after_trials for c in counts.values()):
        raise ValueError(f"every running α must have {after_trials} trials, got "
                         f"{ {a: c.trials for a, c in counts.items()} }")
    level = sequential.level_per_test(error, max(2, n_alphas or len(counts)))
    best = _best(counts)
    prob = {a: 0.5 if a == best else prob_greater(c, counts[best]) for a, c in counts.items()}
    comparisons, stopped, reasons = [], {}, {}
    for alpha, stats in counts.items():
        if alpha == best:
            continue
        found = sequential.decide(counts[best].successes, stats.successes, after_trials,
                                  cap=cap, level=level)
        verdict = int(found.verdict)
        comparisons.append(Comparison(
            alpha, _exp(found.log_e_first), _exp(found.log_e_second),
            _exp(found.reachable_first), _exp(found.reachable_second), _VERDICTS[verdict]))
        if verdict in (sequential.FIRST, sequential.UNDECIDABLE):
            stopped[alpha] = prob[alpha]
            reasons[alpha] = (f"decided: the best α ({best:g}) is better (e ≥ {1 / level:.4g})"
                              if verdict == sequential.FIRST else
                              f"cannot be decided within the cap of {cap} trials")
    go_on = [a for a in counts if a not in stopped]
    decided = go_on == [best]
    if decided and not best_to_cap:
        stopped[best] = max((p for a, p in prob.items() if a != best), default=0.0)
        reasons[best] = "the cell is decided"
        go_on = []
    return StopDecision(after_trials, best, go_on, stopped, prob, decided, rule="sequential",
                        error=error, level=level, comparisons=comparisons, reasons=reasons)


def _exp(log_value: Any) -> float:
    return math.exp(min(float(log_value), _LOG_E_MAX))


def _rounded(value: float) -> float:
    return float(f"{value:.6g}")



# -- simulation ---------------------------------------------------------------------------
@dataclass(frozen=True)
class FamilyOutcome:
    """One simulated family under the full grid and the adaptive rules."""

    true_best: float
    full_best: float
    adaptive_best: float
    true_best_kept: bool
    full_steps: int
    adaptive_steps: int
    full_trials: int
    adaptive_trials: int
    #: successes and trials of the chosen α, full grid then adaptive
    full_counts: CheckpointStats = CheckpointStats(0, 0)
    adaptive_counts: CheckpointStats = CheckpointStats(0, 0)
    #: the cheapest plan of this design that keeps the answer (:func:`oracle_cost`)
    oracle_steps: int = 0
    oracle_trials: int = 0


def oracle_cost(alphas: Sequence[float], final: Mapping[float, float], *, steps: int,
                rung_fractions: Sequence[float], trials: int, rounds: Sequence[int],
                protected: Sequence[float] = ()) -> tuple[int, int]:
    """Training steps and trials of the cheapest plan any promotion and stopping rule of this
    design can reach: a rule that knew every α's final success would still train the
    baselines, the protected α and the best α to the end and every other α to the first rung,
    and run one first evaluation round of every fully trained α (a stop gate decides only after
    it) and every trial of the best. Savings beyond this need another design."""
    best = max(alphas, key=lambda a: final[a])
    full = {a for a in alphas if a in BASELINES or a in protected or a == best}
    first_rung = max(1, round(min(rung_fractions) * steps)) if rung_fractions else steps
    first_round = round_boundaries(trials, rounds)[0]
    spent_steps = sum(steps if a in full else first_rung for a in alphas)
    spent_trials = trials + first_round * (len(full) - 1)
    return spent_steps, spent_trials


def simulate_family(
    alphas: Sequence[float], success: Callable[[float, float], float],
    signal: Callable[[float, float, np.random.Generator], tuple[float, float]],
    rng: np.random.Generator, *, steps: int, rung_fractions: Sequence[float], trials: int,
    rounds: Sequence[int], threshold: float, keep: str = "eta", eta: float = 2.0,
    margin: float = 2.0, best_to_cap: bool = True, protected: Sequence[float] = (),
    rule: str = "bayesian", error: float = 0.05,
) -> FamilyOutcome:
    """One family under both plans.

    Args:
        alphas: The family's α.
        success: (α, fraction of training done) → true success rate of the trained policy.
        signal: (α, fraction, rng) → the rank signal and its SE measured at a rung.
        rng: Draws the trial outcomes (the same trials for both plans) and the signals.
        steps: Training steps of one full run.
        rung_fractions: Rungs below the full run, as fractions of ``steps``.
        trials: The cap of trials per α (the full grid runs all of them).
        rounds: Trials per stopping round (scaled to ``trials``).
        threshold: The stopping threshold.
        keep, eta, margin: The promotion rule.
        best_to_cap: Whether a decided cell's best runs on to the cap (:func:`stop_round`).
        protected: α besides the baselines that are never ranked and train to the end
            (``sweep.adaptive.protect``).
        rule, error: The stopping rule, ``bayesian`` (:func:`stop_round`, ``threshold``) or
            ``sequential`` (:func:`stop_round_sequential`, ``error``).
    """
    final = {a: success(a, 1.0) for a in alphas}
    outcomes = {a: rng.random(trials) < final[a] for a in alphas}
    full_counts = {a: CheckpointStats(int(outcomes[a].sum()), trials) for a in alphas}
    full_best = _best(full_counts)
    alive = list(alphas)
    trained = dict.fromkeys(alphas, 0)
    for fraction in sorted(rung_fractions):
        at = max(1, round(fraction * steps))
        for a in alive:
            trained[a] = at
        measured = []
        for a in alive:
            value, se = signal(a, fraction, rng)
            measured.append(Candidate(a, value, se))
        alive = promote(measured, keep=keep, eta=eta, margin=margin,
                        baselines=(*BASELINES, *protected)).promoted
    for a in alive:
        trained[a] = steps
    done = dict.fromkeys(alive, 0)
    running = list(alive)
    beaten: set[float] = set()  # α stopped as unlikely to be the best
    for end in round_boundaries(trials, rounds):
        for a in running:
            done[a] = end
        counts = {a: CheckpointStats(int(outcomes[a][:end].sum()), end) for a in running}
        if rule == "sequential":
            decision = stop_round_sequential(counts, after_trials=end, cap=trials,
                                             error=error, n_alphas=len(alive),
                                             best_to_cap=best_to_cap)
        else:
            decision = stop_round(counts, after_trials=end, threshold=threshold,
                                  best_to_cap=best_to_cap)
        beaten |= {a for a in decision.stopped if a != decision.best}
        running = decision.go_on
        if not running:
            break
    counts = {a: CheckpointStats(int(outcomes[a][:done[a]].sum()), done[a]) for a in alive}
    adaptive_best = _best(counts)
    true_best = max(alphas, key=lambda a: final[a])
    oracle_steps, oracle_trials = oracle_cost(
        alphas, final, steps=steps, rung_fractions=rung_fractions, trials=trials,
        rounds=rounds, protected=protected)
    return FamilyOutcome(
        true_best=true_best, full_best=full_best, adaptive_best=adaptive_best,
        true_best_kept=true_best in alive and true_best not in beaten,
        full_steps=steps * len(alphas), adaptive_steps=sum(trained.values()),
        full_trials=trials * len(alphas), adaptive_trials=sum(done.values()),
        full_counts=full_counts[full_best], adaptive_counts=counts[adaptive_best],
        oracle_steps=oracle_steps, oracle_trials=oracle_trials)


def _best(counts: Mapping[float, CheckpointStats]) -> float:
    return max(counts, key=lambda a: (counts[a].rate, counts[a].trials))


def _finite(value: float) -> float:
    return value if math.isfinite(value) else 0.0


# -- what a sweep spent and saved -----------------------------------------------------------
#: a stopped α whose posterior probability of beating its cell's best exceeds this could
#: change the cell's best α were its trials run
CHANGE_P = 0.01


@dataclass
class KindHours:
    """Attempt hours of one kind's tasks, split by where they ran (``device`` param)."""

    kind: str
    tasks: int = 0
    cpu_hours: float = 0.0
    gpu_hours: float = 0.0


@dataclass
class ComputeSummary:
    """A sweep's spending and what adaptive selection and stopping left out.

    Attributes:
        kinds: Attempt hours per kind.
        policies: Final training tasks (one per α and cell).
        steps_run, steps_full: Training steps run, and those the full grid runs (every policy
            to ``steps``).
        trials_run, trials_full: Evaluation trials run, and the cap (trials × checkpoints of
            every final evaluation; pruned policies at the cap too).
        pruned: Policies whose training stopped at a rung: (label, at_step, reason).
        stopped: Evaluations that stopped before the cap: (label, after_trials, p).
        could_change: Stopped evaluations with p > :data:`CHANGE_P`.
    """

    kinds: list[KindHours] = field(default_factory=list)
    policies: int = 0
    steps_run: int = 0
    steps_full: int = 0
    trials_run: int = 0
    trials_full: int = 0
    pruned: list[tuple[str, int, str]] = field(default_factory=list)
    stopped: list[tuple[str, int, float]] = field(default_factory=list)
    could_change: list[tuple[str, int, float]] = field(default_factory=list)

    @property
    def adaptive(self) -> bool:
        return bool(self.pruned or self.stopped or self.steps_run < self.steps_full)


def compute_summary(rows: Sequence[Mapping[str, Any]]) -> ComputeSummary:
    """:class:`ComputeSummary` of a sweep's task rows (id, kind, state, label, params, summary,
    seconds). A training rung (``stop_at`` set) and an intermediate evaluation round (``upto``
    set) count in the hours; the steps and trials are those of the final tasks, which hold the
    cumulative counts."""
    out = ComputeSummary()
    hours: dict[str, KindHours] = {}
    for row in rows:
        params, summary = row.get("params") or {}, row.get("summary") or {}
        entry = hours.setdefault(row["kind"], KindHours(row["kind"]))
        entry.tasks += 1
        if str(params.get("device", "cpu")).startswith("cuda"):
            entry.gpu_hours += float(row.get("seconds") or 0.0) / 3600
        else:
            entry.cpu_hours += float(row.get("seconds") or 0.0) / 3600
        if row["kind"] == "train" and params.get("stop_at") is None and "steps" in params:
            out.policies += 1
            steps = int(params["steps"])
            out.steps_full += steps
            pruned = summary.get("pruned")
            out.steps_run += int(pruned["at_step"]) if pruned else steps
            if pruned:
                out.pruned.append((row.get("label", ""), int(pruned["at_step"]),
                                   str(pruned.get("reason", ""))))
    checkpoints = [len(r["summary"].get("per_checkpoint") or {}) for r in rows
                   if r["kind"] == "eval" and (r.get("summary") or {}).get("per_checkpoint")]
    usual = max(1, int(np.median(checkpoints))) if checkpoints else 1
    for row in rows:
        params, summary = row.get("params") or {}, row.get("summary") or {}
        if row["kind"] != "eval" or params.get("upto") is not None or "trials" not in params:
            continue
        per = summary.get("per_checkpoint") or {}
        out.trials_full += int(params["trials"]) * (len(per) or usual)
        out.trials_run += sum(int(c.get("n", 0)) for c in per.values())
        stopped = summary.get("stopped")
        if stopped:
            item = (row.get("label", ""), int(stopped["after_trials"]), float(stopped["p"]))
            out.stopped.append(item)
            if item[2] > CHANGE_P:
                out.could_change.append(item)
    out.kinds = sorted(hours.values(), key=lambda k: k.kind)
    return out
