"""A small sweep of test-kind tasks laid out like a real one, and helpers to make it progress.

Every cell has a ``train`` and an ``eval`` task of the ``steps`` kind (``cotrainctl/testing/kinds.py``);
the eval reads the train task through the ``policy`` input as real evaluations do, and records
one successful trial. The sweep progresses by running some of its tasks with the real
coordinator on a local runner.
"""

from __future__ import annotations

import hashlib
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from itertools import product
from pathlib import Path

import pytest
from sqlalchemy import func, select

from cotrainctl.plan.builder import Cell, Plan
from cotrainctl.plan.spec import TaskSpec
from cotrainctl.runners.coordinator import Coordinator
from cotrainctl.runners.local import LocalProfile, LocalRunner
from cotrainctl.settings.coords import CellCoords
from cotrainctl.store.db import Store
from cotrainctl.store.models import Base
from cotrainctl.store.writes import record_plan

SWEEP = "grid <b>sweep</b>"
DESCRIPTION = "Cotraining <script>alert(1)</script> & friends"


@dataclass
class FakeSweep:
    name: str
    plan: Plan
    train: list[str]  # cell index → train task id
    eval: list[str]  # cell index → eval task id


def make_sweep(name: str = SWEEP, sim_demos: Sequence[int] = (10, 20),
               alphas: Sequence[float] = (0.5, 1.0), fail_eval: int | None = None) -> FakeSweep:
    """Cells |D_T|=4 × |D_S| × α; the eval of cell ``fail_eval`` always fails."""
    cells, tasks, trains, evals = [], {}, [], []
    for index, (demos, alpha) in enumerate(product(sim_demos, alphas)):
        train = TaskSpec("steps", 1, {"steps": 3, "step_s": 0.01, "tag": f"train {name} {index}"},
                         {}, f"train α={alpha} |D_S|={demos} <i>seed 0</i>")
        ev = TaskSpec("steps", 1, {"steps": 2, "step_s": 0.01, "tag": f"eval {name} {index}",
                                   "fail_attempts": 9 if index == fail_eval else 0},
                      {"policy": train.id}, f"eval ← train α={alpha} |D_S|={demos}")
        coords = CellCoords(target_demos=4, sim_demos=demos, alpha=alpha,
                            alpha_label=f"{alpha:g}",
                            axes={"datasets.sim.demos": demos, "train.alpha": alpha})
        cells.append(Cell(index, coords, {"train": train.id, "eval": ev.id}))
        tasks[train.id], tasks[ev.id] = train, ev
        trains.append(train.id)
        evals.append(ev.id)
    return FakeSweep(name, Plan(name, cells, tasks), trains, evals)


def record(store: Store, sweep: FakeSweep) -> None:
    record_plan(store, sweep.plan, recipe_path="grid.yaml",
                recipe_text=f"name: grid\ndescription: {DESCRIPTION}\n", retries=0)


def run_tasks(store: Store, ids: Sequence[str]) -> int:
    """Run these tasks (their inputs must have succeeded) with the coordinator; its exit code."""
    runner = LocalRunner(LocalProfile(cpus=2, gpus=0))
    try:
        return Coordinator(store, runner, list(ids), retries=0, backoff_s=0.05).run().exit_code
    finally:
        runner.close()


def db_files(store_dir: Path) -> dict[str, tuple[str, int]]:
    """sha256 and mtime of the database and its WAL files (while no connection is open)."""
    return {path.name: (hashlib.sha256(path.read_bytes()).hexdigest(), path.stat().st_mtime_ns)
            for path in sorted(store_dir.glob("cotrain.db*"))}


def row_counts(store_dir: Path) -> dict[str, int]:
    """Every table's row count."""
    db = Store.open(store_dir, migrate=False)
    try:
        with db.session(readonly=True) as session:
            return {name: int(session.scalar(select(func.count()).select_from(t)) or 0)
                    for name, t in Base.metadata.tables.items()}
    finally:
        db.dispose()


@pytest.fixture
def fake_sweep() -> FakeSweep:
    return make_sweep(fail_eval=3)


@pytest.fixture
def recorded(store: Store, fake_sweep: FakeSweep) -> Iterator[FakeSweep]:
    record(store, fake_sweep)
    yield fake_sweep
