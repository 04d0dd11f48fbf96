"""Plan size: the caps on cells (before expansion) and tasks, and a forecast schedule that is
linear in tasks (operation counts, not timings: the tests run on a loaded machine)."""

from __future__ import annotations

import heapq
import random
import sys
from pathlib import Path

import pytest

from cotrainctl.api import plan_loaded
from cotrainctl.cli import app as app_module
from cotrainctl.errors import RecipeError, UsageError
from cotrainctl.plan import builder as builder_module
from cotrainctl.plan.cost import TaskCost, schedule_wall_seconds, task_costs
from cotrainctl.recipe import grid
from cotrainctl.recipe.loader import load_recipe_text
from cotrainctl.tasks.base import Resources

ROOT = Path(__file__).resolve().parents[2]
SMALL = """\
name: scaling
policy: {preset: tiny, observations: state}
train: {steps: 10, device: cpu}
datasets:
  target: {demos: 4, shard_size: 4}
  sim: {env: sim, demos: [25, 100], shard_size: 25}
  test: {demos: 5}
sweep:
  alpha: [natural, 0.5, 1]
"""


def huge(values: int = 1000) -> str:
    """A recipe of 2 × ``values``⁴ cells (2·10¹² by default) in a few thousand YAML values."""
    def axis(name: str, first: int) -> str:
        return f"  {name}: [{', '.join(str(first + i) for i in range(values))}]\n"
    return (SMALL.replace("  alpha: [natural, 0.5, 1]\n", "")
            + axis("seed", 0) + axis("train.steps", 1) + axis("train.batch_size", 1)
            + axis("eval.trials", 1))


def cli(monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str],
        *args: str) -> tuple[int, str]:
    monkeypatch.setattr(sys, "argv", ["cotrainctl", *args])
    code = app_module.handle_errors(app_module.build_app())
    captured = capsys.readouterr()
    return code, captured.out + captured.err


def flat(text: str) -> str:
    """``text`` without whitespace: rich wraps long error lines at the console width."""
    return "".join(text.split())


@pytest.fixture
def no_expansion(monkeypatch: pytest.MonkeyPatch) -> None:
    """Fail if a single cell is made: the cap must refuse before expansion."""
    def refuse(*args: object, **kwargs: object) -> None:
        raise AssertionError("a cell was expanded")
    monkeypatch.setattr(grid, "_combinations", refuse)
    monkeypatch.setattr(grid, "_make_cell", refuse)


# -- the cell cap ---------------------------------------------------------------------------------
def test_a_grid_over_the_cell_cap_is_refused_before_expansion(no_expansion: None) -> None:
    loaded = load_recipe_text(huge(), "huge.yaml")
    with pytest.raises(RecipeError) as info:
        grid.expand(loaded.recipe, loaded.source)
    (problem,) = info.value.problems
    line = loaded.text.splitlines().index("sweep:") + 1
    assert problem.startswith(f"huge.yaml:{line}: sweep: the grid has 2,000,000,000,000 cells")
    assert "datasets.sim.demos 2 × train.seed 1000 × train.steps 1000" in problem
    assert f"cap of {grid.MAX_CELLS:,} cells" in problem
    assert f"{grid.MAX_CELLS_ENV}=" in problem


def test_validate_refuses_a_huge_grid_with_exit_2_and_no_traceback(
        monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str], tmp_path: Path,
        no_expansion: None) -> None:
    path = tmp_path / "huge.yaml"
    path.write_text(huge())
    code, text = cli(monkeypatch, capsys, "validate", str(path))
    assert code == 2
    assert "Traceback" not in text
    assert flat(f"{path}:") in flat(text) and flat("2,000,000,000,000 cells") in flat(text)
    assert grid.MAX_CELLS_ENV in flat(text)


def test_the_cell_cap_is_counted_before_only_if_and_set_by_the_environment(
        monkeypatch: pytest.MonkeyPatch) -> None:
    loaded = load_recipe_text(SMALL, "small.yaml")  # 2 |D_S| × 3 α = 6 cells
    assert grid.grid_size(*grid.collect_axes(loaded.recipe, loaded.source)) == 6
    monkeypatch.setenv(grid.MAX_CELLS_ENV, "5")
    with pytest.raises(RecipeError, match="the grid has 6 cells .*cap of 5 cells"):
        grid.expand(loaded.recipe, loaded.source)
    monkeypatch.setenv(grid.MAX_CELLS_ENV, "6")
    assert len(grid.expand(loaded.recipe, loaded.source)) == 6
    monkeypatch.setenv(grid.MAX_CELLS_ENV, "lots")
    with pytest.raises(UsageError, match="COTRAINCTL_MAX_CELLS='lots': must be a positive"):
        grid.expand(loaded.recipe, loaded.source)


# -- the task cap ---------------------------------------------------------------------------------
def test_planning_stops_at_the_task_cap(monkeypatch: pytest.MonkeyPatch,
                                        capsys: pytest.CaptureFixture[str],
                                        tmp_path: Path) -> None:
    loaded = load_recipe_text(SMALL, "small.yaml")
    plan, _ = plan_loaded(loaded)
    assert len(plan.tasks) == 23  # 7 datagen, 4 dataset views, 6 × (train, eval)
    monkeypatch.setenv(builder_module.MAX_TASKS_ENV, str(len(plan.tasks)))
    assert len(plan_loaded(loaded)[0].tasks) == len(plan.tasks)
    monkeypatch.setenv(builder_module.MAX_TASKS_ENV, "10")
    added: list[int] = []
    original = builder_module.PlanBuilder._add

    def counted(self: builder_module.PlanBuilder, *args: object, **kwargs: object) -> str:
        added.append(len(self.tasks))
        return original(self, *args, **kwargs)  # type: ignore[arg-type]

    monkeypatch.setattr(builder_module.PlanBuilder, "_add", counted)
    with pytest.raises(RecipeError, match="past the cap of 10 tasks at cell") as info:
        plan_loaded(loaded)
    assert builder_module.MAX_TASKS_ENV in str(info.value)
    assert max(added) == 10  # the graph never held more than the cap
    path = tmp_path / "small.yaml"
    path.write_text(SMALL)
    code, text = cli(monkeypatch, capsys, "validate", str(path))
    assert code == 2
    assert "Traceback" not in text and flat("past the cap of 10 tasks") in flat(text)


# -- the list schedule --------------------------------------------------------------------------
def reference_schedule(costs: list[TaskCost], capacity: Resources) -> float:
    """The forecast's list schedule as it was (quadratic: it rescans every waiting task at
    every start and every finish); the rewrite must give the same wall time, ties included."""
    by_id = {cost.task_id: cost for cost in costs}
    finished: set[str] = set()
    waiting = list(costs)
    running: list[tuple[float, str]] = []
    now, free_cpus, free_gpus = 0.0, capacity.cpus, capacity.gpus
    while waiting or running:
        started = True
        while started:
            started = False
            for index, cost in enumerate(waiting):
                if any(i in by_id and i not in finished for i in cost.inputs):
                    continue
                cpus = min(cost.resources.cpus, capacity.cpus)
                gpus = min(cost.resources.gpus, capacity.gpus)
                if cpus <= free_cpus and gpus <= free_gpus:
                    free_cpus, free_gpus = free_cpus - cpus, free_gpus - gpus
                    heapq.heappush(running, (now + cost.seconds, cost.task_id))
                    del waiting[index]
                    started = True
                    break
        if not running:
            break
        now, task_id = heapq.heappop(running)
        finished.add(task_id)
        done = by_id[task_id]
        free_cpus += min(done.resources.cpus, capacity.cpus)
        free_gpus += min(done.resources.gpus, capacity.gpus)
    return now


def random_costs(rng: random.Random, n: int) -> list[TaskCost]:
    """Tasks with inputs among earlier ones (now and then a later one, one outside the plan or
    a repeated one), a few sizes (some wider than the machine) and whole-second lengths, so
    that many tasks finish at the same moment."""
    costs = []
    for k in range(n):
        inputs = [f"t{rng.randrange(k)}" for _ in range(rng.choice((0, 0, 1, 2, 3)))] if k else []
        if rng.random() < 0.05:
            inputs.append(rng.choice(("outside", f"t{rng.randrange(n)}")))
        if inputs and rng.random() < 0.05:
            inputs.append(inputs[0])
        resources = Resources(cpus=rng.choice((0, 1, 1, 1, 2, 3, 16)), gpus=rng.choice((0, 0, 1, 4)))
        costs.append(TaskCost(f"t{k}", "steps", float(rng.randint(1, 6)), resources, 0,
                              tuple(inputs)))
    return costs


@pytest.mark.parametrize("seed", range(40))
def test_the_schedule_matches_the_reference_schedule(seed: int) -> None:
    rng = random.Random(seed)
    costs = random_costs(rng, rng.randint(1, 120))
    for capacity in (Resources(cpus=1), Resources(cpus=2, gpus=1), Resources(cpus=4, gpus=2),
                     Resources(cpus=10**6, gpus=10**6)):
        assert schedule_wall_seconds(costs, capacity) == reference_schedule(costs, capacity)


def test_the_forecast_of_a_planned_recipe_matches_the_reference_schedule() -> None:
    text = (ROOT / "recipes" / "quickstart.yaml").read_text().replace(
        "  seed: [0, 1]\n", "  seed: [0, 1, 2, 3, 4]\n")
    plan, _ = plan_loaded(load_recipe_text(text, "quickstart.yaml"))
    costs = task_costs(plan, set(), {})
    assert len(costs) == len(plan.tasks) > 70
    for capacity in (Resources(cpus=2), Resources(cpus=16, gpus=1)):
        assert schedule_wall_seconds(costs, capacity) == reference_schedule(costs, capacity)
    done = {spec.id for spec in plan.tasks.values() if spec.kind in ("datagen", "dataset")}
    rest = task_costs(plan, done, {})
    assert schedule_wall_seconds(rest, Resources(cpus=2)) == \
        reference_schedule(rest, Resources(cpus=2))


class _Reads:
    count = 0


class CountedCost(TaskCost):
    """A task cost that counts reads of its fields: the schedule's work per task."""

    def __getattribute__(self, name: str) -> object:
        if not name.startswith("__"):
            _Reads.count += 1
        return object.__getattribute__(self, name)


def reads_per_task(schedule: object, n: int, capacity: Resources) -> float:
    rng = random.Random(n)
    costs = [CountedCost(c.task_id, c.kind, c.seconds, c.resources, c.measured, c.inputs)
             for c in random_costs(rng, n)]
    _Reads.count = 0
    schedule(costs, capacity)  # type: ignore[operator]
    return _Reads.count / n


def test_the_schedule_reads_each_task_a_constant_number_of_times() -> None:
    capacity = Resources(cpus=2, gpus=1)
    small, large = (reads_per_task(schedule_wall_seconds, n, capacity) for n in (200, 4000))
    assert small <= 8 and large <= 8  # no rescans: the same few reads whatever the size
    # the counter sees a quadratic schedule: the reference rereads waiting tasks at each event
    assert reads_per_task(reference_schedule, 400, capacity) > 20 * small
