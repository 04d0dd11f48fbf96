"""``train.normalizer: workspace`` and ``sweep``: α = 1 and α = 0 trainings get only the dataset
they sample and a normalizer that is not the cell's (fixed bounds, or a fit on the sweep's
largest datasets), so one serves every cell of its |D_T| (|D_S|)."""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path

import pytest

from cotrainctl.errors import UsageError
from cotrainctl.plan.builder import Plan, build_plan
from cotrainctl.recipe.grid import expand
from cotrainctl.recipe.loader import load_recipe, load_recipe_text
from cotrainctl.sim.scenario import load_scenario
from cotrainctl.sim.workspace import workspace_bounds

RECIPES = Path(__file__).resolve().parents[2] / "recipes"
WORKSPACE = ["train.normalizer=workspace"]
SWEEP = ["train.normalizer=sweep"]
GRID = """\
name: ws
policy: {preset: tiny, observations: state}
train: {steps: 10, batch_size: 4}
finetune: {steps: 5}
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
              else load_recipe_text(recipe, "ws.yaml", overrides))
    return build_plan(loaded.recipe, expand(loaded.recipe, loaded.source))


def _trainings(plan: Plan) -> int:
    return sum(1 for spec in plan.tasks.values() if spec.kind == "train")


def _baseline_ids(plan: Plan, alpha: float, size: str) -> dict[tuple[int, int], set[str]]:
    """Per (``size``, seed): the train task ids of the cells at ``alpha``."""
    found: dict[tuple[int, int], set[str]] = defaultdict(set)
    for cell in plan.cells:
        if cell.coords.alpha == alpha:
            found[(getattr(cell.coords, size), cell.coords.seed)].add(cell.tasks["train"])
    return found


def test_the_sim_sim_grid_plans_fewer_trainings() -> None:
    path = RECIPES / "paper" / "sim_sim_scaling.yaml"
    cell, workspace = _plan(path), _plan(path, WORKSPACE)
    print(f"sim_sim_scaling trainings: cell normalizer {_trainings(cell)}, "
          f"workspace normalizer {_trainings(workspace)}")
    assert len(cell.cells) == len(workspace.cells) == 105
    # 15 + 2 target-only and 15 sim-only trainings become 5 (one per |D_T|) and 5 (per |D_S|)
    assert (_trainings(cell), _trainings(workspace)) == (105, 83)
    assert _trainings(_plan(path, SWEEP)) == 83  # the sweep normalizer shares them alike
    evals = [sum(1 for s in p.tasks.values() if s.kind == "eval") for p in (cell, workspace)]
    assert evals == [105, 83]


def test_alpha_1_is_shared_across_sim_sizes_and_alpha_0_across_target_sizes() -> None:
    plan = _plan(GRID, WORKSPACE)
    target_only = _baseline_ids(plan, 1.0, "sim_demos")
    sim_only = _baseline_ids(plan, 0.0, "target_demos")
    by_target = _baseline_ids(plan, 1.0, "target_demos")
    by_sim = _baseline_ids(plan, 0.0, "sim_demos")
    # one task per |D_T| (α = 1) and one per |D_S| (α = 0), each serving both cells of its row
    assert all(len(ids) == 1 for ids in (*by_target.values(), *by_sim.values()))
    assert len({i for ids in by_target.values() for i in ids}) == 2
    assert all(len(ids) == 2 for ids in (*target_only.values(), *sim_only.values()))
    for ids, kept, dropped in ((by_target, "target", "sim"), (by_sim, "sim", "target")):
        for task in {i for group in ids.values() for i in group}:
            spec = plan.tasks[task]
            assert set(spec.inputs) == {kept, "test"} and dropped not in spec.inputs
            assert f"|D_{'S' if dropped == 'sim' else 'T'}|=-" in spec.label
    # cotrained tasks still get both datasets, with the same bounds
    bounds = {key: {"min": list(low), "max": list(high)}
              for key, (low, high) in workspace_bounds(load_scenario("target")).items()}
    for spec in plan.tasks.values():
        if spec.kind == "train":
            assert spec.params["normalizer_bounds"] == bounds
            if 0 < spec.params["alpha"] < 1:
                assert set(spec.inputs) == {"target", "sim", "test"}
    assert _trainings(plan) == 2 + 2 + 4  # α = 1 per |D_T|, α = 0 per |D_S|, natural per cell


def test_the_cell_normalizer_keeps_both_datasets_and_names_no_bounds() -> None:
    plan = _plan(GRID)
    specs = [s for s in plan.tasks.values() if s.kind == "train"]
    assert len(specs) == 12
    assert all(set(s.inputs) == {"target", "sim", "test"} and "normalizer_bounds" not in s.params
               for s in specs)


def test_sim_only_finetunes_stay_per_cell() -> None:
    """The shared α = 0 policy is finetuned on each cell's own target data."""
    plan = _plan(GRID, WORKSPACE)
    finetunes = [plan.tasks[c.tasks["finetune"]] for c in plan.cells
                 if c.coords.alpha == 0.0]
    assert len(finetunes) == 4 and len({f.id for f in finetunes}) == 4
    assert len({f.inputs["parent"] for f in finetunes}) == 2


def test_adaptive_baselines_are_shared_and_are_the_full_grids() -> None:
    adaptive = _plan(RECIPES / "quickstart_adaptive.yaml", WORKSPACE)
    full = _plan(RECIPES / "quickstart_adaptive_full.yaml", WORKSPACE)
    for plan in (adaptive, full):
        by_target = _baseline_ids(plan, 1.0, "target_demos")
        cells = sum(1 for c in plan.cells if c.coords.alpha == 1.0)
        assert cells > 1 and by_target and all(len(ids) == 1 for ids in by_target.values())
    shared = {i for ids in _baseline_ids(adaptive, 1.0, "target_demos").values() for i in ids}
    assert shared <= set(full.tasks)
    for task in shared:
        assert set(adaptive.tasks[task].inputs) == {"target", "test"}


def test_alpha_search_baselines_get_only_their_dataset() -> None:
    text = GRID.replace("alpha: [0, natural, 1]", "alpha: {search: optuna, trials: 2}")
    plan = _plan(text, WORKSPACE)
    roles = [c.tasks for c in plan.cells]
    assert {set(plan.tasks[r["alpha1_train"]].inputs) == {"target", "test"} for r in roles} \
        == {True}
    assert {set(plan.tasks[r["alpha0_train"]].inputs) == {"sim", "test"} for r in roles} \
        == {True}
    assert len({r["alpha1_train"] for r in roles}) == 2  # one per |D_T| of the 4 cells


def test_an_unknown_scenario_is_a_usage_error_naming_the_normalizer() -> None:
    text = GRID.replace("target: {env: target,", "target: {env: nowhere,")
    with pytest.raises(UsageError, match="train.normalizer: workspace: unknown scenario 'nowhere'"):
        _plan(text, WORKSPACE)


@pytest.mark.parametrize(("twin", "original"), [
    ("quickstart_workspace.yaml", "quickstart.yaml"),
    ("checks/state_learning_workspace.yaml", "checks/state_learning.yaml")])
def test_the_workspace_twins_reuse_their_originals_datasets(twin: str, original: str) -> None:
    """Run beside the original in one store, a twin trains and evaluates only."""
    new, old = _plan(RECIPES / twin), _plan(RECIPES / original)
    data = {"datagen", "render", "dataset"}
    assert ({i for i, s in new.tasks.items() if s.kind in data}
            == {i for i, s in old.tasks.items() if s.kind in data})
    assert not {i for i, s in new.tasks.items() if s.kind == "train"} & set(old.tasks)


def _view_size(plan: Plan, task: str) -> int:
    return int(plan.tasks[task].params["n_episodes"])


def test_every_training_fits_on_the_largest_datasets_and_baselines_are_shared() -> None:
    plan = _plan(GRID, SWEEP)
    trainings = {cell.tasks["train"] for cell in plan.cells}
    # 4 cells × natural α, one α = 1 per |D_T| and one α = 0 per |D_S|
    assert len(trainings) == 4 + 2 + 2
    by_alpha: dict[float, set[str]] = defaultdict(set)
    for cell in plan.cells:
        by_alpha[cell.coords.alpha].add(cell.tasks["train"])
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
    # 6 cotrained policies and one α = 1 policy (it serves all three |D_S|) per seed
    assert len(trainings) == 14


@pytest.mark.parametrize("recipe", ["quickstart_alpha_search.yaml", "quickstart_adaptive.yaml"])
def test_every_training_of_a_search_or_an_adaptive_sweep_gets_the_sweep_datasets(
        recipe: str) -> None:
    """α-search trials and adaptive rungs fit on the sweep's datasets too, so every policy the
    search or a rung gate compares is on one scale."""
    plan = _plan(RECIPES / recipe, SWEEP)
    trainings = [spec for spec in plan.tasks.values() if spec.kind == "train"]
    assert trainings
    pairs = {(spec.inputs["normalizer_target"], spec.inputs["normalizer_sim"])
             for spec in trainings}
    assert len(pairs) == 1
