"""A shift that changes nothing plans exactly the tasks of no shift (canonical shifts)."""

from __future__ import annotations

import pytest

from cotrainctl.errors import UsageError
from cotrainctl.plan.builder import build_plan
from cotrainctl.recipe.grid import expand
from cotrainctl.recipe.loader import load_recipe_text
from cotrainctl.sim.scenario import canonical_shifts, load_scenario

RECIPE = """
name: zero-shift
policy: {{preset: tiny}}
train: {{steps: 10, batch_size: 4}}
datasets:
  target: {{env: target, demos: 4, shard_size: 2}}
  sim: {{env: sim, demos: 6, shard_size: 3{shifts}}}
  test: {{demos: 2}}
sweep: {{alpha: [0.5]}}
eval: {{env: target, trials: 2{eval_shifts}}}
analysis: {{knn: true}}
"""


def plan_of(shifts: str = "", eval_shifts: str = ""):
    loaded = load_recipe_text(RECIPE.format(shifts=shifts, eval_shifts=eval_shifts))
    return build_plan(loaded.recipe, expand(loaded.recipe, loaded.source))


@pytest.mark.parametrize(("zero", "eval_zero"), [
    ("{color_mean: 0.0}", "{color_mean: 0.0}"), ("{color_mean: 0}", "{camera_yaw: 0}"),
    ("{camera_yaw: 0.0, com_y_offset: 0}", "{com_y_offset: 0.0}"),
    ("{goal_y_offset: 0.0, object: T}", "{object: T}"),
    ("{visual: sim, physics: sim}", "{visual: target, physics: target}"),
])
def test_zero_shift_has_the_ids_of_no_shift(zero: str, eval_zero: str) -> None:
    plain, zeroed = plan_of(), plan_of(f", shifts: {zero}", f", shifts: {eval_zero}")
    assert set(zeroed.tasks) == set(plain.tasks)
    for a, b in zip(plain.cells, zeroed.cells, strict=True):
        assert a.tasks == b.tasks
        assert b.coords.sim_shifts == {} and b.coords.eval_shifts == {}


def test_a_real_shift_still_changes_the_ids_and_ints_equal_floats() -> None:
    plain = plan_of()
    shifted = plan_of(", shifts: {com_y_offset: 0.03, color_mean: 0}")
    as_int = plan_of(", shifts: {camera_yaw: 1}")
    as_float = plan_of(", shifts: {camera_yaw: 1.0}")
    assert set(shifted.tasks) != set(plain.tasks)
    assert set(as_int.tasks) == set(as_float.tasks)
    gens = [t for t in shifted.tasks.values() if t.kind == "datagen" and t.params["env"] == "sim"]
    assert gens and all(t.params["shifts"] == {"com_y_offset": 0.03} for t in gens)
    assert shifted.cells[0].coords.sim_shifts == {"com_y_offset": 0.03}


def test_canonical_shifts_keeps_what_changes_the_scenario() -> None:
    assert canonical_shifts("sim", {"color_mean": 0.0}) == {}
    assert canonical_shifts("sim", {"object": "T", "color_randomization": 0.025}) == {
        "color_randomization": 0.025}
    # the target preset is the "no visual gap" sim's visual section already
    assert canonical_shifts("sim_no_visual_gap", {"visual": "target"}) == {}
    # order-free: a section swap never hides a field shift listed before it
    both = {"color_mean": 0.2, "visual": "target"}
    assert canonical_shifts("sim", both) == both
    assert (load_scenario("sim", shifts={"color_mean": 0.2, "visual": "target"})
            == load_scenario("sim", shifts={"visual": "target", "color_mean": 0.2}))
    # the canonical form loads the same scenario (up to the provenance record)
    for shifts in ({"color_mean": 0.0}, {"com_y_offset": 0, "goal_y_offset": -0.05}):
        a = load_scenario("sim", shifts=shifts).model_copy(update={"shifts": {}})
        b = load_scenario("sim", shifts=canonical_shifts("sim", shifts))
        assert a == b.model_copy(update={"shifts": {}})
    with pytest.raises(UsageError, match="unknown shift"):
        canonical_shifts("sim", {"colour": 0.1})
