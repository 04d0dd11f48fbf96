"""The store → analysis adapter and real-world records, on a store with fabricated results."""

from __future__ import annotations

from pathlib import Path

import pytest

from cotrainctl.plan.builder import build_plan
from cotrainctl.recipe.grid import expand
from cotrainctl.recipe.loader import load_recipe_text
from cotrainctl.store.db import Store
from cotrainctl.store.events import upsert_metrics, upsert_trials
from cotrainctl.store.models import TaskModel, TaskState
from cotrainctl.store.results import load_sweep_results
from cotrainctl.store.writes import record_plan

RECIPE = """\
name: fab
policy: {preset: tiny}
train: {steps: 10}
datasets:
  target: {demos: [10], shard_size: 10}
  sim: {env: sim, demos: [100, 400], shard_size: 50}
sweep:
  alpha: [natural, 0.5, 1]
eval: {trials: 4, prune: none}
"""


def fabricate(store: Store) -> dict[tuple[int, str], str]:
    """Record the plan, then mark trains/evals done with known trials and metrics."""
    loaded = load_recipe_text(RECIPE, "fab.yaml")
    plan = build_plan(loaded.recipe, expand(loaded.recipe, loaded.source))
    record_plan(store, plan, recipe_text=loaded.text)
    evals = {}
    with store.session() as session:
        for cell in plan.cells:
            c = cell.coords
            eval_id, train_id = cell.tasks["eval"], cell.tasks["train"]
            evals[(c.sim_demos, c.alpha_label)] = train_id
            successes = {"natural": 3, "0.5": 2, "1": 1}[c.alpha_label]
            session.query(TaskModel).filter(TaskModel.id.in_([eval_id, train_id])).update(
                {"state": TaskState.SUCCEEDED}, synchronize_session=False)
            session.query(TaskModel).filter(TaskModel.id == eval_id).update(
                {"summary": {"best_checkpoint": "200"}}, synchronize_session=False)
            upsert_trials(session, eval_id, [
                {"checkpoint": "200", "trial": i, "success": i < successes,
                 "failure_reason": None if i < successes else "timeout",
                 "behaviour": [1.0, 0.5, 0.1]} for i in range(4)])
            upsert_metrics(session, train_id, {("test_loss", 100): 0.5, ("test_loss", 200): 0.25,
                                               ("action_mse", 200): 0.01})
    return evals


def test_policies_carry_trials_metrics_and_coordinates(store: Store) -> None:
    fabricate(store)
    with store.session(readonly=True) as session:
        results = load_sweep_results(session, "fab")
    assert len(results.policies) == 6 and not results.missing
    by = {(p.sim_demos, p.alpha_label): p for p in results.policies}
    natural = by[(100, "natural")]
    assert natural.alpha == pytest.approx(10 / 110)
    assert (natural.n_trials, natural.n_success) == (4, 3)
    assert natural.failure_reasons == {"timeout": 1}
    assert natural.best_checkpoint == 200
    assert natural.test_loss == 0.25 and natural.action_mse == 0.01
    assert natural.test_loss_curve == {100: 0.5, 200: 0.25}
    assert len(natural.behaviour_curves) == 4
    from cotrainctl.evaluate.protocol import RolloutConfig

    # the rollouts' sampling rate, so the report plots seconds
    assert results.behaviour_hz == RolloutConfig().behaviour_hz
    # the target-only policy is one task per cell: its normalizer spans the cell's sim data
    assert by[(100, "1")].policy_id != by[(400, "1")].policy_id


def test_window_ses_and_the_stand_still_baseline_reach_the_policies(store: Store) -> None:
    trains = fabricate(store)
    recorded = trains[(100, "0.5")]
    with store.session() as session:
        upsert_metrics(session, recorded, {("action_mse_se", 200): 0.002,
                                           ("test_loss_se", 100): 0.05, ("test_loss_se", 200): 0.02,
                                           ("stand_still_mse", 200): 0.04,
                                           ("stand_still_mse_se", 200): 0.003})
    with store.session(readonly=True) as session:
        results = load_sweep_results(session, "fab")
    by = {p.policy_id: p for p in results.policies}
    policy = by[recorded]
    assert (policy.action_mse, policy.action_mse_se) == (0.01, 0.002)
    assert (policy.test_loss_se, policy.stand_still_mse, policy.stand_still_mse_se) == (
        0.02, 0.04, 0.003)
    assert policy.test_loss_se_curve == {100: 0.05, 200: 0.02}
    assert policy.stand_still_mse_curve == {200: 0.04}
    # the other policies recorded none of them: nothing invented
    old = by[trains[(100, "natural")]]
    assert old.action_mse_se is None and old.stand_still_mse is None
    assert old.stand_still_mse_curve == {} and old.action_mse_se_curve == {}


def test_unfinished_evaluations_are_reported_missing(store: Store) -> None:
    loaded = load_recipe_text(RECIPE, "fab.yaml")
    record_plan(store, build_plan(loaded.recipe, expand(loaded.recipe, loaded.source)))
    with store.session(readonly=True) as session:
        results = load_sweep_results(session, "fab")
    assert results.policies == []
    assert results.missing == ["evaluations not finished: 6 pending"]


def test_record_real_trials_from_csv(store_dir: Path, monkeypatch, capsys,  # type: ignore[no-untyped-def]
                                     tmp_path: Path) -> None:
    from tests.cli.test_cli_core import cli

    store = Store.open(store_dir)
    evals = fabricate(store)
    policy = evals[(100, "natural")]
    csv = tmp_path / "results.csv"
    csv.write_text("trial,success,note\n" + "".join(
        f"{i},{'s' if i < 15 else 'f'},\n" for i in range(20)))
    code, out, err = cli(monkeypatch, capsys, "record", policy[:10], "--trials", str(csv),
                         "--store", str(store_dir))
    assert code == 0, err
    assert "recorded 20 real trials" in out and "15 successes" in out
    with store.session(readonly=True) as session:
        results = load_sweep_results(session, "fab")
    real = [p for p in results.policies if p.real]
    assert len(real) == 1 and real[0].policy_id == policy
    assert (real[0].n_trials, real[0].n_success) == (20, 15)
    bad = tmp_path / "bad.csv"
    bad.write_text("trial,success\n0,maybe\n")
    code, _, err = cli(monkeypatch, capsys, "record", policy[:10], "--trials", str(bad),
                       "--store", str(store_dir))
    assert code == 2 and f"{bad}:2" in err
    with store.session(readonly=True) as session:
        assert len([p for p in load_sweep_results(session, "fab").policies if p.real]) == 1


def test_the_recipes_report_block_and_its_overrides_reach_the_report(store: Store) -> None:
    from cotrainctl.recipe.loader import report_block
    from cotrainctl.report.sections import build_sections

    text = RECIPE + "report: {plateaus: false}\n"
    overrides = ["report.power_laws=[test_loss]"]
    loaded = load_recipe_text(text, "fab.yaml", overrides)
    plan = build_plan(loaded.recipe, expand(loaded.recipe, loaded.source))
    record_plan(store, plan, recipe_text=text, overrides=overrides)
    with store.session(readonly=True) as session:
        results = load_sweep_results(session, "fab")
    assert "report" not in results.recipe  # the store reads no recipe: report builders merge it
    results.recipe.update(report_block(results.recipe))
    assert results.recipe["report"] == {"best_alpha": True, "plateaus": False,
                                        "power_laws": ["test_loss"],
                                        "power_law_points": "chosen"}
    sections = {s.id: s for s in build_sections(results, n_bootstrap=10)}
    assert sections["plateaus"].missing == ["turned off by the recipe (`report.plateaus: false`)"]
    assert not sections["plateaus"].tables
    # only the metric the override kept is fitted (one |D_T| here, so it is reported missing)
    notes = sections["power-laws"].missing
    assert notes and all(n.startswith("test_loss") for n in notes)


def test_report_draws_the_demos_of_the_largest_training_datasets(store: Store) -> None:
    from cotrainctl.api import demo_behaviour
    from cotrainctl.store.results import training_datasets
    from cotrainctl.testing.datasets import write_synthetic_dataset

    fabricate(store)
    with store.session() as session:
        session.query(TaskModel).filter(TaskModel.kind == "dataset").update(
            {"state": TaskState.SUCCEEDED}, synchronize_session=False)
        views = {(t.params.get("n_episodes"), t.id) for t in session.query(TaskModel)
                 .filter(TaskModel.kind == "dataset")}
    with store.session(readonly=True) as session:
        chosen = training_datasets(session, "fab")
    by_id = {task_id: n for n, task_id in views}
    assert set(chosen) == {"target", "sim"}
    assert by_id[chosen["sim"]] == 400 and by_id[chosen["target"]] == 10
    # give the chosen target view real episodes; the sim view has none on disk and is skipped
    folder = store.layout.artifact_dir("dataset", chosen["target"])
    folder.mkdir(parents=True)
    write_synthetic_dataset(folder / "episodes.zarr", 3, image_size=8, length=25, seed=0)
    with store.session(readonly=True) as session:
        curves = demo_behaviour(store, session, "fab")
    assert list(curves) == ["D_T"] and len(curves["D_T"]) == 3
    assert all(c[0] == 1.0 and len(c) == 3 for c in curves["D_T"])  # 25 frames at 10 Hz
