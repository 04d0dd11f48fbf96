"""The learning checks, end to end (``-m slow``: the state check, about 15 minutes on 2 CPU
cores; ``-m hour``: the pixel check, about 40).

Runs ``recipes/checks/state_learning.yaml`` through ``cotrainctl run`` on a fresh store —
planner demos in sim, a state diffusion policy, 50 evaluation trials in sim with the paper's
criteria — and requires what the platform exists for: a policy that succeeds.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


def _bench():  # type: ignore[no-untyped-def]
    spec = importlib.util.spec_from_file_location("bench_learning_check",
                                                  ROOT / "bench" / "bench_learning_check.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.slow
def test_a_state_policy_learns_the_task_in_sim(tmp_path) -> None:
    bench = _bench()
    code, wall_s = bench.run_recipe(bench.STATE_CHECK, tmp_path / "store", [])
    assert code == 0
    figures = bench.store_figures(tmp_path / "store")
    (evaluation,) = figures["evals"]
    best = evaluation["per_checkpoint"][str(evaluation["best_checkpoint"])]
    assert best["n"] >= bench.PASS_TRIALS
    rate = best["successes"] / best["n"]
    assert rate >= bench.PASS_RATE, f"{best['successes']}/{best['n']} successes"


@pytest.mark.slow
@pytest.mark.hour
def test_a_pixel_policy_learns_the_task_in_sim(tmp_path) -> None:
    """The pixel check (``-m hour``: about 40 minutes on 2 CPU cores, more on a loaded
    machine; not in CI's slow step): camera images and the pusher pose, >= 80 % over 50 trials
    at the best of four checkpoints, training within the bar."""
    bench = _bench()
    code, _ = bench.run_recipe(bench.PIXEL_CHECK, tmp_path / "store", [])
    assert code == 0
    figures = bench.store_figures(tmp_path / "store")
    (evaluation,) = figures["evals"]
    assert len(evaluation["per_checkpoint"]) >= 4  # the success curve against steps
    best = evaluation["per_checkpoint"][str(evaluation["best_checkpoint"])]
    assert best["n"] >= bench.PASS_TRIALS
    assert best["successes"] / best["n"] >= bench.PASS_RATE, f"{best['successes']}/{best['n']}"
    (train,) = figures["trains"]
    assert train["seconds"] <= bench.PIXEL_TRAIN_MINUTES * 60


def test_the_bench_runs_the_check_recipe_from_a_test_process(tmp_path) -> None:
    """The slow check's plumbing, shrunk: the recipe runs through the console script even though
    the test process names test-only plugin kinds, and the bench reads its figures back."""
    bench = _bench()
    tiny = ["datasets.target.demos=4", "datasets.target.shard_size=2", "datasets.test.demos=2",
            "train.steps=20", "train.batch_size=8", "eval.trials=2"]
    code, _ = bench.run_recipe(bench.STATE_CHECK, tmp_path / "store", tiny)
    assert code == 0
    figures = bench.store_figures(tmp_path / "store")
    (evaluation,) = figures["evals"]
    best = evaluation["per_checkpoint"][str(evaluation["best_checkpoint"])]
    assert best["n"] == 2
    assert [train["steps"] for train in figures["trains"]] == [20]
