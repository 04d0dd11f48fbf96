"""Platform-core benchmark: recording large grids, status, and the scheduler's overhead per task.

    python bench/bench_core.py            # from any folder; writes bench/results/core.json
    python bench/bench_core.py --quick    # the scheduler rows only

Every figure is measured beside a reference taken in the same run, so the ratio holds on the
machine and load it was measured on (2 shared cores here):

* expanding, planning and recording a grid, against inserting the same task rows with plain
  ``sqlite3`` ``executemany`` into an empty table (what the database alone costs);
* ``status`` over the 100k-task grid, against one ``SELECT count(*)`` of its tasks;
* the coordinator running 1,000 no-op tasks on the local runner, against the same runner
  running the same 1,000 work items with no store (submit, poll, wait: the no-op baseline).
  The scheduler's overhead per task is the difference; the target is ≤ 3 ms per task.
"""

from __future__ import annotations

import os
import shutil
import sqlite3
import sys
import tempfile
import time
from pathlib import Path

BENCH = Path(__file__).resolve().parent
sys.path.insert(0, str(BENCH))
from _common import Row, emit  # noqa: E402

from cotrainctl.testing.kinds import PLUGINS, plugins_env  # noqa: E402

os.environ.setdefault("COTRAINCTL_PLUGINS", PLUGINS)
# worker processes import the test-only kinds too, from wherever the bench is started
os.environ.update(plugins_env())
os.environ.setdefault("COTRAINCTL_FSYNC", "0")  # both sides publish alike; disks vary more

from cotrainctl.plan.builder import Plan, build_plan  # noqa: E402
from cotrainctl.plan.spec import TaskSpec  # noqa: E402
from cotrainctl.recipe.grid import expand  # noqa: E402
from cotrainctl.recipe.loader import load_recipe_text  # noqa: E402
from cotrainctl.runners.base import FINISHED, Phase  # noqa: E402
from cotrainctl.runners.coordinator import Coordinator  # noqa: E402
from cotrainctl.runners.local import LocalProfile, LocalRunner  # noqa: E402
from cotrainctl.store.db import Store  # noqa: E402
from cotrainctl.store.queries import find_sweep, sweep_status, sweep_task_ids  # noqa: E402
from cotrainctl.store.writes import record_plan  # noqa: E402
from cotrainctl.tasks.base import Resources  # noqa: E402
from cotrainctl.tasks.execute import WorkItem  # noqa: E402

GRID = """\
name: grid-{seeds}
policy: {{preset: paper}}
datasets:
  target: {{demos: [10, 50, 150]}}
  sim: {{env: sim, demos: [100, 250, 500, 2000, 4000]}}
sweep:
  alpha: [0, natural, 0.1, 0.25, 0.5, 0.75, 1]
  seed: {seed_list}
"""
N_NOOP = 1000


def plan_and_record(seeds: int, store: Store, scratch: Path) -> tuple[Row, int]:
    """Expand + plan + record a grid; reference: the same task rows through plain sqlite3."""
    start = time.perf_counter()
    loaded = load_recipe_text(GRID.format(seeds=seeds, seed_list=list(range(seeds))), "grid.yaml")
    plan = build_plan(loaded.recipe, expand(loaded.recipe, loaded.source))
    record_plan(store, plan, recipe_text=loaded.text)
    ours = time.perf_counter() - start
    rows = [(t.id, t.kind, t.version, t.params_json, t.label) for t in plan.tasks.values()]
    edges = [(t.id, role, dep) for t in plan.tasks.values() for role, dep in t.inputs.items()]
    db = scratch / f"raw-{seeds}.db"
    start = time.perf_counter()
    con = sqlite3.connect(db)
    con.execute("CREATE TABLE tasks (id TEXT PRIMARY KEY, kind TEXT, version INT, params TEXT, "
                "label TEXT)")
    con.execute("CREATE TABLE edges (task_id TEXT, role TEXT, input_id TEXT, "
                "PRIMARY KEY (task_id, role))")
    con.executemany("INSERT INTO tasks VALUES (?, ?, ?, ?, ?)", rows)
    con.executemany("INSERT INTO edges VALUES (?, ?, ?)", edges)
    con.commit()
    con.close()
    raw = time.perf_counter() - start
    return (Row(f"expand + plan + record a {len(rows):,}-task grid",
                "its task and edge rows via sqlite3 executemany", raw, ours, "s",
                higher_is_better=False), len(rows))


def status_row(store: Store, name: str, n_tasks: int, repeats: int = 5) -> Row:
    """``status`` of the big sweep; reference: counting its tasks in one query."""
    best, raw = float("inf"), float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        with store.session(readonly=True) as session:
            sweep_status(session, find_sweep(session, name))
        best = min(best, time.perf_counter() - start)
        start = time.perf_counter()
        with store.session(readonly=True) as session:
            sweep_task_ids(session, find_sweep(session, name).id)
        raw = min(raw, time.perf_counter() - start)
    return Row(f"status over {n_tasks:,} tasks", "listing the sweep's task ids", raw, best, "s",
               higher_is_better=False)


def _noop_store(root: Path, name: str) -> tuple[Store, list[str]]:
    store = Store.open(root / name)
    tasks = {t.id: t for t in (TaskSpec("noop", 1, {"index": i}, {}, f"noop {i}")
                               for i in range(N_NOOP))}
    sweep_id, _ = record_plan(store, Plan(name, [], tasks))
    with store.session(readonly=True) as session:
        return store, sweep_task_ids(session, sweep_id)


def _runner() -> LocalRunner:
    runner = LocalRunner(LocalProfile(cpus=os.cpu_count() or 2, gpus=0))
    runner.warm_up()
    time.sleep(1.0)  # workers imported their modules
    return runner


def runner_alone(root: Path) -> tuple[float, float]:
    """(wall, CPU) seconds for the local runner to run the 1,000 no-op items with no store:
    the baseline. CPU is this process's own (the workers are other processes)."""
    folder = root / "alone"
    items = [WorkItem(task_id=f"t{i:04d}", kind="noop", params={"index": i}, inputs={},
                      workdir=str(folder / "work" / f"t{i:04d}"),
                      artifact_dir=str(folder / "artifacts" / "noop" / f"t{i:04d}"),
                      log_path=str(folder / "logs" / f"t{i:04d}.log"), resources=Resources())
             for i in range(N_NOOP)]
    runner = _runner()
    slots = runner.capacity().cpus
    try:
        start, cpu = time.perf_counter(), time.process_time()
        pending, active = list(items), []
        while pending or active:
            if len(active) < slots and pending:
                batch, pending = pending[:slots - len(active)], pending[slots - len(active):]
                active.extend(runner.submit(batch))
            states = runner.poll(active)
            done = [h for h, s in zip(active, states, strict=True) if s.phase in FINISHED]
            assert all(s.phase == Phase.SUCCEEDED for s in states if s.phase in FINISHED)
            active = [h for h in active if h not in done]
            if not done:
                runner.wait(0.02)
        return time.perf_counter() - start, time.process_time() - cpu
    finally:
        runner.close()


def coordinator_run(root: Path) -> tuple[float, float]:
    """(wall, CPU) seconds for the coordinator to run the 1,000 no-op tasks to the end."""
    store, ids = _noop_store(root, "noop")
    runner = _runner()
    try:
        start, cpu = time.perf_counter(), time.process_time()
        outcome = Coordinator(store, runner, ids).run()
        elapsed = time.perf_counter() - start, time.process_time() - cpu
    finally:
        runner.close()
    assert outcome.exit_code == 0, outcome.counts
    store.dispose()
    return elapsed


def scheduler_rows(root: Path) -> list[Row]:
    """Wall time per task, and the scheduling process's CPU per task (the overhead proper:
    on a loaded machine wall time mostly measures the wait for a core)."""
    alone_wall, alone_cpu = runner_alone(root)
    ours_wall, ours_cpu = coordinator_run(root)
    ms = 1000 / N_NOOP
    return [Row(f"coordinator + store, {N_NOOP:,} no-op tasks (wall)",
                "the same items on the local runner, no store", alone_wall * ms,
                ours_wall * ms, "ms/task", higher_is_better=False,
                extra={"overhead_ms_per_task": round((ours_wall - alone_wall) * ms, 3)}),
            Row(f"coordinator + store, {N_NOOP:,} no-op tasks (scheduler CPU)",
                "the same items on the local runner, no store", alone_cpu * ms,
                ours_cpu * ms, "ms/task", higher_is_better=False,
                extra={"overhead_ms_per_task": round((ours_cpu - alone_cpu) * ms, 3),
                       "target_ms": 3.0})]


def main() -> None:
    quick = "--quick" in sys.argv[1:]
    root = Path(tempfile.mkdtemp(prefix="bench-core-"))
    try:
        rows: list[Row] = []
        if not quick:
            store = Store.open(root / "grid")
            for seeds in (64, 640):
                row, n_tasks = plan_and_record(seeds, store, root)
                rows.append(row)
            rows.append(status_row(store, "grid-640", n_tasks))
            store.dispose()
        rows.extend(scheduler_rows(root))
        wall, cpu = (r.extra["overhead_ms_per_task"] for r in rows[-2:])
        emit("core", rows, notes=f"scheduler overhead (coordinator minus runner alone): "
             f"{cpu:.2f} ms/task of CPU (target ≤ 3 ms/task), {wall:.2f} ms/task of wall "
             f"time at load {os.getloadavg()[0]:.1f}")
    finally:
        shutil.rmtree(root, ignore_errors=True)


if __name__ == "__main__":
    main()
