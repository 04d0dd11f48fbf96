"""``train.normalizer: sweep``: every training fits its normalizer on the sweep's largest
target and sim datasets, so α = 1 and α = 0 trainings get only the dataset they sample (plus
those two) and one serves every cell of its |D_T| (|D_S|)."""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path

from cotrainctl.plan.builder import Plan, build_plan
from cotrainctl.recipe.grid import expand
from cotrainctl.recipe.loader import load_recipe, load_recipe_text

RECIPES = Path(__file__).resolve().parents[2] / "recipes"
SWEEP = ["train.normalizer=sweep"]
GRID = """\
name: sn
policy: {preset: tiny, observations: state}
train: {steps: 10, batch_size: 4}
datasets:
  target: {env: target, demos: [2, 4], shard_size: 4}
  sim: {env: sim, demos: [10, 20], shard_size: 10}
  test: {demos: 2}
sweep:
  alpha: [0, natural, 1]
eval: {trials: 2}
"""


def _plan(recipe: Path | str, overrides: list[str] | None = None) -> Plan:
    loaded = (load_recipe(recipe, overrides) if isinstance(recipe, Path)
              else load_recipe_text(recipe, "sn.yaml", overrides))
    return build_plan(loaded.recipe, expand(loaded.recipe, loaded.source))


def _view_size(plan: Plan, task: str) -> int:
    return int(plan.tasks[task].params["n_episodes"])


def test_every_training_fits_on_the_largest_datasets_and_baselines_are_shared() -> None:
    plan = _plan(GRID, SWEEP)
    trainings = {cell.tasks["train"] for cell in plan.cells}
    # 4 cells × natural α, one α = 1 per |D_T| and one α = 0 per |D_S|
    assert len(trainings) == 4 + 2 + 2
    by_alpha: dict[float, set[str]] = defaultdict(set)
    for cell in plan.cells:
        by_alpha[cell.coords["alpha"]].add(cell.tasks["train"])
    largest = {}
    for task in trainings:
        inputs = plan.tasks[task].inputs
        largest[task] = (_view_size(plan, inputs["normalizer_target"]),
                         _view_size(plan, inputs["normalizer_sim"]))
    assert set(largest.values()) == {(4, 20)}  # the same two datasets for every training
    for task in by_alpha[1.0]:
        assert "sim" not in plan.tasks[task].inputs and "target" in plan.tasks[task].inputs
    for task in by_alpha[0.0]:
        assert "target" not in plan.tasks[task].inputs and "sim" in plan.tasks[task].inputs


def test_the_cell_normalizer_plans_what_it_planned() -> None:
    path = RECIPES / "quickstart.yaml"
    plain = _plan(path)
    assert not any(role.startswith("normalizer_") for spec in plain.tasks.values()
                   for role in spec.inputs)
    swept = _plan(path, SWEEP)
    trainings = [s for s in swept.tasks.values() if s.kind == "train"]
    assert len(trainings) == 7  # the α = 1 policy serves all three |D_S|
