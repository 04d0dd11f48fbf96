"""The gates' decisions from given numbers: rung promotion and Bayesian stopping, as pure
functions and as the ``select``/``stop`` kinds run in process."""

from __future__ import annotations

import json

import numpy as np
import pytest

from cotrainctl.analysis.adaptive import Candidate, promote, simulate_family, stop_round
from cotrainctl.evaluate.pruning import CheckpointStats
from cotrainctl.tasks.execute import input_ref, run_inline

ALPHAS = [0.0, 0.1, 0.25, 0.5, 0.75, 1.0]


def test_eta_keeps_the_best_half_and_the_baselines() -> None:
    values = {0.0: 5.0, 0.1: 1.0, 0.25: 2.0, 0.5: 3.0, 0.75: 4.0, 1.0: 6.0}
    decision = promote([Candidate(a, v, 0.1) for a, v in values.items()], keep="eta", eta=2)
    # the best 2 of the 4 α between the baselines, plus α = 0 and 1
    assert decision.promoted == [0.0, 0.1, 0.25, 1.0]
    assert list(decision.pruned) == [0.5, 0.75] and "best 2 of 4" in decision.pruned[0.75]
    assert decision.best == 0.1


def test_eta_four_keeps_a_quarter() -> None:
    values = {0.0: 0.5, 0.1: 1.0, 0.25: 2.0, 0.5: 3.0, 0.75: 4.0, 1.0: 6.0}
    decision = promote([Candidate(a, v) for a, v in values.items()], keep="eta", eta=4)
    assert decision.promoted == [0.0, 0.1, 1.0] and decision.best == 0.0
    assert sorted(decision.pruned) == [0.25, 0.5, 0.75]


def test_can_be_best_keeps_what_is_within_the_margin() -> None:
    # best 1.0 ± 0.1; 1.2 ± 0.1 is 1.41 combined SE away (kept at margin 2), 2.0 is not
    candidates = [Candidate(0.1, 1.0, 0.1), Candidate(0.25, 1.2, 0.1), Candidate(0.5, 2.0, 0.1),
                  Candidate(1.0, 9.0, 0.1)]
    decision = promote(candidates, keep="can_be_best", margin=2.0)
    assert decision.promoted == [0.1, 0.25, 1.0]
    assert list(decision.pruned) == [0.5]


def test_a_non_finite_signal_ranks_last() -> None:
    decision = promote([Candidate(0.25, float("nan")), Candidate(0.5, 1.0),
                        Candidate(0.75, 2.0)], eta=2)
    assert decision.promoted == [0.5, 0.75] and list(decision.pruned) == [0.25]


def test_stop_round_stops_the_clearly_worse_and_decides_a_lone_best() -> None:
    counts = {0.25: CheckpointStats(45, 50), 0.5: CheckpointStats(44, 50),
              1.0: CheckpointStats(10, 50)}
    first = stop_round(counts, after_trials=50, threshold=0.02)
    assert first.best == 0.25 and first.go_on == [0.25, 0.5] and list(first.stopped) == [1.0]
    assert first.stopped[1.0] < 1e-6 and not first.decided
    lone = {0.25: CheckpointStats(45, 50), 1.0: CheckpointStats(10, 50)}
    alone = stop_round(lone, after_trials=50, threshold=0.02, best_to_cap=False)
    assert alone.decided and alone.go_on == [] and set(alone.stopped) == {0.25, 1.0}
    to_cap = stop_round(lone, after_trials=50, threshold=0.02)
    assert to_cap.decided and to_cap.go_on == [0.25] and list(to_cap.stopped) == [1.0]


def _curve(alpha: float, fraction: float, best: float) -> float:
    """A success curve peaked at α = ``best`` that grows with training (invented)."""
    return float(np.clip(0.25 + 0.5 * fraction - 1.2 * (alpha - best) ** 2, 0.02, 0.98))


def test_the_stopping_rule_keeps_the_true_best_in_95_percent_of_simulated_cells() -> None:
    rng = np.random.default_rng(1215)
    kept, saved = [], []
    for _ in range(300):
        best = float(rng.choice([0.1, 0.25, 0.5, 0.75]))

        def success(a: float, f: float, best: float = best) -> float:
            return _curve(a, f, best)

        def signal(a: float, f: float, g: np.random.Generator, best: float = best) -> tuple:
            return (1.0 - success(a, f) + g.normal(0, 0.03), 0.03)

        out = simulate_family(ALPHAS, success, signal, rng, steps=1000, rung_fractions=[],
                              trials=200, rounds=[50, 50, 100], threshold=0.02)
        kept.append(out.true_best_kept)
        saved.append(out.adaptive_trials / out.full_trials)
    assert np.mean(kept) >= 0.95
    assert np.mean(saved) < 0.8  # and it does stop trials


def test_select_kind_writes_the_promotion(tmp_path) -> None:
    inputs = {}
    for i, (alpha, mse) in enumerate([(0.0, 0.9), (0.25, 0.1), (0.5, 0.2), (0.75, 0.5),
                                      (1.0, 0.95)]):
        folder = tmp_path / f"rung{i}"
        folder.mkdir()
        (folder / "policy.json").write_text(json.dumps({
            "latest": 10, "checkpoints": [10],
            "metrics": {"10": {"action_mse": mse, "action_mse_se": 0.01}}}))
        inputs[f"a{i}"] = input_ref("train", f"t{i}", folder, {"alpha": alpha})
    out = run_inline("select", {"rung": 0, "at_step": 10, "signal": "action_mse", "eta": 2},
                     tmp_path, task_id="sel", inputs=inputs)
    decision = json.loads((out / "decision.json").read_text())
    assert decision["promoted"] == [0.0, 0.25, 0.5, 1.0]
    assert [p["alpha"] for p in decision["pruned"]] == [0.75]
    assert decision["best"] == 0.25


def test_stop_kind_reads_each_alphas_chosen_checkpoint(tmp_path) -> None:
    inputs = {}
    for i, (successes, n) in enumerate([(9, 10), (1, 10), (8, 10)]):
        folder = tmp_path / f"eval{i}"
        folder.mkdir()
        (folder / "results.json").write_text(json.dumps({
            "best_checkpoint": "latest",
            "per_checkpoint": {"latest": {"n": n, "successes": successes}}}))
        inputs[f"a{i}"] = input_ref("eval", f"e{i}", folder, {})
    out = run_inline("stop", {"round": 0, "after_trials": 10, "threshold": 0.05,
                              "alphas": [0.25, 0.5, 1.0]}, tmp_path, task_id="stop",
                     inputs=inputs)
    decision = json.loads((out / "decision.json").read_text())
    assert decision["best"] == 0.25 and decision["go_on"] == [0.25, 1.0]
    assert [s["alpha"] for s in decision["stopped"]] == [0.5]
    with pytest.raises(Exception, match="alphas"):
        run_inline("stop", {"round": 0, "after_trials": 10, "alphas": []}, tmp_path,
                   task_id="bad", inputs=inputs)


def test_the_oracle_floor_trains_baselines_protected_and_best_to_the_end() -> None:
    from cotrainctl.analysis.adaptive import oracle_cost

    alphas = [0.0, 0.1, 0.25, 0.5, 1.0]
    final = {0.0: 0.1, 0.1: 0.4, 0.25: 0.6, 0.5: 0.5, 1.0: 0.3}
    steps, trials = oracle_cost(alphas, final, steps=900, rung_fractions=[1 / 9, 1 / 3],
                                trials=200, rounds=[50, 50, 100], protected=[0.1])
    # 0, 0.1 (protected), 0.25 (best), 1 to the end; 0.5 to the first rung (100 steps)
    assert steps == 4 * 900 + 100
    # every trial of the best and a first round of 50 of the three other fully trained α
    assert trials == 200 + 3 * 50
    # no rung: everything trains to the end
    assert oracle_cost(alphas, final, steps=900, rung_fractions=[], trials=200,
                       rounds=[50, 50, 100])[0] == 5 * 900


def test_the_sequential_rule_stops_the_decided_and_the_undecidable() -> None:
    from cotrainctl.analysis.adaptive import stop_round_sequential

    counts = {0.25: CheckpointStats(40, 48), 0.5: CheckpointStats(38, 48),
              1.0: CheckpointStats(5, 48)}
    early = stop_round_sequential(counts, after_trials=48, cap=200, error=0.05)
    # α = 1 is decided against; α = 0.5 is open with 152 trials to go
    assert early.best == 0.25 and early.go_on == [0.25, 0.5] and list(early.stopped) == [1.0]
    assert "decided" in early.reasons[1.0] and not early.decided
    verdicts = {c.alpha: c.verdict for c in early.comparisons}
    assert verdicts == {0.5: "open", 1.0: "best better"}
    # K = 3: each one-sided test at 0.05 / 4; the decided comparison's e-value is past 1/level
    assert early.level == pytest.approx(0.0125)
    assert next(c for c in early.comparisons if c.alpha == 1.0).e_best >= 80
    late = {0.25: CheckpointStats(160, 192), 0.5: CheckpointStats(158, 192)}
    near_cap = stop_round_sequential(late, after_trials=192, cap=200, error=0.05, n_alphas=3)
    assert near_cap.decided and near_cap.go_on == [0.25]
    assert "cannot be decided" in near_cap.reasons[0.5]
    json_out = near_cap.to_json()
    assert json_out["rule"] == "sequential" and json_out["error"] == 0.05
    assert json_out["comparisons"][0]["verdict"] == "undecidable"
    with pytest.raises(ValueError, match="192 trials"):
        stop_round_sequential({0.25: CheckpointStats(1, 191), 0.5: CheckpointStats(1, 192)},
                              after_trials=192, cap=200, error=0.05)


def _eval_outputs(tmp_path, rows) -> dict:
    inputs = {}
    for i, row in enumerate(rows):
        folder = tmp_path / f"eval{i}"
        folder.mkdir()
        results = row if isinstance(row, dict) else {
            "best_checkpoint": "latest",
            "per_checkpoint": {"latest": {"n": row[1], "successes": row[0]}}}
        (folder / "results.json").write_text(json.dumps(results))
        inputs[f"a{i}"] = input_ref("eval", f"e{i}", folder, {})
    return inputs


def test_stop_kind_with_the_sequential_rule_records_rule_evalues_and_error(tmp_path) -> None:
    # the α pruned at a rung takes no part and no share of the error budget
    inputs = _eval_outputs(tmp_path, [(22, 24), (2, 24), {"pruned": {"at_step": 9}}])
    out = run_inline("stop", {"round": 0, "after_trials": 24, "rule": "sequential",
                              "error": 0.05, "cap": 48, "alphas": [0.25, 0.5, 1.0]},
                     tmp_path, task_id="seq", inputs=inputs)
    decision = json.loads((out / "decision.json").read_text())
    assert decision["rule"] == "sequential" and decision["error"] == 0.05
    assert decision["cap"] == 48 and decision["level"] == 0.025
    assert decision["decided"] and decision["go_on"] == [0.25]
    (stopped,) = decision["stopped"]
    assert stopped["alpha"] == 0.5 and "decided" in stopped["reason"]
    (comparison,) = decision["comparisons"]
    assert comparison["e_best"] >= decision["e_threshold"] == 40
    with pytest.raises(Exception, match="cap"):
        run_inline("stop", {"round": 0, "after_trials": 24, "rule": "sequential",
                            "alphas": [0.25, 0.5]}, tmp_path, task_id="nocap", inputs=inputs)


def test_an_alpha_the_sequential_gate_stopped_passes_its_round_through_with_the_reason(
        tmp_path) -> None:
    inputs = _eval_outputs(tmp_path, [(22, 24), (2, 24)])
    gate = run_inline("stop", {"round": 0, "after_trials": 24, "rule": "sequential",
                               "cap": 48, "alphas": [0.25, 0.5]}, tmp_path, task_id="gate",
                      inputs=inputs)
    policy = tmp_path / "policy"
    policy.mkdir()
    (policy / "policy.json").write_text(json.dumps({"latest": 10, "checkpoints": [10]}))
    out = run_inline("eval", {"trials": 48, "upto": 30, "prune": "none",
                              "checkpoints": "latest"}, tmp_path, task_id="round1",
                     inputs={"policy": input_ref("train", "p", policy, {"alpha": 0.5}),
                             "previous": inputs["a1"], "gate": input_ref("stop", "gate", gate)})
    stopped = json.loads((out / "results.json").read_text())["stopped"]
    assert stopped["after_trials"] == 24 and stopped["round"] == 0
    assert stopped["reason"].startswith("decided: the best α (0.25) is better")


def test_simulated_cells_under_the_sequential_rule_save_trials_and_keep_the_answer() -> None:
    rng = np.random.default_rng(1224)
    close, saved = [], []
    for _ in range(100):
        best = float(rng.choice([0.1, 0.25, 0.5, 0.75]))

        def success(a: float, f: float, best: float = best) -> float:
            return _curve(a, f, best)

        def signal(a: float, f: float, g: np.random.Generator) -> tuple:
            return (1.0 - success(a, f) + g.normal(0, 0.03), 0.03)

        out = simulate_family(ALPHAS, success, signal, rng, steps=1000, rung_fractions=[],
                              trials=200, rounds=[1] * 8, threshold=0.02, rule="sequential",
                              error=0.05)
        full, adaptive = out.full_counts, out.adaptive_counts
        # the adaptive answer's rate is within 2 SE of the full grid's best
        close.append(full.rate - adaptive.rate <= 2 * float(np.hypot(full.se, adaptive.se)))
        saved.append(out.adaptive_trials / out.full_trials)
    assert np.mean(close) >= 0.95
    assert np.mean(saved) < 0.9
