"""The registries are the one list of each name: recipes, the planner and the runtime agree."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from cotrainctl.errors import RecipeError, UsageError
from cotrainctl.experts import EXPERTS
from cotrainctl.plan.builder import build_plan
from cotrainctl.policy.config import (
    PRESET_IMAGE_SIZE,
    PRESETS,
    STRATEGIES,
    PolicyConfig,
    StrategyConfig,
    StrategyInfo,
    check_alpha,
)
from cotrainctl.recipe.grid import expand
from cotrainctl.recipe.loader import load_recipe_text
from cotrainctl.sim.scenario import ENVIRONMENTS, SCENARIO_DIR, load_scenario, preset_names
from cotrainctl.tasks.registry import get_kind, kind_version, known_kinds, register

ROOT = Path(__file__).resolve().parents[2]
RECIPE = """\
name: r
policy: {preset: tiny, observations: state, strategy: STRATEGY, loss_weight: 0.3}
train: {steps: 10}
datasets:
  target: {demos: 4, shard_size: 4}
  sim: {env: sim, demos: 4, shard_size: 4}
sweep: {alpha: [0.5]}
"""


def plan_of(text: str):  # type: ignore[no-untyped-def]
    loaded = load_recipe_text(text, "r.yaml")
    return build_plan(loaded.recipe, expand(loaded.recipe, loaded.source))


@pytest.fixture
def registered():  # type: ignore[no-untyped-def]
    """Register entries for one test and remove them after it."""
    added: list[tuple[object, str]] = []

    def add(registry, name, entry):  # type: ignore[no-untyped-def]
        registry.register(name, entry)
        added.append((registry, name))

    yield add
    for registry, name in added:
        registry.unregister(name)  # type: ignore[attr-defined]


# -- strategies ---------------------------------------------------------------------------------
def test_a_registered_strategy_is_a_recipe_choice_and_sets_its_lambda(registered) -> None:  # type: ignore[no-untyped-def]
    registered(STRATEGIES, "mmd_twin", StrategyInfo("cotrainctl.train.strategies:MmdStrategy",
                                                    loss_weight="mmd_lambda"))
    plan = plan_of(RECIPE.replace("STRATEGY", "mmd_twin"))
    (train,) = [t for t in plan.tasks.values() if t.kind == "train"]
    assert train.params["strategy"] == "mmd_twin"
    assert train.params["mmd_lambda"] == 0.3 and train.params["adversarial_lambda"] == 0.01
    assert StrategyConfig("mmd_twin").validate().uses_domain_code is False


def test_loss_weight_is_required_where_the_registry_says(registered) -> None:  # type: ignore[no-untyped-def]
    registered(STRATEGIES, "weighted", StrategyInfo("cotrainctl.train.strategies:Strategy",
                                                    loss_weight="adversarial_lambda"))
    with pytest.raises(RecipeError) as info:
        load_recipe_text(RECIPE.replace("STRATEGY", "weighted").replace(", loss_weight: 0.3",
                                                                        ""), "r.yaml")
    assert "r.yaml:2: policy: strategy 'weighted' needs 'loss_weight'" in info.value.problems[0]


def test_an_unknown_strategy_names_the_line_and_every_choice() -> None:
    with pytest.raises(RecipeError) as info:
        load_recipe_text(RECIPE.replace("STRATEGY", "dann"), "r.yaml")
    (problem,) = info.value.problems
    assert problem.startswith("r.yaml:2: policy.strategy: must be one of 'adversarial', 'cfg', ")
    assert problem.endswith("got 'dann'")


def test_strategy_info_refuses_a_lambda_field_the_trainer_lacks() -> None:
    with pytest.raises(ValueError, match="loss_weight must be one of mmd_lambda"):
        StrategyInfo("x:Y", loss_weight="coral_lambda")


def test_cfg_weight_reaches_eval_only_for_guided_strategies() -> None:
    guided = plan_of(RECIPE.replace("STRATEGY", "cfg").replace(
        "train:", "eval: {cfg_weight: 1.5, trials: 2}\ntrain:"))
    plain = plan_of(RECIPE.replace("STRATEGY", "mmd").replace(
        "train:", "eval: {cfg_weight: 1.5, trials: 2}\ntrain:"))
    assert [t.params["cfg_weight"] for t in guided.tasks.values() if t.kind == "eval"] == [1.5]
    assert [t.params["cfg_weight"] for t in plain.tasks.values() if t.kind == "eval"] == [None]


# -- presets, α -----------------------------------------------------------------------------------
def test_preset_image_sizes_are_the_presets_own() -> None:
    assert PRESETS == ("tiny", "small", "paper")
    for preset in PRESETS:
        assert PolicyConfig.from_preset(preset).image_size == PRESET_IMAGE_SIZE[preset]


@pytest.mark.parametrize("value, open_interval, ok", [
    (0.0, False, True), (1.0, False, True), (1.01, False, False), (-0.1, False, False),
    (0.0, True, False), (0.5, True, True), (1.0, True, False)])
def test_check_alpha(value: float, open_interval: bool, ok: bool) -> None:
    if ok:
        assert check_alpha(value, open_interval=open_interval) == value
    else:
        with pytest.raises(ValueError, match=r"alpha must be in [\[(]0, 1[\])]"):
            check_alpha(value, open_interval=open_interval)


def test_the_train_kind_refuses_alpha_with_the_same_check() -> None:
    from pydantic import ValidationError

    from cotrainctl.tasks.train import TrainParams

    with pytest.raises(ValidationError, match=r"alpha must be in \[0, 1\], got 1.5"):
        TrainParams(alpha=1.5, steps=1, batch_size=1, lr=1e-3)


# -- experts ------------------------------------------------------------------------------------
def test_a_registered_expert_is_accepted_by_recipes_and_datagen(registered) -> None:  # type: ignore[no-untyped-def]
    registered(EXPERTS, "planner_twin", "cotrainctl.experts.planner:PlannerExpert")
    plan = plan_of(RECIPE.replace("STRATEGY", "mmd").replace(
        "target: {demos: 4", "target: {expert: planner_twin, demos: 4"))
    experts = {t.params["expert"] for t in plan.tasks.values() if t.kind == "datagen"}
    assert experts == {"planner_twin", "planner"}
    from cotrainctl.experts import new_expert
    from cotrainctl.experts.planner import PlannerExpert

    assert isinstance(new_expert("planner_twin"), PlannerExpert)
    # the same message as a recipe's: both validate through GeneratorSettings
    with pytest.raises(ValueError, match=r"must be one of 'operator', 'planner', 'planner_twin', "
                                         r"'teleop' \(registered expert names\), got 'nobody'"):
        get_kind("datagen").Params.model_validate(
            {"env": "sim", "expert": "nobody", "seed": 0, "shard": 0, "shard_size": 1})


# -- environments -------------------------------------------------------------------------------
def test_a_registered_environment_loads_shifts_and_plans(registered, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    scenario_file = tmp_path / "lab.yaml"
    scenario_file.write_text("extends: target\nname: lab\nshifts: {goal_y_offset: -0.05}\n")
    registered(ENVIRONMENTS, "lab", scenario_file)
    registered(ENVIRONMENTS, "lab_object", load_scenario("sim", {"object": "L"}))
    assert {"lab", "lab_object"} <= set(preset_names())
    lab = load_scenario("lab", {"color_mean": 0.05})
    assert lab.task.goal_y_offset_m == pytest.approx(-0.05)
    assert lab.visual.color_mean_shift == pytest.approx(0.05)
    assert load_scenario("lab_object").task.object == "L"
    plan = plan_of(RECIPE.replace("STRATEGY", "mmd").replace(
        "target: {demos: 4", "target: {env: lab, demos: 4, shifts: {color_mean: 0.0}"))
    envs = {t.params["env"] for t in plan.tasks.values() if t.kind == "datagen"}
    assert envs == {"lab", "sim"}


def test_the_shipped_presets_are_the_registered_environments() -> None:
    assert set(ENVIRONMENTS.names()) >= {p.stem for p in SCENARIO_DIR.glob("*.yaml")}
    with pytest.raises(UsageError, match="unknown scenario 'moon'; presets: sim"):
        load_scenario("moon")


# -- task kinds ---------------------------------------------------------------------------------
def test_kind_registry_keeps_its_api() -> None:
    assert {"train", "eval", "noop"} <= set(known_kinds())  # noop: the test suite's plugin
    NoopTask = type(get_kind("noop"))
    assert kind_version("train") == type(get_kind("train")).version
    register(NoopTask)  # registering again replaces (tests re-import their kinds)
    assert isinstance(get_kind("noop"), NoopTask)
    with pytest.raises(UsageError, match="unknown task kind 'nope'; known: alpha"):
        get_kind("nope")


def test_params_of_is_the_one_downcast() -> None:
    from cotrainctl.tasks.analysis import ProbeParams
    from cotrainctl.tasks.train import FinetuneParams, TrainTask

    params = FinetuneParams(steps=1, lr=1.0, batch_size=1)
    assert get_kind("finetune").params_of(params) is params
    with pytest.raises(TypeError, match="task kind 'train' expects TrainParams, got ProbeParams"):
        TrainTask.params_of(ProbeParams())


def test_plan_params_keeps_only_the_named_fields() -> None:
    from cotrainctl.tasks.train import FinetuneTask

    assert FinetuneTask.plan_params({"steps": 3, "lr": 1, "batch_size": 2}) == {
        "steps": 3, "lr": 1.0, "batch_size": 2}  # validated: lr is a float


# -- finetune resources -------------------------------------------------------------------------
@pytest.mark.parametrize("preset, memory_gb, named", [("tiny", 4.0, True), ("paper", 16.0, False)])
def test_finetune_asks_for_its_parents_model(preset: str, memory_gb: float, named: bool) -> None:
    text = (RECIPE.replace("STRATEGY", "mmd").replace("preset: tiny, observations: state, ",
                                                       f"preset: {preset}, ")
            + "finetune: {steps: 5, variants: [cotrain]}\n")
    plan = plan_of(text)
    (finetune,) = [t for t in plan.tasks.values() if t.kind == "finetune"]
    assert ("preset" in finetune.params) is named  # the default (paper) keeps old task ids
    kind = get_kind("finetune")
    resources = kind.resources(kind.Params.model_validate(finetune.params))
    assert resources.memory_gb == memory_gb


# -- the JSON schema lists the registries' names -----------------------------------------------
def test_the_schema_lists_the_registered_names() -> None:
    from cotrainctl.recipe.schema import recipe_json_schema

    schema = recipe_json_schema()
    text = json.dumps(schema)
    defs = schema["$defs"]
    assert defs["PolicySection"]["properties"]["strategy"]["enum"] == STRATEGIES.names()
    expert = defs["DataSettings"]["properties"]["expert"]
    assert EXPERTS.names() == expert["enum"]
    assert set(preset_names()) <= set(defs["DataSettings"]["properties"]["env"]["examples"])
    assert "train" in defs["ExtraTask"]["properties"]["kind"]["examples"]
    committed = json.loads((ROOT / "docs" / "recipe.schema.json").read_text())
    assert committed["$defs"]["PolicySection"]["properties"]["strategy"]["enum"] == \
        STRATEGIES.names()  # docs/recipe.schema.json is regenerated (make schema)
    assert json.loads(text) == schema
