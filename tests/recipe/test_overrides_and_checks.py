"""Override forms (set, +add, ~remove), YAML values with scientific notation, and the
cross-field checks that refuse a recipe at load instead of inside a task."""

from __future__ import annotations

from pathlib import Path

import pytest

from cotrainctl.errors import RecipeError
from cotrainctl.recipe.grid import expand
from cotrainctl.recipe.loader import is_override, load_recipe, load_recipe_text, parse_override

BASE = """\
name: t
policy: {preset: tiny, observations: state}
datasets:
  target: {env: target, demos: [5, 10]}
  sim: {env: sim, demos: 50}
train: {steps: 100, checkpoints: 2}
eval: {trials: 4}
sweep:
  alpha: [natural, 0.5, 1]
"""


def write(tmp_path: Path, text: str = BASE) -> Path:
    path = tmp_path / "r.yaml"
    path.write_text(text)
    return path


def problems(tmp_path: Path, overrides: list[str] | None = None, text: str = BASE) -> list[str]:
    """What ``cotrainctl validate`` reports: loading, then expanding the grid."""
    with pytest.raises(RecipeError) as info:
        loaded = load_recipe(write(tmp_path, text), overrides)
        expand(loaded.recipe, loaded.source)
    return info.value.problems


# -- overrides ------------------------------------------------------------------------------
def test_plus_adds_a_key_the_recipe_lacks(tmp_path: Path) -> None:
    loaded = load_recipe(write(tmp_path), ["+train.lr=0.5", "+finetune.steps=20"])
    assert loaded.recipe.train.lr == 0.5
    assert loaded.recipe.finetune is not None and loaded.recipe.finetune.steps == 20


def test_plus_refuses_a_key_the_recipe_has_and_unknown_fields(tmp_path: Path) -> None:
    [found] = problems(tmp_path, ["+train.steps=5"])
    assert found.startswith("<command line>: override '+train.steps=5': the recipe already "
                            f"has 'train.steps' (at {tmp_path / 'r.yaml'}:6)")
    [found] = problems(tmp_path, ["+train.stepz=5"])
    assert found.startswith("<command line>: train.stepz: unknown field; allowed: alpha, ")
    assert "steps" in found
    [found] = problems(tmp_path, ["+nonsense=1"])
    assert found.startswith("<command line>: nonsense: unknown field; allowed: analysis, ")


def test_tilde_removes_a_key_back_to_its_default(tmp_path: Path) -> None:
    loaded = load_recipe(write(tmp_path), ["~train.checkpoints"])
    assert loaded.recipe.train.checkpoints == 4  # the model's default
    loaded = load_recipe(write(tmp_path), ["~eval"])
    assert loaded.recipe.eval is not None and loaded.recipe.eval.trials == 200
    [found] = problems(tmp_path, ["~train.lr"])
    assert found == ("<command line>: override '~train.lr': the recipe has no 'train.lr' "
                     "(nothing to remove)")


def test_removing_a_required_section_is_blamed_on_the_command_line(tmp_path: Path) -> None:
    assert problems(tmp_path, ["~datasets"]) == [
        "<command line>: datasets: required field is missing"]


@pytest.mark.parametrize(("item", "says"), [
    ("a.b", "'a.b' has no value"),
    ("=v", "'=v' names no field"),
    ("a..b=1", "'a..b' has an empty key"),
    (".a=1", "'.a' has an empty key"),
    ("~train.steps=5", "'~train.steps' removes a key and takes no value"),
    ("train.st eps=5", "'train.st eps': key 'st eps' is not a field name"),
    ("sweep.alpha=[1, 2", "not a valid YAML list or mapping"),
])
def test_malformed_overrides_are_clear(tmp_path: Path, item: str, says: str) -> None:
    [found] = problems(tmp_path, [item])
    assert found.startswith(f"<command line>: override {item!r}: {says}")
    assert "forms: dotted.field=value" in found or "YAML" in found


def test_values_parse_as_yaml_with_scientific_notation(tmp_path: Path) -> None:
    loaded = load_recipe(write(tmp_path), ["sweep.alpha=[1e-3, 0.5, 1]", "train.lr=1e-3",
                                           "train.weight_decay=2E-6", "description=1e3 steps"])
    assert loaded.recipe.sweep.axes()["alpha"] == [0.001, 0.5, 1]
    assert all(not isinstance(v, str) for v in loaded.recipe.sweep.axes()["alpha"])
    assert loaded.recipe.train.lr == 0.001 and loaded.recipe.train.weight_decay == 2e-6
    assert loaded.recipe.description == "1e3 steps"
    cells = expand(loaded.recipe, loaded.source)
    assert sorted({c.alpha_label for c in cells}) == ["0.001", "0.5", "1"]
    assert parse_override("x.y=[1e-3, .5e1, 1.0e3, 1e5]").value == [0.001, 5.0, 1000.0, 1e5]


def test_recipe_files_read_scientific_notation_as_the_command_line_does() -> None:
    text = BASE.replace("alpha: [natural, 0.5, 1]", "alpha: [1e-3, 0.5]").replace(
        "steps: 100,", "steps: 100, lr: 1e-3,")
    loaded = load_recipe_text(text, "r.yaml")
    assert loaded.recipe.sweep.axes()["alpha"] == [0.001, 0.5]
    assert loaded.recipe.train.lr == 0.001


def test_a_dotted_sweep_axis_is_one_key(tmp_path: Path) -> None:
    loaded = load_recipe(write(tmp_path), ["sweep.train.seed=[0, 1]"])
    assert loaded.recipe.sweep.axes()["train.seed"] == [0, 1]


def test_is_override() -> None:
    assert all(map(is_override, ["a=1", "+a=1", "~a", "~a.b"]))
    assert not any(map(is_override, ["r.yaml", "recipes/b.yaml", "./~odd.yaml"]))


# -- cross-field checks ---------------------------------------------------------------------
def test_video_trials_with_state_observations_refused_at_load(tmp_path: Path) -> None:
    text = BASE.replace("eval: {trials: 4}", "eval: {trials: 4, video_trials: 1}")
    with pytest.raises(RecipeError) as info:
        load_recipe(write(tmp_path, text))  # before any planning
    [found] = info.value.problems
    assert found.startswith(f"{tmp_path / 'r.yaml'}:7: eval.video_trials: video trials record "
                            "camera images, and policy.observations 'state' renders none")
    assert f"policy.observations at {tmp_path / 'r.yaml'}:2" in found
    assert found.endswith("got 1")
    [found] = problems(tmp_path, ["eval.video_trials=2"])
    assert found.startswith("<command line>: eval.video_trials: video trials record camera")


def test_swept_observations_blame_the_axis(tmp_path: Path) -> None:
    text = BASE.replace("eval: {trials: 4}", "eval: {trials: 4, video_trials: 1}").replace(
        "policy: {preset: tiny, observations: state}", "policy: {preset: tiny}") + \
        "  policy.observations: [pixels, state]\n"
    [found] = problems(tmp_path, text=text)
    assert found.startswith(f"{tmp_path / 'r.yaml'}:10: sweep.policy.observations: "
                            "policy.observations='state': eval.video_trials: video trials")


def test_checkpoints_beyond_steps_refused(tmp_path: Path) -> None:
    [found] = problems(tmp_path, ["train.checkpoints=101"])
    assert found == ("<command line>: train.checkpoints: must be <= train.steps (100): "
                     f"checkpoints are saved at distinct steps (train.steps at "
                     f"{tmp_path / 'r.yaml'}:6), got 101")
    [found] = problems(tmp_path, ["finetune={steps: 3, checkpoints: 4}"])
    assert found.startswith("<command line>: finetune.checkpoints: must be <= finetune.steps")


def test_policy_config_refusals_move_to_load(tmp_path: Path) -> None:
    pixels = BASE.replace("policy: {preset: tiny, observations: state}",
                          "policy: {preset: tiny, image_size: 24}")
    [found] = problems(tmp_path, text=pixels)
    assert found.startswith(f"{tmp_path / 'r.yaml'}:2: policy.image_size: the policy class "
                            "'diffusion' refuses this configuration: policy.crop_size 21")
    assert found.endswith("got 24")
    # the CPU-sized trunk downsamples less: the same image size is fine with it
    load_recipe(write(tmp_path, pixels), ["policy.encoder=convnet"])


def test_dataset_image_size_must_match_the_pixel_policy(tmp_path: Path) -> None:
    pixels = BASE.replace("policy: {preset: tiny, observations: state}", "policy: {preset: tiny}")
    [found] = problems(tmp_path, ["datasets.sim.image_size=64"], text=pixels)
    assert found.startswith("<command line>: datasets.sim.image_size: must equal the policy's "
                            "image size, ")
    load_recipe(write(tmp_path, BASE), ["datasets.sim.image_size=64"])  # state: no images
