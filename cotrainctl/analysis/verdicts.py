"""The claim rule: the types of a checked claim, how its comparisons combine into a verdict,
and the comparison of two success rates that most claims are made of.

A comparison of success rates counts when the difference exceeds ``SEPARATION_FACTOR`` (2)
standard errors of the difference (SEs from the smoothed rates p̃ = (s + 1)/(n + 2)). A claim
of *no gain* ("CFG with w > 0 does not improve on vanilla") holds when the difference's upper
2-SE bound lies below :data:`NO_GAIN_MARGIN`, the same equivalence margin the plateau test uses
per decade of |D_S|, and fails when the difference lies above 0 beyond 2 SE. A claim holds
when none of its comparisons fails and those that hold are not a minority of its comparisons;
it fails when none holds and those that fail are not a minority; otherwise it is undecided
(a claim whose comparisons both hold and fail is undecided and says so). Pure functions.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from cotrainctl.analysis.alpha import Pooled
from cotrainctl.analysis.stats import (
    PLATEAU_MAX_RISE,
    SEPARATION_FACTOR,
    Difference,
    rate_difference,
    rate_variance,
    trials_to_separate,
)

HOLDS = "holds"
FAILS = "fails"
UNDECIDED = "undecided"
NOT_TESTABLE = "not testable"
#: A difference of success rates below this (upper 2-SE bound) is "no gain".
NO_GAIN_MARGIN = PLATEAU_MAX_RISE

RULE_SENTENCE = (
    "A claim holds when none of its comparisons fails and those that hold are not a minority "
    "of its comparisons, fails when none holds and those that fail are not a minority, and is "
    "undecided otherwise (also when some hold and some fail)."
)


@dataclass(frozen=True)
class Evidence:
    """One comparison behind a claim.

    Attributes:
        scope: What is compared, e.g. ``"|D_T|=10, |D_S|=500"``.
        verdict: :data:`HOLDS`, :data:`FAILS` or :data:`UNDECIDED` for this comparison.
        text: The numbers, readable.
        estimate: The compared quantity (difference, slope or exponent).
        se: Its standard error (for exponents: half the 95% bootstrap interval's width / 1.96).
        needed: For an undecided comparison, what would decide it; empty otherwise.
        needed_count: The trials (per policy compared) or fit points that would decide it;
            None when decided or when no amount would.
    """

    scope: str
    verdict: str
    text: str
    estimate: float
    se: float
    needed: str = ""
    needed_count: int | None = None


@dataclass(frozen=True)
class Claim:
    """One claim of the paper and what the sweep says about it.

    Attributes:
        key: ``"a"``, ``"b"``, …
        statement: The claim.
        verdict: :data:`HOLDS`, :data:`FAILS`, :data:`UNDECIDED` or :data:`NOT_TESTABLE`.
        summary: Why this verdict: the comparisons counted by verdict, or, for a claim not
            testable, what the sweep would need.
        evidence: The comparisons behind the verdict.
        recipe: The shipped recipe whose sweep decides the claim at the paper's scale.
    """

    key: str
    statement: str
    verdict: str
    summary: str
    evidence: tuple[Evidence, ...] = ()
    recipe: str = ""


def not_testable(key: str, statement: str, needs: str, recipe: str = "") -> Claim:
    """A claim the sweep lacks the cells for; the summary says what it needs (and where)."""
    where = f" ({recipe} has them)" if recipe else ""
    return Claim(key, statement, NOT_TESTABLE, f"not testable in this sweep: needs {needs}{where}",
                 recipe=recipe)


def combine(evidence: Sequence[Evidence], require_all: bool = False) -> str:
    """The claim's verdict from its comparisons (the rule of :data:`RULE_SENTENCE`).

    With ``require_all``: holds when every comparison holds, fails when any fails, undecided
    otherwise (the power-law claim, whose exponents must all be negative).
    """
    verdicts = [e.verdict for e in evidence]
    holds, fails, total = verdicts.count(HOLDS), verdicts.count(FAILS), len(verdicts)
    if require_all:
        if fails:
            return FAILS
        return HOLDS if verdicts and holds == total else UNDECIDED
    if holds and not fails and 2 * holds >= total:
        return HOLDS
    if fails and not holds and 2 * fails >= total:
        return FAILS
    return UNDECIDED


def summary(evidence: Sequence[Evidence]) -> str:
    """One sentence counting the comparisons by verdict, e.g. ``"3 comparisons: 1 fails,
    2 undecided"``."""
    counts = {v: sum(1 for e in evidence if e.verdict == v) for v in (HOLDS, FAILS, UNDECIDED)}
    parts = [f"{n} {verdict_name}" for verdict_name, n in counts.items() if n]
    noun = "comparison" if len(evidence) == 1 else "comparisons"
    return f"{len(evidence)} {noun}: " + ", ".join(parts)


def decided(key: str, statement: str, evidence: Sequence[Evidence], recipe: str = "",
            require_all: bool = False) -> Claim:
    """A claim from its comparisons: the verdict by :func:`combine`, the count as summary."""
    return Claim(key, statement, combine(evidence, require_all), summary(evidence),
                 tuple(evidence), recipe)


def count_text(count: int) -> str:
    """A trial count for people: exact below 1000, else two significant digits (≈ 92,000)."""
    if count < 1000:
        return str(count)
    digits = len(str(count)) - 2
    return f"{round(count, -digits):,}"


def now_text(now: Sequence[int]) -> str:
    """``"now 200 each"`` or ``"now 200, 120"``."""
    if len(set(now)) == 1:
        return f"now {now[0]} each"
    return "now " + ", ".join(str(n) for n in now)


def sizes_text(values: Sequence[int]) -> str:
    """``{10, 50}``."""
    return "{" + ", ".join(str(v) for v in sorted(set(values))) + "}"


def rate_text(pooled: Pooled) -> str:
    """``0.420 ± 0.049 (n=100, 2 seeds)``."""
    seeds = f"{pooled.n_seeds} seed" + ("" if pooled.n_seeds == 1 else "s")
    return f"{pooled.success:.3f} ± {pooled.se:.3f} (n={pooled.n_trials}, {seeds})"


def signed(difference: Difference) -> str:
    """``+0.120 ± 0.045``."""
    return f"{difference.value:+.3f} ± {difference.se:.3f}"


def verdict_of(difference: Difference) -> str:
    """Holds above 0 beyond 2 SE, fails below, undecided in between."""
    if difference.positive:
        return HOLDS
    if difference.negative:
        return FAILS
    return UNDECIDED


def no_gain_verdict(difference: Difference) -> str:
    """For a claim of no gain: holds when the upper 2-SE bound is below :data:`NO_GAIN_MARGIN`,
    fails when the difference is above 0 beyond 2 SE, undecided in between."""
    if not difference.known:
        return UNDECIDED
    if difference.positive:
        return FAILS
    if difference.value + SEPARATION_FACTOR * difference.se < NO_GAIN_MARGIN:
        return HOLDS
    return UNDECIDED


def trials_needed(
    verdict: str, variances: Sequence[float], difference: float, now: Sequence[int]
) -> tuple[str, int | None]:
    """What would decide an undecided difference of success rates, in trials per policy."""
    if verdict != UNDECIDED:
        return "", None
    needed = trials_to_separate(variances, difference)
    if needed is None:
        return (
            "the observed rates are equal: more trials at these rates cannot decide it "
            "(the policies need to differ, e.g. more training)",
            None,
        )
    return (
        f"≈ {count_text(needed)} trials for each of the {len(now)} rates compared "
        f"({now_text(now)}), if the rates stay as observed",
        needed,
    )


def rate_comparison(
    scope: str, first_name: str, first: Pooled, second_name: str, second: Pooled,
    no_gain: bool = False,
) -> Evidence:
    """``first`` beats ``second`` (or, with ``no_gain``, does not improve on it), as evidence.

    Args:
        scope: What the two rates are, e.g. the cell.
        first_name: Name of the first rate (the one claimed better, or claimed no better).
        first: Its pooled trials.
        second_name: Name of the second.
        second: Its pooled trials.
        no_gain: Decide "first is no better than second" (:func:`no_gain_verdict`) instead of
            "first is better" (:func:`verdict_of`).
    """
    difference = rate_difference(first.n_success, first.n_trials, second.n_success,
                                 second.n_trials)
    verdict = no_gain_verdict(difference) if no_gain else verdict_of(difference)
    variances = [rate_variance(p.n_success, p.n_trials) for p in (first, second)]
    if no_gain and verdict == UNDECIDED:
        # the difference would be decided once its upper bound falls below the margin
        target = (NO_GAIN_MARGIN - difference.value if difference.value < NO_GAIN_MARGIN
                  else difference.value)  # else: until it fails
        needed, count = trials_needed(verdict, variances, target,
                                      (first.n_trials, second.n_trials))
    else:
        needed, count = trials_needed(verdict, variances, difference.value,
                                      (first.n_trials, second.n_trials))
    bound = (f"upper 2-SE bound {difference.value + SEPARATION_FACTOR * difference.se:+.3f}, "
             f"no gain needs it below +{NO_GAIN_MARGIN:g}" if no_gain
             else f"2 SE = {SEPARATION_FACTOR * difference.se:.3f}")
    text = (f"{first_name}: {rate_text(first)} vs {second_name}: {rate_text(second)}; "
            f"Δ = {signed(difference)} ({bound})")
    return Evidence(scope, verdict, text, difference.value, difference.se, needed, count)
