"""Power-law intervals with several checkpoints per policy: resample policies, not points."""

from __future__ import annotations

import numpy as np
import pytest

from cotrainctl.analysis.power_laws import fit_power_law
from cotrainctl.analysis.scaling import power_law_points, power_law_summary
from cotrainctl.settings.coords import CellCoords

TRUE_A, TRUE_B = -0.3, -0.5
SIMS, TARGETS, SEEDS, CHECKPOINTS = (100, 250, 500, 2000, 4000), (10, 50, 150), 2, 4


def synthetic(rng: np.random.Generator) -> tuple[np.ndarray, ...]:
    """log L = a log S + b log T + policy effect (σ 0.2) + checkpoint noise (σ 0.05)."""
    sim, target, values, groups = [], [], [], []
    policy = 0
    for s in SIMS:
        for t in TARGETS:
            for _ in range(SEEDS):
                effect = rng.normal(0, 0.2)
                for _ in range(CHECKPOINTS):
                    sim.append(s)
                    target.append(t)
                    values.append(np.exp(TRUE_A * np.log(s) + TRUE_B * np.log(t) + effect
                                         + rng.normal(0, 0.05)))
                    groups.append(policy)
                policy += 1
    return np.array(sim), np.array(target), np.array(values), np.array(groups)


def coverage(draws: int, clustered: bool) -> tuple[float, float]:
    """Share of synthetic studies whose nominal-95 % interval holds the true a, and b."""
    rng = np.random.default_rng(7)
    hits_a = hits_b = 0
    for draw in range(draws):
        sim, target, values, groups = synthetic(rng)
        fit = fit_power_law(sim, target, values, n_bootstrap=200, seed=draw,
                            groups=groups if clustered else None)
        hits_a += fit.a_ci[0] <= TRUE_A <= fit.a_ci[1]
        hits_b += fit.b_ci[0] <= TRUE_B <= fit.b_ci[1]
    return hits_a / draws, hits_b / draws


def test_cluster_bootstrap_covers_at_the_nominal_level() -> None:
    a, b = coverage(200, clustered=True)
    assert a >= 0.9 and b >= 0.9


def test_point_bootstrap_of_checkpoints_is_too_narrow() -> None:
    a, b = coverage(100, clustered=False)
    assert a < 0.75 and b < 0.75


def test_power_law_points_group_checkpoints_by_policy() -> None:
    from cotrainctl.analysis.results import PolicyResult

    policies = []
    for s in (100, 500, 2000):
        for t in (10, 50):
            curve = {step: 0.1 * s ** TRUE_A * t ** TRUE_B * (1 + 0.01 * k)
                     for k, step in enumerate((1000, 2000, 3000))}
            policies.append(PolicyResult(
                policy_id=f"p{s}-{t}", eval_id=f"e{s}-{t}",
                coords=CellCoords(target_demos=t, sim_demos=s, alpha=t / (t + s),
                                  alpha_label="natural", natural_alpha=t / (t + s)),
                n_trials=10, n_success=5, test_loss=curve[3000], test_loss_curve=curve))
    points = power_law_points(policies, "test_loss", all_checkpoints=True)
    assert len(points.values) == 18
    assert sorted(set(points.groups.tolist())) == sorted(p.policy_id for p in policies)
    summary = power_law_summary(policies, "test_loss", n_bootstrap=50, all_checkpoints=True)
    assert summary.joint is not None
    assert summary.joint.a == pytest.approx(TRUE_A, abs=0.01)
    assert summary.joint.b == pytest.approx(TRUE_B, abs=0.01)
