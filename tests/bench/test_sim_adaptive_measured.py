"""bench/sim_adaptive_measured.py: the measured cells, the cost of shared baselines, the floor
and one family's plan, on small hand-made inputs and the shipped snapshot."""

from __future__ import annotations

import importlib.util
import math
import sys
from pathlib import Path

import numpy as np
import pytest

from cotrainctl.analysis.adaptive import oracle_cost
from cotrainctl.evaluate.pruning import CheckpointStats

ROOT = Path(__file__).resolve().parents[2]
BENCH = ROOT / "bench" / "sim_adaptive_measured.py"


def _bench():  # type: ignore[no-untyped-def]
    spec = importlib.util.spec_from_file_location("sim_adaptive_measured", BENCH)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up
    spec.loader.exec_module(module)
    return module


bench = _bench()


def _row(t: int, s: int, label: str, alpha: float, seed: int, n: int, mse: float):
    return {"target_demos": t, "sim_demos": s, "alpha_label": label, "alpha": alpha,
            "seed": seed, "n_success": n, "n_trials": 24, "action_mse": mse,
            "action_mse_se": 1e-4, "test_loss": 0.1}


ROWS = [
    _row(2, 25, "natural", 0.07, 0, 5, 0.0020), _row(2, 25, "natural", 0.07, 1, 7, 0.0024),
    _row(2, 25, "0.5", 0.5, 0, 2, 0.0030), _row(2, 25, "0.5", 0.5, 1, 4, 0.0030),
    _row(2, 25, "1", 1.0, 0, 0, 0.0050), _row(2, 25, "1", 1.0, 1, 1, 0.0054),
    _row(2, 100, "natural", 0.02, 0, 3, 0.0021), _row(2, 100, "0.5", 0.5, 0, 6, 0.0022),
]


def test_seed_sd_pools_the_within_policy_variance() -> None:
    # three policies with two seeds, each with variance (d/2)² × 2 = d²/2: d = 4e-4, 0, 4e-4
    expected = math.sqrt((0.0004**2 / 2 + 0.0 + 0.0004**2 / 2) / 3)
    assert bench.seed_sd(ROWS) == pytest.approx(expected, rel=1e-9)
    with pytest.raises(ValueError, match="two seeds"):
        bench.seed_sd(ROWS[6:])


def test_measured_cells_pool_seeds_and_share_the_target_only_policy() -> None:
    cells = bench.measured_cells(ROWS)
    assert [(c.target, c.sim) for c in cells] == [(2, 25), (2, 100)]
    first, second = cells
    assert first.alphas == (0.07, 0.5, 1.0) and first.natural == 0.07
    assert first.final[0.07] == pytest.approx(12 / 48)
    assert first.final[0.5] == pytest.approx(6 / 48)
    # the |D_S| = 100 cell has no α = 1 row of its own: it gets its |D_T|'s
    assert second.final[1.0] == first.final[1.0] == pytest.approx(1 / 48)
    value, se = first.signal(0.07, 1 / 9, np.random.default_rng(0))
    assert se == bench.seed_sd(ROWS)
    assert abs(value - 0.0022) < 6 * se
    with pytest.raises(ValueError, match="no α = 1"):
        bench.measured_cells([r for r in ROWS if r["alpha"] != 1.0])


def test_the_shipped_snapshot_has_the_cpu_studys_nine_cells() -> None:
    cells = bench.measured_cells(bench.read_snapshot())
    assert sorted((c.target, c.sim) for c in cells) == [
        (t, s) for t in (2, 4, 8) for s in (25, 100, 400)]
    assert all(len(c.alphas) == 3 and c.alphas[1:] == (0.5, 1.0) for c in cells)
    assert bench.trainings(cells, False) == 27
    assert bench.trainings(cells, True) == 21


def test_shared_baselines_count_a_policy_once_at_its_most() -> None:
    cells = bench.invented_cells(np.random.default_rng(0))
    assert (bench.trainings(cells, False), bench.trainings(cells, True)) == (103, 81)
    a, b = cells[0], cells[1]  # |D_T| = 10, |D_S| = 100 and 250: one α = 1 policy
    spend_a = bench.Spend(dict.fromkeys(a.alphas, 10), dict.fromkeys(a.alphas, 50))
    trials_b = dict.fromkeys(b.alphas, 50) | {1.0: 200}
    spend_b = bench.Spend(dict.fromkeys(b.alphas, 10), trials_b)
    steps, trials = bench.total([a, b], [spend_a, spend_b], shared=False)
    assert steps == 10 * (len(a.alphas) + len(b.alphas))
    assert trials == 50 * (len(a.alphas) + len(b.alphas)) + 150
    steps, trials = bench.total([a, b], [spend_a, spend_b], shared=True)
    assert steps == 10 * (len(a.alphas) + len(b.alphas) - 1)
    assert trials == 50 * (len(a.alphas) + len(b.alphas) - 2) + 200
    read = bench.shared_trials([a, b], [spend_a, spend_b], shared=True)
    assert read[0][1.0] == read[1][1.0] == 200 and read[0][0.0] == 50


def test_the_per_alpha_floor_is_oracle_cost() -> None:
    for cell in bench.invented_cells(np.random.default_rng(1)):
        floor = bench.floor_spend(cell)
        expected = oracle_cost(cell.alphas, cell.final, steps=bench.STEPS,
                               rung_fractions=bench.RUNGS, trials=bench.TRIALS,
                               rounds=bench.ROUNDS, protected=(cell.natural,))
        assert (sum(floor.steps.values()), sum(floor.trials.values())) == expected


def _clear_cell(bench_module):  # type: ignore[no-untyped-def]
    """natural (protected) always succeeds, 0.5 never, α = 1 never; the signal ranks 0.5 worst."""
    def signal(alpha: float, fraction: float, rng: np.random.Generator) -> tuple[float, float]:
        return {0.1: 0.0, 0.5: 1.0, 1.0: 2.0}[alpha], 0.01

    cell = bench_module.Cell(4, 25, (0.1, 0.5, 1.0), {0.1: 1.0, 0.5: 0.0, 1.0: 0.0}, signal, 0.1)
    outcomes = {0.1: np.ones(200, bool), 0.5: np.zeros(200, bool), 1.0: np.zeros(200, bool)}
    return cell, outcomes


@pytest.mark.parametrize("rule", ["bayesian", "sequential"])
def test_run_family_stops_a_hopeless_baseline_and_keeps_the_best_to_the_cap(rule: str) -> None:
    cell, outcomes = _clear_cell(bench)
    spend = bench.run_family(cell, outcomes, np.random.default_rng(0), bench.Plan("p", rule=rule))
    # protected natural and α = 1 are not ranked; 0.5 is ranked alone and eta 1.5 keeps it
    assert spend.steps == dict.fromkeys(cell.alphas, bench.STEPS)
    assert spend.trials[0.1] == bench.TRIALS
    first_round = 50 if rule == "bayesian" else 25
    assert spend.trials[0.5] == spend.trials[1.0] == first_round


def test_run_family_ranked_eta2_prunes_at_the_first_rung() -> None:
    cell, outcomes = _clear_cell(bench)
    plan = bench.Plan("p", eta=2.0, protect_natural=False)
    spend = bench.run_family(cell, outcomes, np.random.default_rng(0), plan)
    assert spend.steps[0.5] == round(bench.STEPS / 9) and spend.trials[0.5] == 0
    assert spend.steps[0.1] == spend.steps[1.0] == bench.STEPS


def test_disagreements_count_differences_and_those_beyond_2_se() -> None:
    full = [{0.1: CheckpointStats(100, 200), 0.5: CheckpointStats(90, 200)},
            {0.1: CheckpointStats(150, 200), 0.5: CheckpointStats(60, 200)}]
    other = [{0.1: CheckpointStats(85, 200), 0.5: CheckpointStats(95, 200)},
             {0.1: CheckpointStats(0, 0), 0.5: CheckpointStats(60, 200)}]
    assert bench.disagreements(full, other) == (2, 1)
    assert bench.disagreements(full, full) == (0, 0)


def test_a_small_study_costs_the_full_grid_exactly() -> None:
    cells = bench.measured_cells(bench.read_snapshot())
    totals = bench.study(cells, np.random.default_rng(0))
    assert totals["full|False|steps"] == 27 * bench.STEPS
    assert totals["full|True|steps"] == 21 * bench.STEPS
    assert totals["full|False|trials"] == 27 * bench.TRIALS
    assert totals["floor|False|steps"] == totals["oracle_steps"]
    for plan in bench.PLANS:
        assert totals[f"{plan.name}|True|steps"] <= totals[f"{plan.name}|False|steps"]
        assert totals[f"{plan.name}|True|trials"] <= totals[f"{plan.name}|False|trials"]
