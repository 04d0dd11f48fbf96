"""Recipe errors name file:line, the field, the value and what is allowed."""

from __future__ import annotations

from pathlib import Path

import pytest

from cotrainctl.errors import RecipeError
from cotrainctl.recipe.grid import expand
from cotrainctl.recipe.loader import load_recipe
from cotrainctl.recipe.models import TrainSection

BASE = """\
name: t
datasets:
  target: {env: target, demos: [5, 10]}
  sim: {env: sim, demos: 50}
train: {steps: 100}
sweep:
  alpha: [natural, 0.5, 1]
"""


def write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "r.yaml"
    path.write_text(text)
    return path


def problems(tmp_path: Path, text: str, overrides: list[str] | None = None) -> list[str]:
    """The problems ``cotrainctl validate`` reports: loading, then expanding the grid."""
    with pytest.raises(RecipeError) as info:
        loaded = load_recipe(write(tmp_path, text), overrides)
        expand(loaded.recipe, loaded.source)
    return info.value.problems


def test_valid_recipe_loads(tmp_path: Path) -> None:
    loaded = load_recipe(write(tmp_path, BASE))
    assert loaded.recipe.name == "t"
    assert loaded.recipe.datasets.target.demos == [5, 10]
    assert loaded.source.lines["train.steps"] == 5


def test_yaml_syntax_error_names_line(tmp_path: Path) -> None:
    found = problems(tmp_path, BASE + "eval: {trials: [1,\n")
    assert len(found) == 1 and found[0].startswith(f"{tmp_path / 'r.yaml'}:")
    assert "invalid YAML" in found[0]


def test_bad_value_names_field_value_and_rule(tmp_path: Path) -> None:
    found = problems(tmp_path, BASE.replace("steps: 100", "steps: -5"))
    assert found == [f"{tmp_path / 'r.yaml'}:5: train.steps: must be greater than 0, got -5"]


def test_unknown_field_lists_allowed(tmp_path: Path) -> None:
    found = problems(tmp_path, BASE.replace("steps: 100", "stepz: 100"))
    assert found[0].startswith(f"{tmp_path / 'r.yaml'}:5: train.stepz: unknown field; allowed: ")
    assert "steps" in found[0] and "batch_size" in found[0]


def test_bad_literal_lists_choices(tmp_path: Path) -> None:
    found = problems(tmp_path, BASE + "policy: {preset: huge}\n")
    assert found == [f"{tmp_path / 'r.yaml'}:8: policy.preset: must be 'tiny', 'small' or "
                     "'paper', got 'huge'"]


def test_missing_required(tmp_path: Path) -> None:
    found = problems(tmp_path, "name: t\n")
    assert found == [f"{tmp_path / 'r.yaml'}:1: datasets: required field is missing"]


def test_bad_alpha_value(tmp_path: Path) -> None:
    found = problems(tmp_path, BASE.replace("alpha: [natural, 0.5, 1]", "alpha: [1.5]"))
    assert found == [f"{tmp_path / 'r.yaml'}:7: sweep.alpha: train.alpha=1.5: alpha must be in "
                     "[0, 1] or 'natural', got 1.5"]


def test_unknown_axis(tmp_path: Path) -> None:
    found = problems(tmp_path, BASE + "  train.stepz: [1, 2]\n")
    fields = ", ".join(sorted(TrainSection.model_fields))  # a new knob joins the list
    assert {"alpha", "steps", "normalizer", "log_every"} <= set(TrainSection.model_fields)
    assert found == [f"{tmp_path / 'r.yaml'}:8: sweep.train.stepz: 'stepz' is not a field of "
                     f"'train' (fields: {fields})"]


def test_zip_lengths_must_match(tmp_path: Path) -> None:
    text = BASE + "  zip:\n    - {policy.strategy: [mmd, adversarial], policy.loss_weight: [0.1]}\n"
    found = problems(tmp_path, text)
    assert found == [f"{tmp_path / 'r.yaml'}:9: sweep.zip.0: zipped axes need lists of equal "
                     "length, got {'policy.strategy': 2, 'policy.loss_weight': 1}"]


def test_empty_file(tmp_path: Path) -> None:
    assert problems(tmp_path, "") == [f"{tmp_path / 'r.yaml'}:1: the recipe is empty; it needs "
                                      "at least 'name' and 'datasets'"]


def test_override_applies_and_errors_name_command_line(tmp_path: Path) -> None:
    loaded = load_recipe(write(tmp_path, BASE), ["train.steps=7", "eval.trials=3"])
    assert loaded.recipe.train.steps == 7 and loaded.recipe.eval.trials == 3
    found = problems(tmp_path, BASE, ["train.steps=0"])
    assert found == ["<command line>: train.steps: must be greater than 0, got 0"]
    [malformed] = problems(tmp_path, BASE, ["nonsense"])
    assert malformed.startswith("<command line>: override 'nonsense': 'nonsense' has no value; "
                                "forms: dotted.field=value")
