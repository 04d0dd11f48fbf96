"""The paper's claims on fabricated sweeps: holds, fails, undecided and not testable."""

from __future__ import annotations

import numpy as np
import pytest

from cotrainctl.analysis.claims import (
    FAILS,
    HOLDS,
    NOT_TESTABLE,
    UNDECIDED,
    check_claims,
    claim_cells,
    cotraining_beats_target_only,
    gain_shrinks_with_target_data,
    negative_power_laws,
    plateau_in_sim_data,
)
from cotrainctl.analysis.results import PolicyResult, SweepResults
from cotrainctl.analysis.stats import rate_variance, trials_to_separate
from cotrainctl.settings.coords import CellCoords


def _pair(make_policy, target, sim, cotrained, target_only, n_trials=100):
    """A cotrained policy (α = 0.5) and its target-only (α = 1) baseline in one cell."""
    return [
        make_policy(target, sim, 0.5, cotrained, n_trials),
        make_policy(target, sim, 1.0, target_only, n_trials),
    ]


def _claim_a(policies):
    return cotraining_beats_target_only(claim_cells(policies))


# -- a ------------------------------------------------------------------------------------------
def test_claim_a_holds_beyond_two_se(make_policy):
    claim = _claim_a(_pair(make_policy, 10, 500, 60, 20) + _pair(make_policy, 50, 500, 10, 90))
    assert claim.verdict == HOLDS
    (evidence,) = claim.evidence  # only the smallest |D_T| is compared
    assert evidence.scope == "|D_T|=10, |D_S|=500"
    assert evidence.estimate == pytest.approx(0.4)
    assert "(n=100, 1 seed)" in evidence.text and evidence.needed == ""


def test_claim_a_fails_when_target_only_is_better(make_policy):
    claim = _claim_a(_pair(make_policy, 10, 500, 10, 50))
    assert claim.verdict == FAILS and claim.evidence[0].verdict == FAILS


def test_claim_a_undecided_says_how_many_trials_would_decide_it(make_policy):
    claim = _claim_a(_pair(make_policy, 10, 500, 30, 25))
    assert claim.verdict == UNDECIDED
    (evidence,) = claim.evidence
    expected = trials_to_separate([rate_variance(30, 100), rate_variance(25, 100)], 0.05)
    assert evidence.needed_count == expected and expected > 100
    assert "now 100 each" in evidence.needed


def test_claim_a_with_equal_rates_says_trials_cannot_decide_it(make_policy):
    (evidence,) = _claim_a(_pair(make_policy, 10, 500, 0, 0)).evidence
    assert evidence.verdict == UNDECIDED and evidence.needed_count is None
    assert "cannot decide it" in evidence.needed


def test_claim_a_combines_sim_sizes(make_policy):
    """Holds where one |D_S| holds and none fails; undecided when they disagree."""
    holds = _pair(make_policy, 10, 500, 60, 20) + _pair(make_policy, 10, 2000, 27, 25)
    assert _claim_a(holds).verdict == HOLDS
    mixed = holds + [make_policy(10, 100, 0.5, 5), make_policy(10, 100, 1.0, 40)]
    claim = _claim_a(mixed)
    assert claim.verdict == UNDECIDED
    assert [e.verdict for e in claim.evidence] == [FAILS, HOLDS, UNDECIDED]


def test_claim_a_not_testable_without_target_only(make_policy):
    claim = _claim_a([make_policy(10, 500, 0.5, 40), make_policy(10, 500, 0.25, 30)])
    assert claim.verdict == NOT_TESTABLE and not claim.evidence
    assert claim.summary.startswith("not testable in this sweep: needs")
    assert "target-only (α = 1)" in claim.summary


# -- b ------------------------------------------------------------------------------------------
def _claim_b(policies):
    return gain_shrinks_with_target_data(claim_cells(policies))


def test_claim_b_holds_when_the_gain_shrinks(make_policy):
    policies = _pair(make_policy, 10, 500, 60, 20) + _pair(make_policy, 150, 500, 80, 78)
    claim = _claim_b(policies)
    assert claim.verdict == HOLDS
    (evidence,) = claim.evidence
    assert evidence.scope == "|D_S|=500, |D_T| 10 → 150"
    assert evidence.estimate == pytest.approx(0.40 - 0.02)


def test_claim_b_fails_when_the_gain_grows(make_policy):
    policies = _pair(make_policy, 10, 500, 22, 20) + _pair(make_policy, 150, 500, 90, 50)
    assert _claim_b(policies).verdict == FAILS


def test_claim_b_undecided_with_close_gains(make_policy):
    policies = _pair(make_policy, 10, 500, 40, 20) + _pair(make_policy, 150, 500, 75, 60)
    claim = _claim_b(policies)
    assert claim.verdict == UNDECIDED
    assert claim.evidence[0].needed_count > 100
    assert "4 rates compared" in claim.evidence[0].needed


def test_claim_b_not_testable_with_one_target_size(make_policy):
    claim = _claim_b(_pair(make_policy, 10, 500, 60, 20))
    assert claim.verdict == NOT_TESTABLE
    assert claim.summary == (
        "not testable in this sweep: needs cotrained and target-only policies at two or more "
        "|D_T| with the same |D_S| (this sweep has them at |D_T| ∈ {10}) "
        "(recipes/paper/sim_sim_scaling.yaml has them)"
    )


# -- c ------------------------------------------------------------------------------------------
def _curve(make_policy, rates, n_trials, sizes=(500, 2000, 4000)):
    return [
        make_policy(10, size, 0.5, int(round(rate * n_trials)), n_trials)
        for size, rate in zip(sizes, rates, strict=True)
    ]


def _claim_c(policies):
    return plateau_in_sim_data(claim_cells(policies), policies)


def test_claim_c_holds_for_a_flat_curve_with_many_trials(make_policy):
    claim = _claim_c(_curve(make_policy, (0.5, 0.5, 0.5), 5000))
    assert claim.verdict == HOLDS
    (evidence,) = claim.evidence
    assert evidence.scope == "|D_T|=10" and "→ plateau" in evidence.text


def test_claim_c_fails_for_a_rising_curve(make_policy):
    claim = _claim_c(_curve(make_policy, (0.2, 0.5, 0.8), 200))
    assert claim.verdict == FAILS and "→ rising" in claim.evidence[0].text


def test_claim_c_undecided_for_a_flat_curve_from_few_trials(make_policy):
    claim = _claim_c(_curve(make_policy, (0.5, 0.5, 0.5), 20))
    assert claim.verdict == UNDECIDED
    (evidence,) = claim.evidence
    assert evidence.needed_count > 20 and "trials per |D_S| point" in evidence.needed


def test_claim_c_not_testable_with_one_sim_size(make_policy):
    claim = _claim_c([make_policy(10, 500, 0.5, 40), make_policy(50, 500, 0.5, 60)])
    assert claim.verdict == NOT_TESTABLE
    assert "two or more (better three) |D_S| values" in claim.summary
    assert "|D_S| ∈ {500}" in claim.summary


# -- d ------------------------------------------------------------------------------------------
def _power_law_policies(
    exponents: tuple[float, float], noise: float, seeds: int = 3
) -> list[PolicyResult]:
    rng = np.random.default_rng(0)
    policies = []
    for target in (10, 50, 150):
        for sim in (100, 500, 2000):
            for seed in range(seeds):
                value = 2.0 * sim ** exponents[0] * target ** exponents[1]
                value *= float(np.exp(rng.normal(0.0, noise)))
                index = len(policies)
                policies.append(
                    PolicyResult(
                        f"p{index}",
                        f"e{index}",
                        CellCoords(target_demos=target, sim_demos=sim, alpha=0.5, seed=seed),
                        n_trials=10,
                        n_success=3,
                        test_loss=value,
                        action_mse=value,
                    )
                )
    return policies


def test_claim_d_holds_for_negative_exponents():
    claim = negative_power_laws(_power_law_policies((-0.3, -0.5), 0.05), n_bootstrap=200)
    assert claim.verdict == HOLDS
    assert len(claim.evidence) == 4  # a and b of both metrics
    assert all(e.verdict == HOLDS for e in claim.evidence)
    assert claim.evidence[0].estimate == pytest.approx(-0.3, abs=0.05)


def test_claim_d_fails_for_a_positive_exponent():
    claim = negative_power_laws(_power_law_policies((0.3, -0.5), 0.05), n_bootstrap=200)
    assert claim.verdict == FAILS
    assert claim.evidence[0].verdict == FAILS and claim.evidence[1].verdict == HOLDS


def test_claim_d_undecided_when_the_interval_spans_zero():
    claim = negative_power_laws(_power_law_policies((-0.02, -0.5), 0.5), n_bootstrap=200)
    assert claim.verdict == UNDECIDED
    first = claim.evidence[0]
    assert first.verdict == UNDECIDED and first.needed_count > 27
    assert "seeds per (|D_T|, |D_S|) cell" in first.needed


def test_claim_d_undecided_with_too_few_points():
    policies = [
        p
        for p in _power_law_policies((-0.3, -0.5), 0.01, seeds=1)
        if p.target_demos in (10, 50) and p.sim_demos in (100, 500)
    ]
    claim = negative_power_laws(policies, n_bootstrap=200)
    assert claim.verdict == UNDECIDED
    assert all("too few" in e.text for e in claim.evidence)


def test_claim_d_not_testable_without_metrics(make_policy):
    claim = negative_power_laws([make_policy(10, 500, 0.5, 40)], n_bootstrap=10)
    assert claim.verdict == NOT_TESTABLE
    assert "target test loss: no values recorded" in claim.summary


# -- all four -----------------------------------------------------------------------------------
def test_check_claims_uses_plain_vanilla_simulated_policies(make_policy):
    policies = _pair(make_policy, 10, 500, 60, 20)
    # a one-hot policy and a real-world evaluation do not enter the scaling claims a–f
    policies.append(make_policy(10, 500, 0.5, 0, strategy="one_hot"))
    policies.append(make_policy(10, 500, 0.5, 0, real=True))
    claims = check_claims(SweepResults(name="x", policies=policies), n_bootstrap=10)
    assert [c.key for c in claims] == list("abcdefghijklmnopqr")
    verdicts = {c.key: c.verdict for c in claims}
    assert verdicts["a"] == HOLDS
    assert claims[0].evidence[0].estimate == pytest.approx(0.4)
    # the one-hot policy (0/100) is compared with vanilla (60/100) by claim p only
    assert verdicts["p"] == FAILS
    assert {k for k, v in verdicts.items() if v == NOT_TESTABLE} == set("bcdefghijklmnoqr")
    assert all(c.recipe.startswith("recipes/paper/") for c in claims)
