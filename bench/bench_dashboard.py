"""Dashboard benchmark: render time of every page over a store of 3,000 policies, 100,000 tasks.

    python bench/bench_dashboard.py             # target: every page < 1 s (2 cores)
    python bench/bench_dashboard.py --repeats 9 --policies 3000 --tasks 100000

Builds a synthetic store in a temporary folder with SQLAlchemy Core bulk inserts (one sweep:
a train and an eval task per cell, dataset shards for the rest; attempts, training metrics
and trials for the finished ones), then requests each page in-process (Starlette's
TestClient) and prints the median time of several requests, next to two references measured
in the same run: a bare ``SELECT count(*)`` of the tasks table and the query of
``cotrainctl status`` (``store.queries.sweep_status``), as ratios. "first ms" is the first
request of each page (nothing cached: the ETA's attempt times are cached for 10 s).
"""

from __future__ import annotations

import argparse
import os
import random
import shutil
import statistics
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import Row, emit  # noqa: E402
from rich.console import Console  # noqa: E402
from rich.progress import Progress  # noqa: E402
from rich.table import Table  # noqa: E402
from sqlalchemy import func, insert, select  # noqa: E402

from cotrainctl.store.db import Store  # noqa: E402
from cotrainctl.store.models import (  # noqa: E402
    AttemptModel,
    CellModel,
    CellTaskModel,
    EdgeModel,
    MetricModel,
    SweepModel,
    SweepTaskModel,
    TaskModel,
    TaskState,
    TrialModel,
    table,
)
from cotrainctl.store.queries import sweep_status  # noqa: E402

SWEEP = "bench"
LOSS_POINTS, CHECKPOINTS, TRIALS = 20, 4, 20
RECIPE = "name: bench\ndescription: synthetic sweep of the dashboard benchmark\n"
BATCH = 20_000


def _task(task_id: str, kind: str, state: str, now: float, label: str) -> dict[str, Any]:
    return {"id": task_id, "kind": kind, "version": 1, "params": {"label": label},
            "label": label, "state": state, "attempts": 0 if state == TaskState.PENDING else 1,
            "failures": 1 if state == TaskState.FAILED else 0, "retry_after": 0.0,
            "lease_epoch": 0, "lease_expires": 0.0, "events_offset": 0,
            "error": "Traceback …\nRuntimeError: synthetic failure" if state == TaskState.FAILED
            else None, "created_at": now, "updated_at": now,
            "finished_at": now if state in TaskState.DONE else None,
            "summary": {"best_checkpoint": str(CHECKPOINTS * 1000)}
            if kind == "eval" and state == TaskState.SUCCEEDED else None}


def _state(rng: random.Random) -> str:
    draw = rng.random()
    if draw < 0.70:
        return TaskState.SUCCEEDED
    if draw < 0.7002:
        return TaskState.FAILED
    if draw < 0.7005:
        return TaskState.RUNNING
    return TaskState.PENDING


def build_store(root: Path, n_policies: int, n_tasks: int, seed: int = 0) -> Store:
    """A store with one sweep of ``n_policies`` cells (train + eval) and ``n_tasks`` tasks."""
    rng = random.Random(seed)
    db = Store.open(root)
    now = time.time()
    alphas = ["0", "natural", "0.1", "0.25", "0.5", "0.75", "1"]
    tasks, cells, cell_tasks, edges, attempts, metrics, trials = [], [], [], [], [], [], []
    for index in range(n_policies):
        train_id, eval_id = f"{index:08x}".ljust(64, "a"), f"{index:08x}".ljust(64, "e")
        train_state = _state(rng)
        eval_state = _state(rng) if train_state == TaskState.SUCCEEDED else TaskState.PENDING
        alpha = alphas[index % len(alphas)]
        coords = {"target_demos": [10, 50, 150][index // 7 % 3],
                  "sim_demos": [100, 250, 500, 2000, 4000][index // 21 % 5], "alpha": 0.5,
                  "alpha_label": alpha, "strategy": "vanilla", "seed": index // 105,
                  "axes": {"train.alpha": alpha, "seed": index // 105}}
        cells.append({"id": index + 1, "sweep_id": 1, "index": index, "coords": coords})
        tasks.append(_task(train_id, "train", train_state, now, f"train cell {index}"))
        tasks.append(_task(eval_id, "eval", eval_state, now, f"eval cell {index}"))
        cell_tasks += [{"cell_id": index + 1, "role": "train", "task_id": train_id},
                       {"cell_id": index + 1, "role": "eval", "task_id": eval_id}]
        edges.append({"task_id": eval_id, "role": "policy", "input_id": train_id})
        if train_state != TaskState.PENDING:
            metrics += [{"task_id": train_id, "name": "train_loss", "step": 50 * (s + 1),
                         "value": 1.0 / (s + 1)} for s in range(LOSS_POINTS)]
            for c in range(1, CHECKPOINTS + 1):
                metrics += [{"task_id": train_id, "name": name, "step": c * 1000, "value": v}
                            for name, v in (("test_loss", 0.1 / c), ("action_mse", 0.01 / c),
                                            ("action_mse_se", 0.001))]
        if eval_state == TaskState.SUCCEEDED:
            trials += [{"task_id": eval_id, "checkpoint": str(CHECKPOINTS * 1000), "trial": t,
                        "success": rng.random() < 0.6, "real": False} for t in range(TRIALS)]
    for index in range(n_tasks - 2 * n_policies):
        tasks.append(_task(f"{index:08x}".ljust(64, "d"), "dataset", _state(rng), now,
                           f"dataset shard {index}"))
    for number, task in enumerate(tasks):
        if task["state"] != TaskState.PENDING:
            start = now - 3600 + number * 0.03
            ended = None if task["state"] == TaskState.RUNNING else start + rng.uniform(5, 60)
            attempts.append({"task_id": task["id"], "number": 1, "epoch": 1, "coordinator": "b",
                             "host": "bench", "runner": "local", "state": task["state"],
                             "started_at": start, "ended_at": ended, "heartbeat_at": now,
                             "log_path": "", "progress": {"done": 10, "total": 20, "info": {}}
                             if ended is None else None})
    rows = [("sweeps", [{"id": 1, "name": SWEEP, "recipe_text": RECIPE, "created_at": now,
                         "updated_at": now}]),
            ("tasks", tasks), ("cells", cells), ("cell_tasks", cell_tasks), ("edges", edges),
            ("sweep_tasks", [{"sweep_id": 1, "task_id": t["id"]} for t in tasks]),
            ("attempts", attempts), ("metrics", metrics), ("trials", trials)]
    models = {"sweeps": SweepModel, "tasks": TaskModel, "cells": CellModel,
              "cell_tasks": CellTaskModel, "edges": EdgeModel, "sweep_tasks": SweepTaskModel,
              "attempts": AttemptModel, "metrics": MetricModel, "trials": TrialModel}
    with Progress(transient=True) as progress:
        job = progress.add_task("building the synthetic store", total=sum(len(r) for _, r in rows))
        with db.session() as session:
            for name, batch in rows:
                for start in range(0, len(batch), BATCH):
                    part = batch[start:start + BATCH]
                    session.execute(insert(table(models[name])), part)
                    progress.advance(job, len(part))
    return db


def median_s(call: Callable[[], Any], repeats: int) -> float:
    call()  # warm caches and connections
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        call()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--policies", type=int, default=3000)
    parser.add_argument("--tasks", type=int, default=100_000)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--report", action="store_true",
                        help="also time the on-demand report page (minutes at this size)")
    args = parser.parse_args()
    from starlette.testclient import TestClient

    from cotrainctl.dashboard import create_app

    console = Console(width=120)
    root = Path(tempfile.mkdtemp(prefix="cotrainctl-bench-dashboard-"))
    try:
        start = time.perf_counter()
        db = build_store(root / "store", args.policies, args.tasks)
        build_s = time.perf_counter() - start
        with db.session(readonly=True) as session:
            rows = {model.__tablename__: session.scalar(select(func.count()).select_from(
                table(model))) for model in (TaskModel, AttemptModel, MetricModel, TrialModel)}
            n_tasks = rows["tasks"]
            policy = session.scalar(select(TaskModel.id).where(
                TaskModel.kind == "train", TaskModel.state == TaskState.SUCCEEDED).limit(1))
        reader = Store.open(root / "store", migrate=False)

        def count_tasks() -> None:
            with reader.session(readonly=True) as session:
                session.scalar(select(func.count()).select_from(table(TaskModel)))

        def status_query() -> None:
            with reader.session(readonly=True) as session:
                sweep = session.scalar(select(SweepModel).where(SweepModel.name == SWEEP))
                sweep_status(session, sweep)

        count_s, status_s = median_s(count_tasks, args.repeats), median_s(status_query,
                                                                          args.repeats)
        client = TestClient(create_app(Store.open(root / "store", migrate=False)))
        pages = ["/", "/api/overview", f"/sweeps/{SWEEP}", f"/api/sweeps/{SWEEP}",
                 f"/policies/{policy}", f"/api/policies/{policy}"]
        if args.report:
            pages.append(f"/sweeps/{SWEEP}/report")
        results = []
        for page in pages:
            start = time.perf_counter()
            response = client.get(page)
            first_s = time.perf_counter() - start
            assert response.status_code == 200, (page, response.status_code)
            results.append((page, len(response.content), first_s,
                            median_s(lambda p=page: client.get(p), args.repeats)))
        cores, load = os.cpu_count(), os.getloadavg()
        console.print(f"store: {args.policies} policies, {n_tasks} tasks, "
                      f"{rows['attempts']} attempts, {rows['metrics']} metric rows, "
                      f"{rows['trials']} trials (built in {build_s:.1f} s)")
        console.print(f"machine: {cores} cores, load average "
                      f"{load[0]:.2f} {load[1]:.2f} {load[2]:.2f}")
        console.print(f"references (median of {args.repeats}): SELECT count(*) FROM tasks "
                      f"{count_s * 1e3:.1f} ms, cotrainctl status query {status_s * 1e3:.1f} ms")
        out = Table("page", "bytes", "first ms", "median ms", "× count(*)", "× status",
                    "< 1 s", title="dashboard render times", title_justify="left")
        for page, size, first_s, seconds in results:
            out.add_row(page if len(page) <= 40 else page[:37] + "…", f"{size:,}",
                        f"{first_s * 1e3:.0f}", f"{seconds * 1e3:.1f}",
                        f"{seconds / count_s:.1f}", f"{seconds / status_s:.2f}",
                        "yes" if seconds < 1.0 else "[red]NO[/]")
        console.print(out)
        emit("dashboard", [Row(f"render {page}", "cotrainctl status query", status_s * 1e3,
                               seconds * 1e3, "ms", higher_is_better=False)
                           for page, _, _, seconds in results],
             notes=f"Synthetic store: {args.policies} policies, {n_tasks} tasks, "
                   f"{rows['attempts']} attempts; median of {args.repeats} requests. Every page "
                   "must render in under 1 s; the ratio says how many status queries it costs.")
        reader.dispose()
        db.dispose()
    finally:
        shutil.rmtree(root, ignore_errors=True)


if __name__ == "__main__":
    main()
