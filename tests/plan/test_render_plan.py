"""The planner renders appearance-only shifted datasets from the unshifted generator's states."""

from __future__ import annotations

from pathlib import Path

import pytest

from cotrainctl.plan.builder import PLANNER_SECONDS_PER_DEMO, build_plan
from cotrainctl.recipe.grid import expand
from cotrainctl.recipe.loader import load_recipe, load_recipe_text

RECIPE = """
name: render
policy: {{preset: tiny, observations: {obs}}}
train: {{steps: 10, batch_size: 4}}
datasets:
  target: {{env: target, demos: 4, shard_size: 2}}
  sim: {{env: sim, demos: 6, shard_size: 3{shifts}}}
  test: {{demos: 2}}
sweep: {{alpha: [0.5]}}
eval: {{env: target, trials: 2}}
"""
PAPER = Path(__file__).resolve().parents[2] / "recipes" / "paper"


def plan_of(shifts: str = "", obs: str = "pixels"):
    loaded = load_recipe_text(RECIPE.format(shifts=shifts, obs=obs))
    return build_plan(loaded.recipe, expand(loaded.recipe, loaded.source))


def sim_shards(plan) -> list:
    view = next(t for t in plan.tasks.values()
                if t.kind == "dataset" and t.label.startswith("sim "))
    return [plan.tasks[i] for _, i in sorted(view.inputs.items())]


def test_a_visual_shift_renders_the_unshifted_shards() -> None:
    plain = plan_of()
    shifted = plan_of(", shifts: {color_mean: 0.2, camera_yaw: -0.2}")
    plain_shards = sim_shards(plain)
    shards = sim_shards(shifted)
    assert [s.kind for s in shards] == ["render", "render"]
    # each render reads the very datagen shard the unshifted study plans
    assert [s.inputs["source"] for s in shards] == [s.id for s in plain_shards]
    assert all(s.params["shifts"] == {"camera_yaw": -0.2, "color_mean": 0.2} for s in shards)
    assert shifted.planner_seconds_saved() == pytest.approx(6 * PLANNER_SECONDS_PER_DEMO)
    assert list(shifted.rendered().values()) == [6]


def test_physical_shifts_are_planned_and_mixed_shifts_render_from_the_physical_part() -> None:
    com = sim_shards(plan_of(", shifts: {com_y_offset: 0.03}"))
    assert [s.kind for s in com] == ["datagen", "datagen"]
    both = plan_of(", shifts: {com_y_offset: 0.03, color_randomization: 0.1}")
    shards = sim_shards(both)
    assert [s.kind for s in shards] == ["render", "render"]
    assert [s.inputs["source"] for s in shards] == [s.id for s in com]


def test_state_only_datasets_are_generated_not_rendered() -> None:
    shards = sim_shards(plan_of(", shifts: {color_mean: 0.2}", obs="state"))
    assert [s.kind for s in shards] == ["datagen", "datagen"]
    assert plan_of(", shifts: {color_mean: 0.2}", obs="state").planner_seconds_saved() == 0


def test_the_shift_study_shares_its_planner_work() -> None:
    def plan(name: str):
        loaded = load_recipe(PAPER / name)
        return build_plan(loaded.recipe, expand(loaded.recipe, loaded.source))

    shifts, scaling = plan("distribution_shifts.yaml"), plan("sim_sim_scaling.yaml")
    sources = {spec.inputs["source"] for spec in shifts.tasks.values() if spec.kind == "render"}
    # 11 appearance-only datasets (baseline, 3 γ, 3 r, 3 β, no visual gap) come from the plain
    # sim shards sim-sim plans; the 8 physical ones from their own unrendered shards
    assert len(sources) == 9 * 40
    plain = {i for i, spec in scaling.tasks.items()
             if spec.kind == "datagen" and spec.params["env"] == "sim"
             and spec.params["shard"] < 40}
    assert plain <= sources
    assert shifts.planner_seconds_saved() == pytest.approx(19 * 2000 * PLANNER_SECONDS_PER_DEMO)


def test_planned_kind_versions_are_the_kinds_own() -> None:
    from cotrainctl.tasks.registry import SHIPPED_KINDS, get_kind, kind_version

    for kind in SHIPPED_KINDS:
        assert kind_version(kind) == get_kind(kind).version
