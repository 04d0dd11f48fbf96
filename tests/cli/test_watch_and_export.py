"""``status --watch``, ``logs --follow`` and ``cotrainctl results``, against real stores."""

from __future__ import annotations

import csv
import io
import json
import math
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
from sqlalchemy import select

from cotrainctl.cli import status as status_module
from cotrainctl.plan.builder import Cell, Plan
from cotrainctl.plan.spec import TaskSpec
from cotrainctl.store.db import Store
from cotrainctl.store.models import TaskModel, TaskState, TrialModel
from cotrainctl.store.queries import find_sweep
from cotrainctl.store.writes import record_plan
from tests.cli.test_cli_core import cli, digest
from tests.coordinator_main import make_plan
from tests.report.fabricate import FILMED, fabricate

REPO = Path(__file__).resolve().parents[2]


def _coordinator(store_dir: Path, n: int, steps: int, step_s: float) -> subprocess.Popen[str]:
    """``tests.coordinator_main``: plans the ``interrupt`` sweep of test-only tasks and runs it."""
    env = {**os.environ, "COTRAINCTL_PLUGINS": "cotrainctl.testing.kinds", "PYTHONPATH": str(REPO)}
    return subprocess.Popen([sys.executable, "-m", "tests.coordinator_main", str(store_dir),
                             str(n), str(steps), str(step_s)], cwd=REPO, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


# -- status --watch -----------------------------------------------------------------------------
def test_watch_ends_by_itself_when_the_sweep_finishes(store_dir: Path, monkeypatch,  # type: ignore[no-untyped-def]
                                                      capsys) -> None:
    store = Store.open(store_dir)
    record_plan(store, make_plan(2, 10, 0.05))  # the sweep exists before its coordinator starts
    process = _coordinator(store_dir, 2, 10, 0.05)
    try:
        code, out, err = cli(monkeypatch, capsys, "status", "interrupt", "--watch",
                             "--interval", "0.2", "--store", str(store_dir))
    finally:
        output = process.communicate(timeout=60)[0]
    assert process.returncode == 0, output
    assert code == 0, err
    assert "sweep finished" in out and "Traceback" not in out + err
    # the final view holds the final counts: 3 steps tasks, all succeeded
    all_row = next(line for line in out.splitlines() if line.strip("│ ").startswith("all"))
    assert all_row.split("│")[-2].strip() == "3"
    with store.session(readonly=True) as session:
        states = set(session.scalars(select(TaskModel.state)))
    assert states == {TaskState.SUCCEEDED}
    store.dispose()


def _blocked_plan() -> tuple[Plan, TaskSpec, TaskSpec, TaskSpec]:
    failed = TaskSpec("steps", 1, {"steps": 1, "tag": "failed"}, {}, "failed")
    middle = TaskSpec("steps", 1, {"steps": 1, "tag": "middle"}, {"x": failed.id}, "middle")
    last = TaskSpec("steps", 1, {"steps": 1, "tag": "last"}, {"x": middle.id}, "last")
    tasks = {t.id: t for t in (failed, middle, last)}
    return Plan("blocked", [Cell(0, None, {"last": last.id})], tasks), failed, middle, last


def test_tasks_behind_a_failed_input_end_the_watch(store: Store, store_dir: Path, monkeypatch,  # type: ignore[no-untyped-def]
                                                   capsys) -> None:
    plan, failed, middle, _ = _blocked_plan()
    record_plan(store, plan)
    with store.session() as session:
        sweep = find_sweep(session, "blocked")
        assert status_module.sweep_end(session, sweep).unfinished == 3
        session.query(TaskModel).filter(TaskModel.id == failed.id).update(
            {"state": TaskState.FAILED, "error": "boom"}, synchronize_session=False)
    with store.session(readonly=True) as session:
        end = status_module.sweep_end(session, find_sweep(session, "blocked"))
    assert (end.unfinished, end.blocked, end.over) == (0, 2, True)
    code, out, _ = cli(monkeypatch, capsys, "status", "blocked", "--watch", "--store",
                       str(store_dir))
    assert code == 0
    assert "sweep finished; 2 task(s) blocked by failed or cancelled inputs" in out
    assert "boom" in out  # the failed task's panel, as plain status shows it


def test_ctrl_c_stops_the_watch_with_130_and_no_traceback(store: Store, store_dir: Path,  # type: ignore[no-untyped-def]
                                                          monkeypatch, capsys) -> None:
    plan, *_ = _blocked_plan()
    record_plan(store, plan)  # nothing runs it: the watch would wait for ever

    def interrupt(_seconds: float) -> None:
        raise KeyboardInterrupt

    monkeypatch.setattr(status_module.time, "sleep", interrupt)
    code, out, err = cli(monkeypatch, capsys, "status", "blocked", "--watch", "--store",
                         str(store_dir))
    assert code == 130 and "stopped watching" in err
    assert "Traceback" not in out + err and "3 task(s) to go" in out


@pytest.mark.parametrize("args, message", [
    (["--interval", "0"], "<command line>: --interval must be a number of seconds > 0, got 0"),
    (["--json"], "--watch shows the whole live view; it does not combine with --json"),
    (["nope"], "no sweep named 'nope' in the store"),
])
def test_bad_watch_options_exit_2(store_dir: Path, monkeypatch, capsys, args: list[str],  # type: ignore[no-untyped-def]
                                  message: str) -> None:
    assert cli(monkeypatch, capsys, "store", "init", "--store", str(store_dir))[0] == 0
    code, _, err = cli(monkeypatch, capsys, "status", "--watch", *args, "--store",
                       str(store_dir))
    assert code == 2 and message in err and "Traceback" not in err


# -- logs --follow ------------------------------------------------------------------------------
FLAKY = textwrap.dedent("""
    import sys
    from cotrainctl.plan.builder import Plan
    from cotrainctl.plan.spec import TaskSpec
    from cotrainctl.runners.coordinator import Coordinator
    from cotrainctl.runners.local import LocalProfile, LocalRunner
    from cotrainctl.store.db import Store
    from cotrainctl.store.queries import sweep_task_ids
    from cotrainctl.store.writes import record_plan

    store = Store.open(sys.argv[1])
    task = TaskSpec("steps", 1, {"steps": 3, "step_s": 1.0, "fail_attempts": 1}, {}, "flaky")
    sweep_id, _ = record_plan(store, Plan("flaky", [], {task.id: task}))
    with store.session(readonly=True) as session:
        ids = sweep_task_ids(session, sweep_id)
    runner = LocalRunner(LocalProfile(cpus=1, gpus=0))
    try:
        sys.exit(Coordinator(store, runner, ids, retries=1, backoff_s=0.1).run().exit_code)
    finally:
        runner.close()
""")


def test_follow_tails_every_attempt_until_the_task_is_finished(store: Store, store_dir: Path,  # type: ignore[no-untyped-def]
                                                               monkeypatch, capsys) -> None:
    task = TaskSpec("steps", 1, {"steps": 3, "step_s": 1.0, "fail_attempts": 1}, {}, "flaky")
    record_plan(store, Plan("flaky", [], {task.id: task}))
    env = {**os.environ, "COTRAINCTL_PLUGINS": "cotrainctl.testing.kinds", "PYTHONPATH": str(REPO)}
    process = subprocess.Popen([sys.executable, "-c", FLAKY, str(store_dir)], cwd=REPO, env=env,
                               stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        code, out, err = cli(monkeypatch, capsys, "logs", task.id[:10], "--follow",
                             "--store", str(store_dir))
    finally:
        output = process.communicate(timeout=60)[0]
    assert process.returncode == 0, output
    assert code == 0, err
    # the failed first attempt's log, then the second attempt's, in order
    first = out.index(f"task {task.id} (steps) attempt 1")
    failure = out.index("planned failure on attempt 1")
    second = out.index("── attempt 2 ──")
    assert first < failure < second < out.index(f"task {task.id} (steps) attempt 2")
    with store.session(readonly=True) as session:
        assert session.get(TaskModel, task.id).state == TaskState.SUCCEEDED  # type: ignore[union-attr]
    # following a finished task prints its log and returns at once
    code, again, _ = cli(monkeypatch, capsys, "logs", task.id[:10], "--follow", "--tail", "1",
                         "--store", str(store_dir))
    assert code == 0 and again.strip() == out.strip().splitlines()[-1]


def _unchanged(files: dict[str, str]) -> dict[str, str]:
    """The store's files but SQLite's shared-memory index, which a reader rewrites."""
    return {name: sha for name, sha in files.items() if not name.endswith("-shm")}


def test_ctrl_c_stops_following_with_130(store: Store, store_dir: Path, monkeypatch,  # type: ignore[no-untyped-def]
                                         capsys) -> None:
    plan, failed, *_ = _blocked_plan()
    record_plan(store, plan)

    def interrupt(_seconds: float) -> None:
        raise KeyboardInterrupt

    monkeypatch.setattr(status_module.time, "sleep", interrupt)
    code, _, err = cli(monkeypatch, capsys, "logs", failed.id[:10], "--follow", "--store",
                       str(store_dir))
    assert code == 130 and "waiting for the first attempt" in err
    assert "stopped following the log" in err and "Traceback" not in err


# -- cotrainctl results -------------------------------------------------------------------------
def _store_counts(store: Store) -> dict[tuple[str, str], tuple[int, int]]:
    """(eval id, checkpoint) → (successes, trials), counted in the store's trial rows."""
    counts: dict[tuple[str, str], tuple[int, int]] = {}
    with store.session(readonly=True) as session:
        for task, checkpoint, success in session.execute(
                select(TrialModel.task_id, TrialModel.checkpoint, TrialModel.success)):
            wins, n = counts.get((task, checkpoint), (0, 0))
            counts[(task, checkpoint)] = (wins + bool(success), n + 1)
    return counts


def test_csv_rows_equal_the_stores_numbers(store: Store, store_dir: Path, monkeypatch,  # type: ignore[no-untyped-def]
                                           capsys) -> None:
    made = fabricate(store)
    code, out, err = cli(monkeypatch, capsys, "results", "fab", "--store", str(store_dir))
    assert code == 0, err
    rows = list(csv.DictReader(io.StringIO(out)))
    assert len(rows) == 6 * 2  # 6 evaluated policies × checkpoints 100 and 200
    counts = _store_counts(store)
    assert {(r["eval_id"], r["checkpoint"]): (int(r["n_success"]), int(r["n_trials"]))
            for r in rows} == counts
    for row in rows:
        wins, n = int(row["n_success"]), int(row["n_trials"])
        assert float(row["success_rate"]) == pytest.approx(wins / n)
        assert float(row["se"]) == pytest.approx(math.sqrt(wins / n * (1 - wins / n) / n))
        assert row["is_best"] == str(row["checkpoint"] == "200")
        assert (row["preset"], row["steps"], row["eval.trials"]) == ("tiny", "200", "4")
    row = next(r for r in rows if r["policy_id"] == made.trains[(400, "natural")]
               and r["checkpoint"] == "200")
    assert float(row["alpha"]) == pytest.approx(10 / 410) and row["alpha_label"] == "natural"
    assert (row["target_demos"], row["sim_demos"], row["strategy"], row["seed"]) == (
        "10", "400", "vanilla", "0")
    assert (float(row["test_loss"]), float(row["action_mse"])) == (0.25, 0.01)
    early = next(r for r in rows if r["policy_id"] == made.trains[FILMED]
                 and r["checkpoint"] == "100")
    assert (float(early["test_loss"]), float(early["action_mse"])) == (0.5, 0.02)


def test_json_and_parquet_files_hold_the_same_rows(store: Store, store_dir: Path,  # type: ignore[no-untyped-def]
                                                   tmp_path: Path, monkeypatch, capsys) -> None:
    fabricate(store, videos=False)
    target = tmp_path / "fab.json"
    code, _, err = cli(monkeypatch, capsys, "results", "fab", "--format", "json", "-o",
                       str(target), "--store", str(store_dir))
    assert code == 0 and "12 rows" in err
    rows = json.loads(target.read_text())
    assert {(r["eval_id"], r["checkpoint"]): (r["n_success"], r["n_trials"])
            for r in rows} == _store_counts(store)
    pq = pytest.importorskip("pyarrow.parquet")
    parquet = tmp_path / "fab.parquet"
    code, _, err = cli(monkeypatch, capsys, "results", "fab", "--format", "parquet", "-o",
                       str(parquet), "--store", str(store_dir))
    assert code == 0, err
    table = pq.read_table(parquet).to_pylist()
    assert len(table) == len(rows)
    for left, right in zip(rows, table, strict=True):
        assert (left["policy_id"], left["checkpoint"], left["n_success"], left["test_loss"]) == (
            right["policy_id"], right["checkpoint"], right["n_success"], right["test_loss"])
        # the axis mixes "natural" and numbers: stored as text
        assert right["axis.train.alpha"] == str(left["axis.train.alpha"])


def test_parquet_without_pyarrow_exits_2_naming_the_install(store: Store, store_dir: Path,  # type: ignore[no-untyped-def]
                                                            tmp_path: Path, monkeypatch,
                                                            capsys) -> None:
    import builtins

    fabricate(store, videos=False)
    real_import = builtins.__import__

    def no_pyarrow(name: str, *args, **kwargs):  # type: ignore[no-untyped-def]
        if name == "pyarrow" or name.startswith("pyarrow."):
            raise ImportError(f"No module named '{name}'")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_pyarrow)
    target = tmp_path / "fab.parquet"
    code, _, err = cli(monkeypatch, capsys, "results", "fab", "--format", "parquet", "-o",
                       str(target), "--store", str(store_dir))
    assert code == 2 and "pip install pyarrow" in err and "Traceback" not in err
    assert not target.exists()


@pytest.mark.parametrize("args, message", [
    (["fab", "--format", "xlsx"],
     "<command line>: --format must be one of csv, parquet, json, got 'xlsx'"),
    (["nope"], "no sweep named 'nope' in the store; sweeps: fab"),
    (["fab", "--format", "parquet"], "--format parquet writes a binary file; give -o FILE"),
    (["fab", "-o", "missing/out.csv"], "folder missing does not exist"),
])
def test_bad_input_exits_2_and_writes_nothing(store: Store, store_dir: Path, tmp_path: Path,  # type: ignore[no-untyped-def]
                                              monkeypatch, capsys, args: list[str],
                                              message: str) -> None:
    fabricate(store, videos=False)
    monkeypatch.chdir(tmp_path)
    before, here = digest(store_dir), sorted(p.name for p in tmp_path.iterdir())
    code, out, err = cli(monkeypatch, capsys, "results", *args, "--store", str(store_dir))
    assert code == 2 and message in err, err
    assert out == "" and "Traceback" not in err
    assert _unchanged(digest(store_dir)) == _unchanged(before)
    assert sorted(p.name for p in tmp_path.iterdir()) == here
