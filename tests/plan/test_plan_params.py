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


@pytest.mark.parametrize("kind", ["datagen", "render", "dataset", "train", "finetune", "eval"])
def test_planned_params_validate(kind: str) -> None:
    loaded = load_recipe_text(RECIPE, "kinds.yaml")
    plan = build_plan(loaded.recipe, expand(loaded.recipe, loaded.source))
    specs = [t for t in plan.tasks.values() if t.kind == kind]
    assert specs, f"the recipe plans no {kind} task"
    model = get_kind(kind).Params
    for spec in specs:
        model.model_validate(spec.params)


def test_every_task_of_every_shipped_recipe_validates() -> None:
    """Whatever kinds a recipe plans (a new kind needs no entry here), the params validate
    and round-trip: the planner builds them from the kind's own params model."""
    from pathlib import Path

    from cotrainctl.recipe.loader import load_recipe

    seen: set[str] = set()
    for path in sorted((Path(__file__).resolve().parents[2] / "recipes").rglob("*.yaml")):
        loaded = load_recipe(path)
        plan = build_plan(loaded.recipe, expand(loaded.recipe, loaded.source))
        checked: set[str] = set()
        for spec in plan.tasks.values():
            if spec.params_json in checked:
                continue
            checked.add(spec.params_json)
            model = get_kind(spec.kind).Params
            assert model.model_validate(spec.params).model_dump(
                mode="json", include=set(spec.params)) == spec.params, (path.name, spec.label)
            seen.add(spec.kind)
    assert {"datagen", "render", "import", "dataset", "train", "finetune", "eval", "probe",
            "knn"} <= seen


def test_alpha_search_params_validate() -> None:
    text = RECIPE.replace("  alpha: [0, natural, 1]", "  alpha: {search: optuna, trials: 3}")
    loaded = load_recipe_text(text, "kinds.yaml")
    plan = build_plan(loaded.recipe, expand(loaded.recipe, loaded.source))
    specs = [t for t in plan.tasks.values() if t.kind == "alpha_search"]
    assert len(specs) == 1
    get_kind("alpha_search").Params.model_validate(specs[0].params)


def _train_params(text: str) -> list[dict]:
    loaded = load_recipe_text(text, "kinds.yaml")
    plan = build_plan(loaded.recipe, expand(loaded.recipe, loaded.source))
    return [t.params for t in plan.tasks.values() if t.kind == "train"]


def test_down_dims_reach_the_train_params_only_when_set() -> None:
    assert all("down_dims" not in p for p in _train_params(RECIPE))
    narrow = RECIPE.replace("loss_weight: 0.1}", "loss_weight: 0.1, down_dims: [32, 64, 128]}")
    params = _train_params(narrow)
    assert params and all(p["down_dims"] == [32, 64, 128] for p in params)


def test_bad_down_dims_are_a_recipe_error() -> None:
    from cotrainctl.errors import RecipeError

    bad = RECIPE.replace("loss_weight: 0.1}", "loss_weight: 0.1, down_dims: [32, 60]}")
    with pytest.raises(RecipeError, match=r"kinds.yaml:2.*down_dims.*multiples of 8"):
        load_recipe_text(bad, "kinds.yaml")


def _knn_params(text: str) -> list[dict]:
    loaded = load_recipe_text(text, "kinds.yaml")
    plan = build_plan(loaded.recipe, expand(loaded.recipe, loaded.source))
    return [t.params for t in plan.tasks.values() if t.kind == "knn"]


def test_knn_rolls_out_in_the_scenarios_the_datasets_came_from() -> None:
    shifted = RECIPE + "analysis: {knn: true}\n"
    params = _knn_params(shifted)
    assert params, "the recipe plans no knn task"
    for p in params:
        assert p["sim_shifts"] == {"color_mean": 0.2} and "target_shifts" not in p
        assert "sim_env" not in p and "target_env" not in p
        get_kind("knn").Params.model_validate(p)
    # unshifted default scenarios: the params (and task ids) are as before
    plain = shifted.replace(", shifts: {color_mean: 0.2}", "")
    assert all(not {"sim_shifts", "sim_env", "target_env"} & set(p) for p in _knn_params(plain))


def test_knn_params_name_each_domains_scene() -> None:
    from cotrainctl.tasks.analysis import KnnParams

    p = KnnParams(sim_env="sim_no_physics_gap", sim_shifts={"color_mean": 0.2})
    assert p.scene("sim") == ("sim_no_physics_gap", {"color_mean": 0.2})
    assert p.scene("target") == ("target", {})
