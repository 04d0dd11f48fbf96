"""Every task the planner writes has params its kind accepts (strict models, no extras)."""

from __future__ import annotations

import pytest

from cotrainctl.plan.builder import build_plan
from cotrainctl.recipe.grid import expand
from cotrainctl.recipe.loader import load_recipe_text
from cotrainctl.tasks.registry import get_kind

RECIPE = """\
name: kinds
policy: {preset: tiny, strategy: mmd, loss_weight: 0.1}
train: {steps: 10}
finetune: {steps: 5}
datasets:
  target: {demos: [5], shard_size: 5}
  sim: {env: sim, demos: 20, shard_size: 10, shifts: {color_mean: 0.2}}
sweep:
  alpha: [0, natural, 1]
"""


@pytest.mark.parametrize("kind", ["datagen", "dataset", "train", "finetune", "eval"])
def test_planned_params_validate(kind: str) -> None:
    loaded = load_recipe_text(RECIPE, "kinds.yaml")
    plan = build_plan(loaded.recipe, expand(loaded.recipe, loaded.source))
    specs = [t for t in plan.tasks.values() if t.kind == kind]
    assert specs, f"the recipe plans no {kind} task"
    model = get_kind(kind).Params
    for spec in specs:
        model.model_validate(spec.params)


def test_alpha_search_params_validate() -> None:
    text = RECIPE.replace("  alpha: [0, natural, 1]", "  alpha: {search: optuna, trials: 3}")
    loaded = load_recipe_text(text, "kinds.yaml")
    plan = build_plan(loaded.recipe, expand(loaded.recipe, loaded.source))
    specs = [t for t in plan.tasks.values() if t.kind == "alpha_search"]
    assert len(specs) == 1
    get_kind("alpha_search").Params.model_validate(specs[0].params)
