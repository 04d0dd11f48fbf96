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
from cotrainctl.plan.builder import build_plan
from cotrainctl.recipe.grid import expand
from cotrainctl.recipe.loader import load_recipe
from cotrainctl.recipe.models import DatasetSpec, EvalSection, PolicySection, TrainSection
from cotrainctl.settings import (
    CellCoords,
    DataSettings,
    EvalSettings,
    GeneratorSettings,
    PolicySettings,
    PolicyShape,
    TrainSettings,
)
from cotrainctl.tasks.datagen import DatagenParams, GeneratorParams
from cotrainctl.tasks.eval import EvalParams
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


@pytest.mark.parametrize("concern", list(CONSUMERS), ids=lambda c: c.__name__)
def test_every_model_that_carries_a_concern_is_that_concern(concern) -> None:
    """The recipe section, the task params and the trainer's config get a concern's fields by
    being the concern's model, and re-declare none of them."""
    for consumer in CONSUMERS[concern]:
        assert issubclass(consumer, concern), consumer
        assert not _declared(consumer) & set(concern.model_fields), consumer
        for name, field in concern.model_fields.items():
            assert consumer.model_fields[name].default == field.default, (consumer, name)


def test_the_recipe_sections_are_the_settings() -> None:
    assert DatasetSpec is DataSettings and EvalSection is EvalSettings
    assert set(TrainSection.model_fields) - set(TrainSettings.model_fields) == \
        {"alpha", "normalizer"}
    assert set(PolicySection.model_fields) - set(PolicySettings.model_fields) == {"loss_weight"}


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
