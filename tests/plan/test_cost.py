"""Cost forecasts: rates fitted from the store, priors where it has none, the list schedule,
and the forecast error against what the work then took."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from cotrainctl.plan.builder import Cell, Plan
from cotrainctl.plan.cost import (
    Rate,
    TaskCost,
    fit_rates,
    forecast,
    schedule_wall_seconds,
)
from cotrainctl.plan.spec import TaskSpec
from cotrainctl.store.db import Store
from cotrainctl.store.timings import finished_timings, succeeded_ids
from cotrainctl.tasks.base import Resources
from tests.reliability.helpers import run_plan

ROOT = Path(__file__).resolve().parents[2]


def _steps(tag: str, steps: int, step_s: float = 0.05, inputs: dict[str, str] | None = None,
           ) -> TaskSpec:
    return TaskSpec("steps", 1, {"steps": steps, "step_s": step_s, "tag": tag}, inputs or {},
                    tag)


def _plan(name: str, specs: list[TaskSpec]) -> Plan:
    return Plan(name, [Cell(0, None, {})], {s.id: s for s in specs})


def _cost(task_id: str, seconds: float, inputs: tuple[str, ...] = (), cpus: int = 1) -> TaskCost:
    return TaskCost(task_id, "steps", seconds, Resources(cpus=cpus), 0, inputs)


def test_the_list_schedule_follows_slots_and_dependencies() -> None:
    # two slots: a(10) and b(4) start at once; c(3) needs b → 4..7; d(5) needs a and c → 10..15
    costs = [_cost("a", 10), _cost("b", 4), _cost("c", 3, ("b",)), _cost("d", 5, ("a", "c"))]
    assert schedule_wall_seconds(costs, Resources(cpus=2)) == pytest.approx(15)
    assert schedule_wall_seconds(costs, Resources(cpus=1)) == pytest.approx(22)
    # a task wider than the machine runs alone instead of never
    wide = [_cost("w", 6, cpus=8), _cost("x", 2)]
    assert schedule_wall_seconds(wide, Resources(cpus=2)) == pytest.approx(8)


def test_without_measurements_every_task_uses_its_kinds_prior() -> None:
    plan = _plan("p", [_steps("a", 100, 0.1), _steps("b", 50, 0.1)])
    result = forecast(plan, set(), {}, Resources(cpus=1))
    (row,) = result.rows
    assert row.remaining == 2 and row.measured == 0
    assert sorted(row.seconds) == pytest.approx([5.0, 10.0])  # steps × step_s (the prior)
    assert result.wall_s == pytest.approx(15.0)
    assert result.cpu_hours == pytest.approx(15.0 / 3600)


def test_done_tasks_cost_nothing_and_measured_rates_replace_priors() -> None:
    a, b = _steps("a", 100, 0.1), _steps("b", 100, 0.1)
    rates = {("steps", (0.1,)): Rate(0.25, measured=3)}
    result = forecast(_plan("p", [a, b]), {a.id}, rates, Resources(cpus=2))
    (row,) = result.rows
    assert (row.remaining, row.done, row.measured) == (1, 1, 1)
    assert row.seconds == [pytest.approx(25.0)]


def test_the_forecast_from_a_measured_store_predicts_the_next_run(tmp_path: Path) -> None:
    store = Store.open(tmp_path / "store")
    first = [_steps(f"m{i}", steps) for i, steps in enumerate((10, 20, 30, 40))]
    _, code = run_plan(store, _plan("measure", first))
    assert code == 0
    with store.session(readonly=True) as session:
        rates = fit_rates(finished_timings(session))
    rate = rates[("steps", (0.05,))]
    assert rate.measured == 4 and rate.seconds_per_unit >= 0.05  # sleep + per-step overhead
    leaves = [_steps(f"n{i}", 60) for i in range(3)]
    final = _steps("final", 20, inputs={f"in{i}": leaf.id for i, leaf in enumerate(leaves)})
    plan = _plan("predict", [*leaves, final])
    with store.session(readonly=True) as session:
        done = succeeded_ids(session, list(plan.tasks))
    predicted = forecast(plan, done, rates, Resources(cpus=2))
    (row,) = predicted.rows
    # each task's forecast is its steps at the measured rate: nothing here depends on how
    # loaded the machine is (how close the forecast comes to the wall time is a benchmark's
    # question, bench/bench_plan.py, not a test's)
    assert sorted(row.seconds) == pytest.approx(
        sorted(rate.seconds_per_unit * spec.params["steps"] for spec in plan.tasks.values()))
    costs = [_cost(spec.id, rate.seconds_per_unit * spec.params["steps"],
                   tuple(spec.inputs.values())) for spec in plan.tasks.values()]
    assert predicted.wall_s == pytest.approx(schedule_wall_seconds(costs, Resources(cpus=2)))
    _, code = run_plan(store, plan)
    assert code == 0
    with store.session(readonly=True) as session:
        actual = {t.task_id: t.seconds for t in finished_timings(session)}
    # a task sleeps step_s per step, so it never takes less (a bound that holds under load)
    for spec in plan.tasks.values():
        assert actual[spec.id] >= spec.params["steps"] * spec.params["step_s"]
    # everything is done now: nothing is left to forecast
    with store.session(readonly=True) as session:
        done = succeeded_ids(session, list(plan.tasks))
    assert forecast(plan, done, rates, Resources(cpus=2)).remaining == 0


def test_the_cli_forecasts_a_recipe_without_creating_a_store(tmp_path: Path) -> None:
    result = subprocess.run(
        [sys.executable, "-m", "cotrainctl.cli.app", "cost", str(ROOT / "recipes" /
                                                                 "quickstart.yaml"),
         "--store", str(tmp_path / "store")], capture_output=True, text=True, timeout=120,
        cwd=ROOT)
    assert result.returncode == 0, result.stderr
    assert "cost forecast" in result.stdout and "remaining: 40 tasks" in result.stdout
    assert "every figure is a prior" in result.stdout
    assert not (tmp_path / "store").exists()


def test_passthroughs_of_an_adaptive_sweep_measure_nothing(tmp_path: Path) -> None:
    from sqlalchemy import update

    from cotrainctl.store.models import TaskModel

    store = Store.open(tmp_path / "store")
    specs = [_steps(f"m{i}", 10) for i in range(3)]
    _, code = run_plan(store, _plan("measure", specs))
    assert code == 0
    with store.session() as session:  # as a stopped evaluation round records itself
        session.execute(update(TaskModel).where(TaskModel.id == specs[0].id).values(
            summary={"stopped": {"after_trials": 8, "p": 0.01, "round": 0}}))
    with store.session(readonly=True) as session:
        timings = finished_timings(session)
    assert {t.task_id for t in timings} == {specs[1].id, specs[2].id}
    assert fit_rates(timings)[("steps", (0.05,))].measured == 2
