"""One typed settings model per concern, each field declared once, composed from the recipe
down to the trainer (docs/architecture.md, "Settings")."""

from __future__ import annotations

import importlib
import inspect
import json
import pkgutil
import subprocess
import sys
from pathlib import Path

import pytest
from pydantic import BaseModel

import cotrainctl
from cotrainctl.errors import RecipeError
from cotrainctl.plan.builder import build_plan
from cotrainctl.recipe.grid import expand
from cotrainctl.recipe.loader import load_recipe
from cotrainctl.recipe.models import (
    AdaptiveSection,
    AdaptiveStop,
    AlphaSearch,
    DatasetSpec,
    EvalSection,
    PolicySection,
    TrainSection,
)
from cotrainctl.settings import (
    CellCoords,
    DataSettings,
    EvalSettings,
    GeneratorSettings,
    PolicySettings,
    PolicyShape,
    TrainSettings,
)
from cotrainctl.settings.sweep import PromotionSettings, SearchSettings, StoppingSettings
from cotrainctl.tasks.alpha_search import SearchParams
from cotrainctl.tasks.datagen import DatagenParams, GeneratorParams
from cotrainctl.tasks.eval import EvalParams
from cotrainctl.tasks.gates import SelectParams, StopParams
from cotrainctl.tasks.render import RenderParams
from cotrainctl.tasks.train import FinetuneParams, TrainParams
from cotrainctl.train.config import TrainerConfig

#: each concern → the models that carry it: the recipe's section, the task params, the trainer
CONSUMERS: dict[type[BaseModel], tuple[type[BaseModel], ...]] = {
    TrainSettings: (TrainSection, TrainParams, FinetuneParams, TrainerConfig),
    PolicySettings: (PolicySection, TrainParams),
    PolicyShape: (PolicySettings, FinetuneParams),
    EvalSettings: (EvalParams,),
    GeneratorSettings: (DataSettings, GeneratorParams, DatagenParams, RenderParams),
    PromotionSettings: (AdaptiveSection, SelectParams),
    StoppingSettings: (AdaptiveStop, StopParams),
    SearchSettings: (AlphaSearch, SearchParams),
}
#: field names that several models declare, each meaning something else in each (why), or,
#: where it is the same setting, why it is not one model's yet
SAME_NAME: dict[str, str] = {
    "alpha": "the recipe's α may be 'natural'; the planner resolves it per cell into the train "
             "task's number (or an α search slot), which the trainer's config takes",
    "batch_size": "the training's batch, and the probe and kNN tasks' inference batches",
    "cfg_weight": "the evaluation's guidance weight, and the one a training's offline metrics "
                  "sample with (0: unguided; the planner never sets it)",
    "checkpoints": "checkpoints a training (or a finetune, its own) saves, and which of them an "
                   "evaluation rolls out ('all' or 'latest')",
    "demos": "a training dataset's size, and the test set's",
    "device": "where a training, an evaluation, a probe and a kNN task run",
    "env": "the environment demonstrations are generated in, and the one policies are "
           "evaluated in",
    "image_size": "the rendered image side, the policy's input side, and the side an "
                  "evaluation, an import or a kNN rollout resizes to",
    "inputs": "a recipe's extra task names cell roles; a work item, the input task ids",
    "kind": "a recipe's extra task, and a work item of the scheduler",
    "params": "a recipe's extra task's params as written, and a work item's as planned",
    "path": "an imported training dataset, an imported test set, and the import task's source",
    "rollouts": "the same setting: the recipe's analysis.rollouts is the kNN task's rollouts; "
                "the recipe names its k and tau knn_k and knn_tau, so the section cannot be "
                "the kind's params without renaming one of them (and the kNN task ids)",
    "rounds": "an evaluation's pruning rounds, and an adaptive sweep's stopping rounds",
    "seed": "the seed of a generator, an evaluation's initial conditions, a training, a "
            "test set, an α search's sampler, a probe's split and a kNN task's rollouts",
    "shifts": "the shifts of generated data, and those of the evaluation",
    "steps": "a training's steps, and a finetune's own",
    "time_limit_s": "the same setting: a kNN task rolls out with its cell's evaluation time "
                    "limit, which the planner copies (the kind predates the settings and "
                    "keeps its ids)",
    "trials": "an evaluation's trials, and an α search's (policies trained)",
}
PACKAGES = ("settings", "recipe", "tasks", "train", "plan", "evaluate")


def _models() -> list[type[BaseModel]]:
    """Every pydantic model defined in the packages that carry settings."""
    found: dict[str, type[BaseModel]] = {}
    root = Path(cotrainctl.__file__).parent
    for package in PACKAGES:
        for info in pkgutil.walk_packages([str(root / package)], f"cotrainctl.{package}."):
            module = importlib.import_module(info.name)
            for _, value in inspect.getmembers(module, inspect.isclass):
                if issubclass(value, BaseModel) and value.__module__ == module.__name__:
                    found[f"{value.__module__}.{value.__qualname__}"] = value
    return list(found.values())


def _declared(model: type[BaseModel]) -> set[str]:
    """The fields ``model`` declares in its own body (not those it inherits)."""
    return set(model.__dict__.get("__annotations__", {})) & set(model.model_fields)


def test_no_model_declares_a_field_again_that_a_base_declares() -> None:
    models = _models()
    assert {TrainParams, EvalParams, TrainerConfig, TrainSection, DataSettings} <= set(models)
    clashes = []
    for model in models:
        for base in model.__mro__[1:]:
            if isinstance(base, type) and issubclass(base, BaseModel) and base is not BaseModel:
                again = _declared(model) & set(base.model_fields)
                if again:
                    clashes.append(f"{model.__qualname__} declares {sorted(again)} of "
                                   f"{base.__qualname__}")
    assert clashes == []


def test_a_field_name_two_models_declare_is_listed_with_its_reason() -> None:
    """No setting is declared in two models unless :data:`SAME_NAME` says why: a name in two
    models means two things there, or is a known, explained leftover."""
    declared: dict[str, set[str]] = {}
    for model in _models():
        for name in _declared(model):
            declared.setdefault(name, set()).add(model.__qualname__)
    twice = {name: sorted(models) for name, models in declared.items() if len(models) > 1}
    assert sorted(set(twice) - set(SAME_NAME)) == [], {n: twice[n] for n in twice
                                                        if n not in SAME_NAME}
    assert sorted(set(SAME_NAME) - set(twice)) == []  # the list keeps up with the code


@pytest.mark.parametrize("concern", list(CONSUMERS), ids=lambda c: c.__name__)
def test_every_model_that_carries_a_concern_is_that_concern(concern) -> None:
    """The recipe section, the task params and the trainer's config get a concern's fields by
    being the concern's model, and re-declare none of them."""
    for consumer in CONSUMERS[concern]:
        assert issubclass(consumer, concern), consumer
        assert not _declared(consumer) & set(concern.model_fields), consumer
        for name, field in concern.model_fields.items():
            theirs = consumer.model_fields[name]
            assert theirs.get_default(call_default_factory=True) == \
                field.get_default(call_default_factory=True), (consumer, name)
            assert theirs.metadata == field.metadata, (consumer, name)


def test_the_recipe_sections_are_the_settings() -> None:
    assert DatasetSpec is DataSettings and EvalSection is EvalSettings
    assert set(TrainSection.model_fields) - set(TrainSettings.model_fields) == \
        {"alpha", "normalizer"}
    assert set(PolicySection.model_fields) - set(PolicySettings.model_fields) == {"loss_weight"}


def test_a_finetune_lr_above_the_cap_is_refused_where_the_recipe_sets_it(tmp_path) -> None:
    path = tmp_path / "ft.yaml"
    path.write_text(RECIPE % ", lr: 2" + "finetune: {lr_scale: 10, steps: 10}\n")
    with pytest.raises(RecipeError, match=r"finetune.lr_scale: the finetuning lr, train.lr × "
                                          r"lr_scale = 2 × 10, must be <= 10"):
        load_recipe(path)


def test_models_that_are_combined_share_no_field() -> None:
    """A task's params inherit several concerns: a name in two would silently shadow one."""
    assert not set(TrainSettings.model_fields) & set(PolicySettings.model_fields)
    assert not set(TrainSettings.model_fields) & set(PolicyShape.model_fields)


def test_the_settings_import_neither_torch_nor_drake() -> None:
    code = ("import sys, cotrainctl.settings, cotrainctl.recipe.models; "
            "print(sorted(m for m in ('torch', 'pydrake', 'cotrainctl.sim.env') "
            "if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout
    assert json.loads(out.replace("'", '"')) == []


RECIPE = """\
name: knob
datasets:
  target: {env: target, expert: planner, demos: 4, shard_size: 4}
  sim: {env: sim, demos: 8, shard_size: 8}
  test: {demos: 2}
policy: {preset: tiny, observations: state}
train: {steps: 40, batch_size: 8, checkpoints: 2, alpha: 0.5%s}
eval: {trials: 4, rounds: [4]}
"""


def _train_params(tmp_path: Path, extra: str) -> tuple[dict, str]:
    path = tmp_path / "knob.yaml"
    path.write_text(RECIPE % extra)
    loaded = load_recipe(path)
    plan = build_plan(loaded.recipe, expand(loaded.recipe, loaded.source))
    [cell] = plan.cells
    train = plan.tasks[cell.tasks["train"]]
    return train.params, train.id


def test_a_training_knob_goes_from_the_recipe_to_the_trainer(tmp_path) -> None:
    """The worked example of a new knob, ``train.grad_clip_norm``: declared once in
    TrainSettings, read from the recipe, carried by the task params into the trainer's
    config; a recipe without it plans the tasks it planned before the knob existed."""
    plain, plain_id = _train_params(tmp_path, "")
    assert "grad_clip_norm" not in plain
    clipped, clipped_id = _train_params(tmp_path, ", grad_clip_norm: 10")
    assert clipped == {**plain, "grad_clip_norm": 10.0} and clipped_id != plain_id
    config = TrainerConfig.of(TrainParams.model_validate(clipped), alpha=0.5)
    assert (config.grad_clip_norm, config.steps, config.alpha) == (10.0, 40, 0.5)
    assert TrainerConfig.of(TrainParams.model_validate(plain), alpha=0.5).grad_clip_norm is None


def test_cell_coords_round_trip_and_refuse_unknown_keys() -> None:
    coords = CellCoords(alpha=0.5, alpha_label="natural", target_demos=4, sim_demos=8,
                        sim_shifts={"physics": "target"}, axes={"train.seed": 1})
    assert CellCoords.from_json(json.loads(json.dumps(coords.to_json()))) == coords
    assert coords.alpha_text == "natural" and CellCoords(alpha=0.25).alpha_text == "0.25"
    with pytest.raises(ValueError, match="unknown key.*colour"):
        CellCoords.from_json({"alpha": 0.5, "colour": "red"})
    with pytest.raises(ValueError, match="must give 'alpha'"):
        CellCoords.from_json({"target_demos": 4})
