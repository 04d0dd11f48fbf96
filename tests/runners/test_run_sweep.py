"""``run_sweep``: the library entry point that ``cotrainctl run`` is a thin layer over."""

from __future__ import annotations

import time
from pathlib import Path

import pytest

from cotrainctl.errors import RecipeError, UsageError
from cotrainctl.recipe.loader import load_recipe_text
from cotrainctl.store.db import Store
from cotrainctl.store.models import AttemptModel, SweepModel, TaskModel, TaskState

RECIPE = """\
name: api-test
policy: {preset: tiny, observations: state, down_dims: [16, 32, 64]}
train: {steps: 2, batch_size: 4, warmup_steps: 0, checkpoints: 1, device: cpu}
datasets:
  target: {env: target, expert: planner, demos: 1, shard_size: 1}
  sim: {env: sim, expert: planner, demos: 1, shard_size: 1}
  test: {demos: 1}
sweep:
  alpha: [0.5]
eval: {env: target, trials: 1, time_limit_s: 2, checkpoints: latest, prune: none, n_envs: 1}
"""


def _recipe(tmp_path: Path, text: str = RECIPE) -> Path:
    path = tmp_path / "api.yaml"
    path.write_text(text)
    return path


def test_a_dry_run_plans_and_touches_no_store(tmp_path: Path) -> None:
    from cotrainctl import run_sweep

    outcome = run_sweep(_recipe(tmp_path), store=tmp_path / "store", dry_run=True,
                        overrides=["train.steps=3"])
    assert outcome.dry_run and outcome.name == "api-test"
    assert outcome.exit_code == 0 and outcome.counts == {}
    kinds = sorted({spec.kind for spec in outcome.plan.tasks.values()})
    assert {"train", "eval"} <= set(kinds)
    train = next(s for s in outcome.plan.tasks.values() if s.kind == "train")
    assert train.params["steps"] == 3  # the override reached the plan
    assert not (tmp_path / "store").exists()
    # a Recipe model plans the same tasks as the file it came from
    model = load_recipe_text(RECIPE, "api.yaml").recipe
    same = run_sweep(model, dry_run=True, overrides=["train.steps=3"])
    assert list(same.plan.tasks) == list(outcome.plan.tasks)


def test_bad_input_raises_before_the_store_is_created(tmp_path: Path) -> None:
    from cotrainctl import run_sweep

    with pytest.raises(RecipeError, match="train.steps"):
        run_sweep(_recipe(tmp_path), store=tmp_path / "store", overrides=["train.steps=-1"])
    with pytest.raises(UsageError, match="no such runner profile"):
        run_sweep(_recipe(tmp_path), store=tmp_path / "store", profile=tmp_path / "nope.yaml")
    assert not (tmp_path / "store").exists()


@pytest.mark.parametrize("variable, value", [("COTRAINCTL_MALLOC", "jemalloc"),
                                             ("COTRAINCTL_TUNING", "fast")])
def test_a_bad_environment_setting_raises_before_the_store_is_created(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, variable: str, value: str) -> None:
    from cotrainctl import run_sweep

    monkeypatch.setenv(variable, value)
    with pytest.raises(UsageError, match=rf"\${variable} must be one of .*; got '{value}'"):
        run_sweep(_recipe(tmp_path), store=tmp_path / "store")
    assert not (tmp_path / "store").exists()


@pytest.mark.slow
def test_run_sweep_records_and_runs_every_task(tmp_path: Path) -> None:
    """A real (tiny) sweep: every task succeeds once, the store holds the sweep, its tasks, one
    closed attempt each; running it again changes nothing."""
    from cotrainctl import SweepProgress, run_sweep

    seen: list[str] = []

    class Watch(SweepProgress):
        def started(self, start):  # type: ignore[no-untyped-def]
            seen.append(f"started {start.tasks} {start.new_tasks}")

        def finished(self) -> None:
            seen.append("finished")

    loaded = load_recipe_text(RECIPE, "api.yaml")
    store = tmp_path / "store"
    start = time.perf_counter()
    outcome = run_sweep(loaded, store=store, progress=Watch())
    assert outcome.exit_code == 0, outcome.events
    n = len(outcome.task_ids)
    assert outcome.counts == {TaskState.SUCCEEDED: n} and outcome.new_tasks == n
    assert seen == [f"started {n} {n}", "finished"]
    db = Store.open(store)
    with db.session(readonly=True) as session:
        sweep = session.query(SweepModel).filter_by(name="api-test").one()
        assert sweep.recipe_text == RECIPE and sweep.overrides == []
        rows = session.query(TaskModel).filter(TaskModel.id.in_(outcome.task_ids)).all()
        assert {r.state for r in rows} == {TaskState.SUCCEEDED} and len(rows) == n
        assert all(r.lease_owner is None and r.attempts == 1 for r in rows)
        attempts = session.query(AttemptModel).all()
        assert len(attempts) == n
        assert all(a.ended_at is not None and a.state == TaskState.SUCCEEDED for a in attempts)
    again = run_sweep(loaded, store=db)
    assert again.exit_code == 0 and again.new_tasks == 0
    with db.session(readonly=True) as session:
        assert session.query(AttemptModel).count() == n  # nothing ran twice
    db.dispose()
    print(f"sweep of {n} tasks in {time.perf_counter() - start:.1f} s")
