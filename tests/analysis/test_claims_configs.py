"""The claims beyond a–d on fabricated sweeps: the rule, the multiplier, the plateau's rise and
the claims about configurations (real world, finetuning, shifts, gaps, strategies)."""

from __future__ import annotations

import math

import pytest

from cotrainctl.analysis.alpha import Pooled
from cotrainctl.analysis.claims import (
    check_claims,
    claim_cells,
    multiplier_above_one,
    plateau_rises_with_target_data,
)
from cotrainctl.analysis.claims_configs import (
    best_alpha_rises,
    cfg_no_gain,
    colour_mean_least,
    finetuning_cotrained_no_gain,
    mixing_beats_pretraining,
    one_hot_improves,
    physics_gap_matters,
    real_world_cotraining,
    shifts_hurt,
    visual_gap_with_physics_gap,
    visual_gap_without_physics_gap,
)
from cotrainctl.analysis.results import SweepResults
from cotrainctl.analysis.stats import equivalent_multiplier_interval
from cotrainctl.analysis.verdicts import (
    FAILS,
    HOLDS,
    NOT_TESTABLE,
    UNDECIDED,
    Evidence,
    combine,
    rate_comparison,
)


def _evidence(*verdicts: str) -> list[Evidence]:
    return [Evidence("x", v, "", 0.0, 0.0) for v in verdicts]


# -- the rule ------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("verdicts", "expected"),
    [
        ((HOLDS,), HOLDS),
        ((HOLDS, UNDECIDED), HOLDS),  # half hold: not a minority
        ((HOLDS, UNDECIDED, UNDECIDED), UNDECIDED),  # holds are a minority
        ((HOLDS, HOLDS, UNDECIDED), HOLDS),
        ((HOLDS, FAILS), UNDECIDED),  # mixed
        ((FAILS, UNDECIDED), FAILS),
        ((FAILS, UNDECIDED, UNDECIDED), UNDECIDED),
        ((UNDECIDED,), UNDECIDED),
    ],
)
def test_claim_rule(verdicts, expected):
    assert combine(_evidence(*verdicts)) == expected


def test_no_gain_comparison_holds_fails_and_stays_undecided():
    def verdict(first, second, n=200):
        return rate_comparison("x", "a", Pooled(first, n, ("a",)), "b", Pooled(second, n, ("b",)),
                               no_gain=True).verdict

    assert verdict(80, 100) == HOLDS  # −0.10, upper bound below +0.05
    assert verdict(130, 100) == FAILS  # +0.15 beyond 2 SE
    assert verdict(105, 100) == UNDECIDED  # +0.025: upper bound above +0.05
    undecided = rate_comparison("x", "a", Pooled(105, 200, ("a",)), "b",
                                Pooled(100, 200, ("b",)), no_gain=True)
    assert undecided.needed_count and undecided.needed_count > 200


# -- e, f. plateau and multiplier ----------------------------------------------------------------
def _scaling(make_policy, best10=40, best50=80, extra_target_only=(150, 90)):
    policies = [
        make_policy(10, 500, 0.5, best10), make_policy(10, 500, 1.0, 10),
        make_policy(50, 500, 0.5, best50), make_policy(50, 500, 1.0, 50),
    ]
    if extra_target_only:
        size, successes = extra_target_only
        policies.append(make_policy(size, 500, 1.0, successes))
    return policies


def test_claim_e_holds_when_more_target_data_raises_the_best_success(make_policy):
    policies = _scaling(make_policy)
    claim = plateau_rises_with_target_data(claim_cells(policies), policies)
    assert claim.verdict == HOLDS
    (evidence,) = claim.evidence
    assert evidence.scope == "|D_S|=500, |D_T| 10 → 50" and evidence.estimate == pytest.approx(0.4)


def test_claim_e_fails_when_it_falls_and_is_not_testable_with_one_target_size(make_policy):
    policies = _scaling(make_policy, best10=80, best50=40)
    assert plateau_rises_with_target_data(claim_cells(policies), policies).verdict == FAILS
    single = [make_policy(10, 500, 0.5, 40), make_policy(10, 500, 1.0, 10)]
    assert plateau_rises_with_target_data(claim_cells(single), single).verdict == NOT_TESTABLE


def test_multiplier_interval_brackets_the_estimate_and_is_seeded():
    low, high = equivalent_multiplier_interval([10, 50, 150], [20, 100, 180], [200] * 3, 10,
                                               100, 200, n_bootstrap=400, seed=3)
    assert low < 5.0 < high  # success 0.5 = target-only at |D_T| = 50: multiplier 5
    assert (low, high) == equivalent_multiplier_interval(
        [10, 50, 150], [20, 100, 180], [200] * 3, 10, 100, 200, n_bootstrap=400, seed=3)
    # beyond every target-only size: bounded below by the largest size, unbounded above
    low, high = equivalent_multiplier_interval([10, 50], [20, 40], [200, 200], 10, 190, 200,
                                               n_bootstrap=200)
    assert low == pytest.approx(5.0) and math.isinf(high)


def test_claim_f_holds_with_the_interval_above_one_and_needs_two_target_only_sizes(make_policy):
    policies = _scaling(make_policy)
    claim = multiplier_above_one(claim_cells(policies), policies)
    assert claim.verdict == HOLDS
    first = claim.evidence[0]
    assert first.scope == "|D_T|=10, |D_S|=500" and first.estimate > 1
    assert "95% interval" in first.text
    # cotrained no better than target-only: the interval reaches below 1
    flat = _scaling(make_policy, best10=10, best50=50)
    assert multiplier_above_one(claim_cells(flat), flat).verdict in (FAILS, UNDECIDED)
    lone = [make_policy(10, 500, 0.5, 40), make_policy(10, 500, 1.0, 10)]
    assert multiplier_above_one(claim_cells(lone), lone).verdict == NOT_TESTABLE


# -- g. real world -------------------------------------------------------------------------------
def test_claim_g_reads_real_cells_only(make_policy):
    sim = [make_policy(10, 500, 0.5, 80), make_policy(10, 500, 1.0, 10)]
    assert real_world_cotraining(sim).verdict == NOT_TESTABLE
    real = [make_policy(10, 2000, 0.25, 14, 20, real=True),
            make_policy(10, 2000, 1.0, 2, 20, real=True)]
    claim = real_world_cotraining(sim + real)
    assert claim.verdict == HOLDS  # 14/20 vs 2/20, the paper's Fig. 3 figures
    assert "7.0× the real-only rate" in claim.evidence[0].text
    assert claim.recipe == "recipes/paper/real_world_cotraining.yaml"


# -- h, i. finetuning ----------------------------------------------------------------------------
def _finetuning(make_policy, finetuned_cotrain):
    return [
        make_policy(10, 500, 0.25, 50, 200), make_policy(10, 500, 1.0, 10, 200),
        make_policy(10, 500, 0.0, 20, 200, finetune="sim_only"),
        make_policy(10, 500, 0.25, finetuned_cotrain, 200, finetune="cotrain"),
    ]


def test_claims_h_and_i(make_policy):
    policies = _finetuning(make_policy, finetuned_cotrain=40)
    assert mixing_beats_pretraining(policies).verdict == HOLDS  # 0.25 vs 0.10
    assert finetuning_cotrained_no_gain(policies).verdict == HOLDS  # 0.20 vs 0.25
    better = _finetuning(make_policy, finetuned_cotrain=90)
    assert finetuning_cotrained_no_gain(better).verdict == FAILS  # 0.45 vs 0.25
    plain = [make_policy(10, 500, 0.25, 50, 200), make_policy(10, 500, 1.0, 10, 200)]
    assert mixing_beats_pretraining(plain).verdict == NOT_TESTABLE
    assert finetuning_cotrained_no_gain(plain).verdict == NOT_TESTABLE


# -- j, k, l, m. shifts --------------------------------------------------------------------------
LEVEL_ONE = {"color_mean": 0.0, "color_randomization": 0.025, "camera_yaw": 0.0,
             "com_y_offset": 0.0, "goal_y_offset": 0.0, "object": "T"}


def _shifted(make_policy, alpha, successes, **change):
    shifts = {**LEVEL_ONE, **change}
    return make_policy(50, 2000, alpha, successes, 200, sim_shifts=shifts)


def test_claims_j_k_l_m_on_the_paper_design(make_policy):
    policies = [
        _shifted(make_policy, 0.25, 120), _shifted(make_policy, 0.5, 100),  # level 1, best 0.25
        _shifted(make_policy, 0.25, 60, com_y_offset=-0.06),  # physics: hurts
        _shifted(make_policy, 0.25, 118, color_mean=0.5),  # colour mean: nearly harmless
        # goal shift: hurts, and the best α moves up to 0.5, beyond 2 SE at that level
        _shifted(make_policy, 0.25, 40, goal_y_offset=-0.1),
        _shifted(make_policy, 0.5, 90, goal_y_offset=-0.1),
        # no physics gap (the variant) beats level 1
        _shifted(make_policy, 0.25, 160, physics="target"),
    ]
    j = shifts_hurt(policies)
    assert j.verdict == HOLDS and {e.scope.split(",")[0] for e in j.evidence} == {
        "com_y_offset", "goal_y_offset"}
    k = colour_mean_least(policies)
    assert k.verdict == HOLDS and len(k.evidence) == 2
    l_claim = best_alpha_rises(policies)
    assert l_claim.verdict == HOLDS
    assert "0.25 → 0.5" in l_claim.evidence[0].text
    m = physics_gap_matters(policies)
    assert m.verdict == HOLDS and m.evidence[0].estimate == pytest.approx(0.2)
    plain = [make_policy(50, 2000, 0.25, 120, 200)]
    for claim in (shifts_hurt, colour_mean_least, best_alpha_rises, physics_gap_matters):
        assert claim(plain).verdict == NOT_TESTABLE


# -- n, o, p. gaps and the domain code ----------------------------------------------------------
def _onehot(make_policy, strategy, successes, **shifts):
    return make_policy(50, 2000, 0.25, successes, 200, strategy=strategy, sim_shifts=shifts)


def test_claims_n_o_p_on_the_one_hot_design(make_policy):
    policies = [
        _onehot(make_policy, "vanilla", 100), _onehot(make_policy, "one_hot", 130),
        _onehot(make_policy, "vanilla", 60, visual="target"),
        _onehot(make_policy, "one_hot", 110, visual="target"),
        _onehot(make_policy, "vanilla", 120, physics="target"),
        _onehot(make_policy, "one_hot", 125, physics="target"),
        _onehot(make_policy, "vanilla", 160, physics="target", visual="target"),
        _onehot(make_policy, "one_hot", 150, physics="target", visual="target"),
    ]
    n = visual_gap_with_physics_gap(policies)
    assert n.verdict == HOLDS and len(n.evidence) == 2
    o = visual_gap_without_physics_gap(policies)
    assert o.verdict == HOLDS and o.evidence[0].estimate == pytest.approx(0.2)
    p = one_hot_improves(policies)
    assert p.verdict == HOLDS and p.evidence[0].estimate == pytest.approx(0.15)
    m = physics_gap_matters(policies)  # the one-hot study's no-physics-gap arm counts too
    assert m.verdict == HOLDS and m.evidence[0].scope.startswith("one-hot study")


# -- q. CFG --------------------------------------------------------------------------------------
def test_claim_q_takes_the_best_guided_weight_against_vanilla(make_policy):
    def cfg(weight, successes):
        return make_policy(50, 2000, 0.25, successes, 200, strategy="cfg", cfg_weight=weight)

    vanilla = make_policy(50, 2000, 0.25, 100, 200)
    holds = [vanilla, cfg(0.0, 130), cfg(1.0, 80), cfg(2.0, 70)]
    claim = cfg_no_gain(holds)
    assert claim.verdict == HOLDS and "best w of 2" in claim.evidence[0].scope
    assert one_hot_improves(holds).verdict == HOLDS  # w = 0 beats vanilla
    assert cfg_no_gain([vanilla, cfg(1.0, 140)]).verdict == FAILS
    assert cfg_no_gain([vanilla]).verdict == NOT_TESTABLE


def test_every_claim_is_reported_with_its_recipe(make_policy):
    claims = check_claims(SweepResults(name="x", policies=_scaling(make_policy)), n_bootstrap=10)
    assert [c.key for c in claims] == list("abcdefghijklmnopqr")
    assert all(c.recipe for c in claims)
    untested = [c for c in claims if c.verdict == NOT_TESTABLE]
    assert all(c.summary.startswith("not testable in this sweep: needs ") for c in untested)
    assert all(f"({c.recipe} has them)" in c.summary for c in untested)
