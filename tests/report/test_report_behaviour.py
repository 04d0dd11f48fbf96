"""The Behaviour curves section draws the paper's Fig. 10 policy whatever the store's order."""

from __future__ import annotations

import numpy as np

from cotrainctl.analysis.results import PolicyResult, SweepResults
from cotrainctl.report.sections.behaviour import (
    behaviour_section,
    behaviour_series,
    drawn_policies,
)
from cotrainctl.report.sections.common import MAX_BEHAVIOUR_POLICIES
from cotrainctl.settings.coords import CellCoords


def _policy(target: int, sim: int, alpha: float | str, env: str, seed: int = 0) -> PolicyResult:
    natural = target / (target + sim)
    value = natural if alpha == "natural" else float(alpha)
    label = "natural" if alpha == "natural" else f"{value:g}"
    policy_id = f"train-{target}-{sim}-{label}-{seed}"
    return PolicyResult(
        policy_id=policy_id,
        eval_id=f"eval-{env}-{policy_id}",
        coords=CellCoords(target_demos=target, sim_demos=sim, alpha=value, alpha_label=label,
                          natural_alpha=natural, strategy="vanilla", seed=seed, eval_env=env),
        n_trials=200,
        n_success=100,
        behaviour_curves=[np.linspace(1.0, 0.1, 5)],
        eval_params={"env": env},
    )


def _analysis_like() -> SweepResults:
    """analysis.yaml's evaluations: Table II's four policies and Fig. 10's, each in target and
    sim, with the α = 0 and α = 1 baselines of Fig. 10's cell listed first (store order)."""
    cells = [(50, 2000, 0), (50, 2000, 1), (50, 500, 0.75), (50, 2000, 0.75),
             (10, 500, 0.75), (10, 2000, "natural"), (50, 2000, "natural")]
    policies = [_policy(t, s, a, env) for t, s, a in cells for env in ("target", "sim")]
    return SweepResults(name="analysis", policies=policies,
                        dataset_behaviour={"D_T": [np.ones(3)], "D_S": [np.ones(4)]})


def test_the_fig_10_policy_is_drawn_in_both_environments_and_named_apart() -> None:
    results = _analysis_like()
    assert len(results.policies) > MAX_BEHAVIOUR_POLICIES
    drawn = drawn_policies(results)
    assert len(drawn) == MAX_BEHAVIOUR_POLICIES
    fig_10 = [p for p in drawn if (p.target_demos, p.sim_demos, p.alpha_label) ==
              (50, 2000, "natural")]
    assert sorted(p.coords.eval_env for p in fig_10) == ["sim", "target"]
    assert all(not (p.is_sim_only or p.is_target_only) for p in drawn)  # baselines come last
    series = behaviour_series(results)
    assert "policy |D_T|=50 |D_S|=2000 α=natural vanilla in target" in series
    assert "policy |D_T|=50 |D_S|=2000 α=natural vanilla in sim" in series
    assert len(series) == 2 + MAX_BEHAVIOUR_POLICIES  # D_T, D_S, then one series per evaluation
    missing = behaviour_section(results).missing
    assert f"{len(results.policies) - MAX_BEHAVIOUR_POLICIES} more policies with rollout " \
           "curves not drawn" in missing


def test_order_does_not_depend_on_the_store_order() -> None:
    results = _analysis_like()
    reversed_results = SweepResults(name="analysis", policies=results.policies[::-1])
    assert [p.eval_id for p in drawn_policies(results)] == [
        p.eval_id for p in drawn_policies(reversed_results)]


def test_one_environment_keeps_the_plain_name_and_seeds_are_named_apart() -> None:
    results = SweepResults(name="s", policies=[_policy(50, 2000, "natural", "target", seed)
                                               for seed in (0, 1)])
    assert list(behaviour_series(results)) == [
        "policy |D_T|=50 |D_S|=2000 α=natural vanilla seed 0",
        "policy |D_T|=50 |D_S|=2000 α=natural vanilla seed 1"]
    single = SweepResults(name="s", policies=[_policy(50, 2000, "natural", "target")])
    assert list(behaviour_series(single)) == ["policy |D_T|=50 |D_S|=2000 α=natural vanilla"]
