"""Best α, baselines, pooling, plateaus and comparisons on fabricated sweeps with known answers."""

import json
import math

import numpy as np
import pytest

from cotrainctl.analysis.alpha import alpha_cells, is_primary
from cotrainctl.analysis.comparisons import (
    cfg_curves,
    finetune_comparison,
    onehot_comparison,
    real_vs_sim_pairs,
    search_comparisons,
    shift_curves,
)
from cotrainctl.analysis.results import (
    AlphaSearchResult,
    AlphaSearchTrial,
    KnnResult,
    PolicyResult,
    ProbeResult,
    SweepResults,
)
from cotrainctl.analysis.scaling import plateau_curves, power_law_summary
from cotrainctl.settings.coords import CellCoords


@pytest.fixture
def cell_10_500(make_policy):
    natural = 10 / 510
    return [
        make_policy(10, 500, 0.0, 2),
        make_policy(10, 500, natural, 30, label="natural"),
        make_policy(10, 500, 0.5, 40, seed=0),
        make_policy(10, 500, 0.5, 60, seed=1),
        make_policy(10, 500, 1.0, 10),
    ]


def test_best_alpha_natural_marker_baselines_and_improvement(cell_10_500):
    (cell,) = alpha_cells(cell_10_500)
    assert [p.alpha_label for p in cell.points] == ["0", "natural", "0.5", "1"]
    assert cell.best.alpha == 0.5
    assert cell.natural is not None and cell.natural.alpha == pytest.approx(10 / 510)
    assert cell.target_only.success == pytest.approx(0.10)
    assert cell.sim_only.success == pytest.approx(0.02)
    assert cell.improvement == pytest.approx(5.0)


def test_seeds_are_pooled(cell_10_500):
    (cell,) = alpha_cells(cell_10_500)
    half = next(p for p in cell.points if p.alpha == 0.5)
    assert half.pooled.n_trials == 200 and half.pooled.n_success == 100
    assert half.se == pytest.approx(math.sqrt(0.25 / 200))


def test_natural_recognised_from_value_without_label(make_policy):
    (cell,) = alpha_cells([make_policy(50, 2000, 50 / 2050, 20), make_policy(50, 2000, 0.5, 10)])
    assert cell.natural is not None and cell.natural.alpha == pytest.approx(50 / 2050)
    assert cell.best is cell.natural


def test_ties_pick_the_smaller_alpha(make_policy):
    (cell,) = alpha_cells([make_policy(10, 500, 0.75, 30), make_policy(10, 500, 0.25, 30)])
    assert cell.best.alpha == 0.25


def test_target_only_baseline_from_policy_without_sim_data(make_policy):
    policies = [make_policy(10, 500, 0.5, 40), make_policy(10, None, 1.0, 0)]
    (cell,) = alpha_cells(policies)
    assert cell.target_only.success == 0.0
    assert cell.improvement == math.inf
    assert cell.sim_only is None


def test_onehot_cells_fall_back_to_vanilla_baselines(make_policy):
    policies = [make_policy(10, 500, 1.0, 10), make_policy(10, 500, 0.5, 30, strategy="onehot")]
    onehot = next(c for c in alpha_cells(policies) if c.config == "one_hot")
    assert onehot.target_only.success == pytest.approx(0.1)
    assert onehot.improvement == pytest.approx(3.0)


def test_real_and_sim_cells_are_kept_apart(make_policy):
    policies = [make_policy(10, 500, 0.5, 40), make_policy(10, 500, 0.5, 8, n_trials=20, real=True)]
    cells = alpha_cells(policies)
    assert [(c.real, c.best.success) for c in cells] == [(False, 0.4), (True, 0.4)]
    (pair,) = real_vs_sim_pairs(policies)
    assert pair.sim.pooled.n_trials == 100 and pair.real.pooled.n_trials == 20


def test_plateau_curves_and_equivalent_data(make_policy):
    policies = [
        make_policy(10, s, 0.5, k, n_trials=200)
        for s, k in [(100, 60), (250, 100), (500, 160), (2000, 160), (4000, 160)]
    ]
    policies += [
        make_policy(50, s, 0.5, k, n_trials=200) for s, k in [(100, 60), (500, 100), (2000, 140)]
    ]
    policies += [
        make_policy(t, None, 1.0, k, n_trials=200)
        for t, k in [(10, 20), (50, 80), (150, 140), (300, 180)]
    ]
    curves = {c.target_demos: c for c in plateau_curves(alpha_cells(policies), policies)}
    assert curves[10].test.plateau and curves[10].test.sizes == (500, 2000, 4000)
    assert not curves[50].test.plateau
    # best cotrained at |D_T|=10, |D_S|=4000 is 0.8 = target-only between 150 (0.7) and 300 (0.9)
    equivalent = curves[10].equivalent[-1]
    assert equivalent.equivalent_target_demos == pytest.approx(np.sqrt(150 * 300))
    assert equivalent.multiplier == pytest.approx(np.sqrt(150 * 300) / 10)


def test_power_law_summary_uses_natural_alpha_policies(make_policy):
    policies = []
    for target in (10, 50, 150):
        for sim in (100, 500, 2000):
            natural = make_policy(target, sim, target / (target + sim), 10, label="natural")
            natural.test_loss = 0.5 * sim**-0.3 * target**-0.4
            natural.action_mse = 0.2 * sim**-0.25 * target**-0.6
            other = make_policy(target, sim, 0.5, 10)
            other.test_loss = 1.0  # not at natural α: must be left out
            policies += [natural, other]
    summary = power_law_summary(policies, "test_loss", n_bootstrap=50)
    assert summary.points.selection.startswith("natural")
    assert len(summary.points.values) == 9
    assert summary.joint.a == pytest.approx(-0.3) and summary.joint.b == pytest.approx(-0.4)
    assert summary.lines[50].slope == pytest.approx(-0.3)
    mse = power_law_summary(policies, "action_mse", n_bootstrap=0)
    assert mse.joint.b == pytest.approx(-0.6)


def test_power_law_summary_explains_missing_fit(make_policy):
    summary = power_law_summary([make_policy(10, 500, 0.5, 10)], "test_loss")
    assert summary.joint is None and "at least 4 points" in summary.problem


def test_finetune_comparison_finetunes_the_alpha_cotraining_chose(make_policy):
    policies = [
        make_policy(10, 500, 0.25, 30),
        make_policy(10, 500, 0.5, 35),
        make_policy(10, 500, 0.0, 20, finetune="sim_only"),
        make_policy(10, 500, 0.25, 45, finetune="cotrain"),
        make_policy(10, 500, 0.5, 40, finetune="cotrain"),
    ]
    comparison = finetune_comparison(policies)
    arms = comparison.cells[(False, 10, 500)]
    assert arms["cotrain"].success == 0.35
    assert arms["sim-only → finetune"].success == 0.20
    # one choice of α per arm: the finetuned policy of cotraining's best α (0.5), not the
    # best finetuned one (0.25 at 45 %)
    assert arms["cotrain → finetune"].success == 0.40 and arms["cotrain → finetune"].alpha == 0.5
    # a cell that finetuned one α only (finetune.cotrain_alpha) keeps that one
    (only,) = finetune_comparison([*policies[:3], policies[3]]).cells.values()
    assert only["cotrain → finetune"].alpha == 0.25


def test_comparison_without_second_arm_is_empty(make_policy):
    assert onehot_comparison([make_policy(10, 500, 0.5, 30)]).empty


def test_shift_curves_levels_and_baseline(make_policy):
    policies = [make_policy(50, 2000, 0.5, 70)]
    for level, k in [(-6, 30), (3, 50), (-3, 40)]:
        policies.append(make_policy(50, 2000, 0.5, k, sim_shifts={"com_y": level}))
    policies.append(make_policy(50, 2000, 0.5, 75, variant="no_physics_gap"))
    curves = {c.name: c for c in shift_curves(policies)}
    assert curves["com_y"].levels == (3, -3, -6)
    assert [p.success for p in curves["com_y"].points] == [0.5, 0.4, 0.3]
    assert curves["com_y"].baseline.success == 0.7
    assert curves["variants"].levels == ("no_physics_gap",)


def test_cfg_curves_by_weight(make_policy):
    policies = [
        make_policy(10, 2000, 0.5, 20 + 10 * i, strategy="cfg", cfg_weight=w)
        for i, w in enumerate([2.0, 0.0, 1.0])
    ]
    (curve,) = cfg_curves(policies)
    assert curve.levels == (0.0, 1.0, 2.0)
    assert [p.success for p in curve.points] == [0.3, 0.4, 0.2]


def test_search_comparison_against_grid(make_policy):
    grid = [make_policy(10, 500, a, k) for a, k in [(0.25, 30), (0.5, 45), (0.75, 20)]]
    search = AlphaSearchResult(10, 500, [AlphaSearchTrial(0.4, 0.42), AlphaSearchTrial(0.6, 0.47)])
    (comparison,) = search_comparisons([search], alpha_cells(grid))
    assert comparison.alpha_gap == pytest.approx(0.1)
    assert comparison.success_gap == pytest.approx(0.02)


def test_primary_excludes_ablation_settings(make_policy):
    assert is_primary(make_policy(10, 500, 0.5, 1, strategy="onehot"))
    assert not is_primary(make_policy(10, 500, 0.5, 1, cfg_weight=0.5, strategy="cfg"))
    assert not is_primary(make_policy(10, 500, 0.5, 1, sim_shifts={"goal_y": -5}))


def test_sweep_results_round_trip_through_json(make_policy):
    policy = make_policy(10, 500, 0.5, 3, n_trials=5)
    policy.test_loss_curve = {1000: 0.2, 2000: 0.1}
    policy.behaviour_curves = [np.array([1.0, 0.5])]
    results = SweepResults(
        name="s",
        policies=[policy],
        probes=[ProbeResult(policy.policy_id, "obs_embedding", 0.9, 30, 10)],
        knn=[
            KnnResult(policy.policy_id, "target", 3, 0.1, np.zeros((2, 8, 2)), np.array([1.0, 0.0]))
        ],
        alpha_searches=[AlphaSearchResult(10, 500, [AlphaSearchTrial(0.3, 0.4, 50)])],
        dataset_behaviour={"D_T": [np.array([1.0, 0.2])]},
        behaviour_hz=1.0,
        missing=["1 eval task not finished"],
    )
    again = SweepResults.from_dict(json.loads(json.dumps(results.to_dict())))
    assert again.policies[0].test_loss_curve == {1000: 0.2, 2000: 0.1}
    np.testing.assert_allclose(again.knn[0].action_chunks, np.zeros((2, 8, 2)))
    assert again.to_dict() == results.to_dict()


def test_policy_result_validates_counts_and_finetune():
    with pytest.raises(ValueError, match="n_success must be in"):
        PolicyResult("p", "e", CellCoords(alpha=0.5), n_trials=5, n_success=6)
    with pytest.raises(ValueError, match="finetune must be one of"):
        PolicyResult("p", "e", CellCoords(alpha=0.5), n_trials=5, n_success=1, finetune="later")


def test_plain_config_key_matches_a_plain_policy(make_policy):
    from cotrainctl.analysis.alpha import PLAIN_CONFIG_KEY, config_key

    assert config_key(make_policy(10, 500, 0.5, 1)) == PLAIN_CONFIG_KEY


def test_onehot_plateau_uses_vanilla_target_only_curve(make_policy):
    policies = [make_policy(10, s, 0.5, k, strategy="onehot") for s, k in [(500, 40), (2000, 50)]]
    policies += [make_policy(t, None, 1.0, k) for t, k in [(10, 10), (50, 40), (150, 60)]]
    (curve,) = plateau_curves(alpha_cells(policies), policies)
    assert curve.config == "one_hot"
    assert sorted(curve.target_only) == [10, 50, 150]
    assert curve.equivalent[-1].equivalent_target_demos == pytest.approx(np.sqrt(50 * 150))


def test_cells_without_signal_have_no_ranked_best(make_policy):
    (zero,) = alpha_cells([make_policy(10, 500, a, 0) for a in (0.25, 0.5, 1.0)])
    assert not zero.rankable and zero.ranked_best is None
    assert zero.best.alpha == 0.25  # the tie-break still picks one, for the plateau curves
    (tied,) = alpha_cells([make_policy(10, 500, a, 40) for a in (0.25, 0.5)])
    assert tied.ranked_best is None
    (noise,) = alpha_cells([make_policy(10, 500, 0.25, 0), make_policy(10, 500, 0.5, 1)])
    assert noise.rankable and noise.verdict == "tie" and noise.ranked_best is None
    (ranked,) = alpha_cells([make_policy(10, 500, 0.25, 0), make_policy(10, 500, 0.5, 30)])
    assert ranked.verdict == "best" and ranked.ranked_best.alpha == 0.5


def test_policy_classes_of_one_cell_are_two_configurations_not_two_seeds(make_policy):
    from dataclasses import replace

    from cotrainctl.analysis.alpha import PLAIN_CONFIG_KEY, config_key, config_label

    diffusion = make_policy(10, 500, 0.5, 10)
    act = replace(make_policy(10, 500, 0.5, 30), train_params={"policy_class": "act"})
    assert config_key(diffusion) == PLAIN_CONFIG_KEY != config_key(act)
    assert config_label(diffusion) == "vanilla" and config_label(act) == "act vanilla"
    assert config_key(act, exclude=("policy_class",)) == config_key(
        diffusion, exclude=("policy_class",))
