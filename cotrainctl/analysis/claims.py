"""The paper's four claims, checked on one sweep: each holds, fails, is undecided or not testable.

The claims (of plain vanilla cotraining, simulated evaluations unless a sweep has only real ones):

a. Cotraining beats target-only at the smallest |D_T|: best cotrained α (0 < α < 1) vs α = 1,
   per |D_S|.
b. The gain (best cotrained − target-only) shrinks as |D_T| grows: the gain at the smallest vs
   the largest |D_T| of each |D_S| both have.
c. Success plateaus in |D_S|: the plateau test of :func:`~cotrainctl.analysis.scaling.plateau_curves`
   read by :func:`~cotrainctl.analysis.stats.plateau_verdict`, per |D_T|.
d. The power-law exponents of the target test loss and action MSE in |D_S| and |D_T| are
   negative: :func:`~cotrainctl.analysis.scaling.power_law_summary`, with bootstrap intervals.

Every comparison uses the report's separation rule: a difference counts when it exceeds
``SEPARATION_FACTOR`` (2) standard errors of the difference (success rates: SEs from the smoothed
rates p̃ = (s + 1)/(n + 2)). An undecided comparison says how many trials (or seeds) would decide
it if the observed rates stayed as they are. Pure functions on the results; no plotting.
"""

from __future__ import annotations

import math
from collections import defaultdict
from collections.abc import Sequence

from cotrainctl.analysis.alpha import AlphaCell, Pooled, alpha_cells, is_plain
from cotrainctl.analysis.claims_configs import configuration_claims
from cotrainctl.analysis.results import PolicyResult, SweepResults
from cotrainctl.analysis.scaling import METRICS, PlateauCurve, plateau_curves, power_law_summary
from cotrainctl.analysis.stats import (
    PLATEAU_MAX_RISE,
    SEPARATION_FACTOR,
    Difference,
    difference_se,
    plateau_verdict,
    rate_difference,
    rate_variance,
)
from cotrainctl.analysis.verdicts import (
    FAILS,
    HOLDS,
    NOT_TESTABLE,  # noqa: F401  (re-exported: the verdicts are read from this module too)
    UNDECIDED,
    Claim,
    Evidence,
    combine,
    count_text,
    decided,
    not_testable,
    rate_comparison,
    rate_text,
    signed,
    sizes_text,
    summary,
    trials_needed,
    verdict_of,
)

#: A joint power-law fit needs this many points before its interval is read as decisive.
MIN_POWER_LAW_POINTS = 6
METRIC_NAMES = {"test_loss": "target test loss", "action_mse": "target action MSE"}
#: The recipe that decides the scaling claims at the paper's scale.
SCALING_RECIPE = "recipes/paper/sim_sim_scaling.yaml"


STATEMENTS = {
    "a": "cotraining beats target-only at the smallest |D_T|",
    "b": "the gain of cotraining over target-only shrinks as |D_T| grows",
    "c": "success plateaus in |D_S| (stops rising)",
    "d": "the power-law exponents of the target metrics in |D_S| and |D_T| are negative",
    "e": "more target data raises the plateau (best success at the largest |D_S|)",
    "f": "cotraining is worth more target data than it has (paper: 2–3×): the "
         "equivalent-target-data multiplier exceeds 1",
}


def _not_testable(key: str, needs: str) -> Claim:
    return not_testable(key, STATEMENTS[key], needs, SCALING_RECIPE)


# -- the policies the claims use --------------------------------------------------------------
def claim_cells(policies: Sequence[PolicyResult]) -> list[AlphaCell]:
    """Plain vanilla cells; simulated evaluations, or real ones where a sweep has only those."""
    cells = alpha_cells(policies, where=is_plain)
    simulated = [c for c in cells if not c.real]
    return simulated or cells


def _with_gain(cells: Sequence[AlphaCell]) -> list[AlphaCell]:
    """Cells that have both a cotrained α (0 < α < 1) and a target-only baseline."""
    return [
        c
        for c in cells
        if c.best_cotrained is not None and c.target_only is not None and c.target_only.n_trials
    ]


def _gain_pair(cell: AlphaCell) -> tuple[Pooled, Pooled]:
    """The best cotrained α's and the target-only baseline's pooled trials of a cell."""
    best, base = cell.best_cotrained, cell.target_only
    if best is None or base is None:
        raise ValueError(f"cell |D_T|={cell.target_demos}, |D_S|={cell.sim_demos} has no gain")
    return best.pooled, base


def _gain(cell: AlphaCell) -> Difference:
    """Best cotrained − target-only success of a cell, with its SE."""
    best, base = _gain_pair(cell)
    return rate_difference(best.n_success, best.n_trials, base.n_success, base.n_trials)


def _gain_variances(cell: AlphaCell) -> list[float]:
    """The per-trial variances of the two rates of a cell's gain."""
    return [rate_variance(p.n_success, p.n_trials) for p in _gain_pair(cell)]


def _gain_trials(cell: AlphaCell) -> list[int]:
    """The trials of the two rates of a cell's gain."""
    return [p.n_trials for p in _gain_pair(cell)]


# -- a. cotraining beats target-only ----------------------------------------------------------
def _difference_evidence(scope: str, text: str, difference: Difference,
                         variances: Sequence[float], trials: Sequence[int]) -> Evidence:
    """A difference of success rates as evidence: its verdict by the separation rule (``text``
    gets its 2 SE), and while undecided the trials per policy that would decide it."""
    verdict = verdict_of(difference)
    needed, count = trials_needed(verdict, variances, difference.value, trials)
    return Evidence(
        scope=scope,
        verdict=verdict,
        text=f"{text} (2 SE = {SEPARATION_FACTOR * difference.se:.3f})",
        estimate=difference.value,
        se=difference.se,
        needed=needed,
        needed_count=count,
    )


def _beats_evidence(cell: AlphaCell) -> Evidence:
    best, base = cell.best_cotrained, cell.target_only
    assert best is not None and base is not None
    gain = _gain(cell)
    return _difference_evidence(
        f"|D_T|={cell.target_demos}, |D_S|={cell.sim_demos}",
        f"best cotrained α={best.alpha_label}: {rate_text(best.pooled)} vs target-only "
        f"{rate_text(base)}; Δ = {signed(gain)}",
        gain, _gain_variances(cell), (best.pooled.n_trials, base.n_trials),
    )


def cotraining_beats_target_only(cells: Sequence[AlphaCell]) -> Claim:
    """Claim a: at the smallest |D_T|, the best cotrained α beats α = 1, per |D_S|."""
    usable = _with_gain(cells)
    if not usable:
        return _not_testable(
            "a", "cotrained (0 < α < 1) and target-only (α = 1) policies of the same |D_T|"
        )
    smallest = min(c.target_demos for c in usable)
    evidence = tuple(_beats_evidence(c) for c in usable if c.target_demos == smallest)
    verdict = combine(evidence)
    return Claim("a", STATEMENTS["a"], verdict, summary(evidence), evidence, SCALING_RECIPE)


# -- b. the gain shrinks with |D_T| -----------------------------------------------------------
def _shrink_evidence(small: AlphaCell, large: AlphaCell) -> Evidence:
    small_gain, large_gain = _gain(small), _gain(large)
    shrink = Difference(
        small_gain.value - large_gain.value, difference_se(small_gain.se, large_gain.se)
    )
    return _difference_evidence(
        f"|D_S|={small.sim_demos}, |D_T| {small.target_demos} → {large.target_demos}",
        f"gain at |D_T|={small.target_demos}: {signed(small_gain)}; at "
        f"|D_T|={large.target_demos}: {signed(large_gain)}; shrinks by {signed(shrink)}",
        shrink, _gain_variances(small) + _gain_variances(large),
        _gain_trials(small) + _gain_trials(large),
    )


def gain_shrinks_with_target_data(cells: Sequence[AlphaCell]) -> Claim:
    """Claim b: per |D_S|, the gain at the smallest |D_T| exceeds the gain at the largest."""
    by_sim: dict[int, list[AlphaCell]] = defaultdict(list)
    for cell in _with_gain(cells):
        by_sim[cell.sim_demos].append(cell)
    pairs = {
        sim: (min(group, key=lambda c: c.target_demos), max(group, key=lambda c: c.target_demos))
        for sim, group in sorted(by_sim.items())
        if len({c.target_demos for c in group}) >= 2
    }
    if not pairs:
        present = [c.target_demos for c in _with_gain(cells)]
        return _not_testable(
            "b",
            "cotrained and target-only policies at two or more |D_T| with the same |D_S| "
            f"(this sweep has them at |D_T| ∈ {sizes_text(present) if present else '{}'})",
        )
    evidence = tuple(_shrink_evidence(small, large) for small, large in pairs.values())
    verdict = combine(evidence)
    return Claim("b", STATEMENTS["b"], verdict, summary(evidence), evidence, SCALING_RECIPE)


# -- c. plateau in |D_S| -----------------------------------------------------------------------
PLATEAU_VERDICTS = {"plateau": HOLDS, "falling": HOLDS, "rising": FAILS, "undecided": UNDECIDED}


def _plateau_needed(curve: PlateauCurve) -> tuple[str, int | None]:
    """Trials per |D_S| point at which the observed slope would be decided (SE ∝ 1/√n)."""
    test = curve.test
    assert test is not None
    targets = []
    if test.slope > 0:
        targets.append(test.slope / SEPARATION_FACTOR)  # rising: the interval above 0
    if test.slope < PLATEAU_MAX_RISE:
        targets.append((PLATEAU_MAX_RISE - test.slope) / SEPARATION_FACTOR)  # plateau
    trials = {size: p.n_trials for size, p in zip(curve.sim_demos, curve.best, strict=True)}
    mean_trials = sum(trials[s] for s in test.sizes) / len(test.sizes)
    if not targets or test.slope_se == 0:
        return "", None
    scale = (test.slope_se / max(targets)) ** 2
    needed = int(math.ceil(scale * mean_trials))
    return (
        f"≈ {count_text(needed)} trials per |D_S| point (now ≈ {mean_trials:.0f}), if the "
        "slope stays as observed",
        needed,
    )


def _plateau_evidence(curve: PlateauCurve) -> Evidence:
    test = curve.test
    assert test is not None
    reading = plateau_verdict(test)
    verdict = PLATEAU_VERDICTS[reading]
    low = test.slope - SEPARATION_FACTOR * test.slope_se
    high = test.slope + SEPARATION_FACTOR * test.slope_se
    text = (
        f"|D_S| ∈ {sizes_text(test.sizes)}: slope {test.slope:+.3f} ± {test.slope_se:.3f} per decade "
        f"of |D_S|, 2-SE interval [{low:+.3f}, {high:+.3f}] → {reading} (a plateau needs the "
        f"interval below +{PLATEAU_MAX_RISE:g} per decade, rising needs it above 0)"
    )
    needed, count = _plateau_needed(curve) if verdict == UNDECIDED else ("", None)
    return Evidence(
        scope=f"|D_T|={curve.target_demos}",
        verdict=verdict,
        text=text,
        estimate=test.slope,
        se=test.slope_se,
        needed=needed,
        needed_count=count,
    )


def _curves(cells: Sequence[AlphaCell], policies: list[PolicyResult],
            curves: Sequence[PlateauCurve] | None) -> Sequence[PlateauCurve]:
    """The sweep's plateau curves: ``curves`` when the caller computed them (each curve holds
    bootstrap intervals, so :func:`check_claims` computes them once for claims c, e and f)."""
    return plateau_curves(cells, policies) if curves is None else curves


def plateau_in_sim_data(cells: Sequence[AlphaCell], policies: list[PolicyResult],
                        curves: Sequence[PlateauCurve] | None = None) -> Claim:
    """Claim c: per |D_T|, best-α success vs log |D_S| over the largest sizes stops rising."""
    curves = [c for c in _curves(cells, policies, curves) if c.test is not None]
    if not curves:
        present = [c.sim_demos for c in cells]
        return _not_testable(
            "c",
            "two or more (better three) |D_S| values at one |D_T| "
            f"(this sweep has |D_S| ∈ {sizes_text(present) if present else '{}'})",
        )
    evidence = tuple(_plateau_evidence(c) for c in curves)
    verdict = combine(evidence)
    return Claim("c", STATEMENTS["c"], verdict, summary(evidence), evidence, SCALING_RECIPE)


# -- d. negative power-law exponents ----------------------------------------------------------
def _exponent_evidence(
    metric: str, name: str, value: float, interval: tuple[float, float], points: int, cells: int
) -> Evidence:
    low, high = interval
    label = f"{METRIC_NAMES[metric]}, exponent {name}"
    if not (math.isfinite(low) and math.isfinite(high)):
        return Evidence(
            label, UNDECIDED, f"{name} = {value:+.3f}, no bootstrap interval", value, math.nan
        )
    half_width = (high - low) / 2.0
    text = f"{name} = {value:+.3f}, 95% interval [{low:+.3f}, {high:+.3f}] ({points} points)"
    if points < MIN_POWER_LAW_POINTS:
        verdict = UNDECIDED
        text += f"; fewer than {MIN_POWER_LAW_POINTS} points, too few to read the interval"
    else:
        verdict = HOLDS if high < 0 else FAILS if low > 0 else UNDECIDED
    needed, count = "", None
    if verdict == UNDECIDED and value != 0:
        count = max(
            MIN_POWER_LAW_POINTS, int(math.ceil(points * (half_width / abs(value)) ** 2)) + 1
        )
        seeds = max(1, int(math.ceil(count / max(cells, 1))))
        needed = (
            f"≈ {count} fit points (now {points}): ≈ {seeds} seeds per (|D_T|, |D_S|) cell "
            f"over the {cells} cells, if the spread stays as observed"
        )
    return Evidence(label, verdict, text, value, half_width / 1.96, needed, count)


def negative_power_laws(
    policies: list[PolicyResult],
    metrics: Sequence[str] = METRICS,
    n_bootstrap: int = 1000,
    seed: int = 0,
    all_checkpoints: bool = False,
) -> Claim:
    """Claim d: the exponents a (|D_S|) and b (|D_T|) of every fitted metric are below 0.

    Holds when every exponent's bootstrap interval lies below 0, fails when one lies above 0,
    undecided otherwise (or with fewer than :data:`MIN_POWER_LAW_POINTS` points).
    """
    evidence: list[Evidence] = []
    problems: list[str] = []
    for metric in metrics:
        fitted = power_law_summary(policies, metric, n_bootstrap=n_bootstrap, seed=seed,
                                   all_checkpoints=all_checkpoints)
        fit = fitted.joint
        if fit is None:
            reason = fitted.problem if len(fitted.points.values) else "no values recorded"
            problems.append(f"{METRIC_NAMES[metric]}: {reason or 'no fit'}")
            continue
        cells = len(set(zip(fitted.points.sim_demos, fitted.points.target_demos, strict=True)))
        exponents = (("a (|D_S|)", fit.a, fit.a_ci), ("b (|D_T|)", fit.b, fit.b_ci))
        for name, value, interval in exponents:
            evidence.append(_exponent_evidence(metric, name, value, interval, fit.n_points, cells))
    if not evidence:
        return _not_testable(
            "d",
            "plain cotrained policies with a recorded target test loss or action MSE at two or "
            "more |D_S| and two or more |D_T| (at least 4 points); " + "; ".join(problems),
        )
    verdict = combine(evidence, require_all=True)
    summary_text = summary(evidence)
    if problems:
        summary_text += "; not fitted: " + "; ".join(problems)
    return Claim("d", STATEMENTS["d"], verdict, summary_text, tuple(evidence), SCALING_RECIPE)


# -- e. the plateau rises with |D_T| ------------------------------------------------------------
def plateau_rises_with_target_data(cells: Sequence[AlphaCell], policies: list[PolicyResult],
                                   curves: Sequence[PlateauCurve] | None = None) -> Claim:
    """Claim e: for consecutive |D_T|, best-α success at the largest |D_S| both have rises."""
    curves = [c for c in _curves(cells, policies, curves) if c.config == "vanilla"]
    by_eval: dict[bool, list[PlateauCurve]] = defaultdict(list)
    for curve in curves:
        by_eval[curve.real].append(curve)
    evidence = []
    for group in by_eval.values():
        group.sort(key=lambda c: c.target_demos)
        for small, large in zip(group, group[1:], strict=False):
            shared = set(small.sim_demos) & set(large.sim_demos)
            if not shared:
                continue
            size = max(shared)
            low = small.best[small.sim_demos.index(size)]
            high = large.best[large.sim_demos.index(size)]
            evidence.append(rate_comparison(
                f"|D_S|={size}, |D_T| {small.target_demos} → {large.target_demos}",
                f"best α at |D_T|={large.target_demos}", high,
                f"at |D_T|={small.target_demos}", low,
            ))
    if not evidence:
        present = [c.target_demos for c in cells]
        return _not_testable(
            "e", "cotrained cells at two or more |D_T| sharing a |D_S| "
                 f"(this sweep has |D_T| ∈ {sizes_text(present) if present else '{}'})")
    return decided("e", STATEMENTS["e"], evidence, SCALING_RECIPE)


# -- f. the equivalent-target-data multiplier -----------------------------------------------------
def _multiplier_evidence(curve: PlateauCurve) -> Evidence | None:
    """The multiplier at the curve's largest |D_S| that has one, with its bootstrap interval
    (None with fewer than two target-only sizes: one size cannot be inverted)."""
    if sum(1 for p in curve.target_only.values() if p.n_trials) < 2:
        return None
    for index in reversed(range(len(curve.sim_demos))):
        found = curve.equivalent[index]
        interval = curve.equivalent_interval[index] if curve.equivalent_interval else None
        if found is None or interval is None or math.isnan(interval[0]):
            continue
        low, high = interval
        verdict = HOLDS if low > 1 else FAILS if high < 1 else UNDECIDED
        prefix = {"lower": "≥ ", "upper": "≤ "}.get(found.bound, "")
        upper = "∞)" if math.isinf(high) else f"{high:.2f}]"
        text = (f"best cotrained success {found.success:.3f} = target-only at "
                f"|D_T| ≈ {found.equivalent_target_demos:.0f}: multiplier {prefix}"
                f"{found.multiplier:.2f}, 95% interval [{low:.2f}, {upper} (holds when the "
                "interval lies above 1)")
        sizes = sorted(curve.target_only)
        needed = ""
        if verdict == UNDECIDED:
            needed = ("more trials per policy, or target-only arms beyond "
                      f"|D_T|={sizes[-1]}" if math.isinf(high) else "more trials per policy")
        return Evidence(f"|D_T|={curve.target_demos}, |D_S|={curve.sim_demos[index]}",
                        verdict, text, found.multiplier, math.nan, needed)
    return None


def multiplier_above_one(cells: Sequence[AlphaCell], policies: list[PolicyResult],
                         curves: Sequence[PlateauCurve] | None = None) -> Claim:
    """Claim f: per |D_T|, at its largest |D_S|, the multiplier's interval lies above 1."""
    curves = [c for c in _curves(cells, policies, curves) if c.config == "vanilla"]
    evidence = [e for e in (_multiplier_evidence(c) for c in curves) if e is not None]
    if not evidence:
        return _not_testable(
            "f", "target-only (α = 1) policies at two or more |D_T| beside cotrained cells")
    return decided("f", STATEMENTS["f"], evidence, SCALING_RECIPE)


def check_claims(
    results: SweepResults, metrics: Sequence[str] = METRICS, n_bootstrap: int = 1000,
    all_checkpoints: bool = False,
) -> list[Claim]:
    """The four claims (a–d) on one sweep's results.

    Args:
        results: The sweep's results.
        metrics: The offline metrics claim d fits.
        n_bootstrap: Bootstrap resamples of the power-law intervals.
        all_checkpoints: Fit claim d's power laws over every checkpoint of each policy (as
            the paper does) instead of the chosen one.

    Returns:
        The claims in key order: the scaling claims a–f of this module, then the claims about
        configurations of :mod:`cotrainctl.analysis.claims_configs`.
    """
    plain = [p for p in results.policies if is_plain(p)]
    cells = claim_cells(plain)
    curves = plateau_curves(cells, plain)
    return [
        cotraining_beats_target_only(cells),
        gain_shrinks_with_target_data(cells),
        plateau_in_sim_data(cells, plain, curves),
        negative_power_laws(plain, metrics=metrics, n_bootstrap=n_bootstrap,
                            all_checkpoints=all_checkpoints),
        plateau_rises_with_target_data(cells, plain, curves),
        multiplier_above_one(cells, plain, curves),
        *configuration_claims(results.policies),
    ]
