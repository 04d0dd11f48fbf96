"""The store conformance suite: every database the store supports (SQLite, PostgreSQL) must pass.

Each check takes a :class:`StoreFactory` that hands out fresh, empty stores of one database
(:class:`StoreTarget`: the ``--store`` location, its ``--artifacts`` folder) and uses the
test-only kinds of :mod:`cotrainctl.testing.kinds`. A database's test module parametrizes over
``CHECKS``::

    import pytest
    from cotrainctl.testing.conformance.store import CHECKS, StoreTarget

    @pytest.mark.parametrize("check", CHECKS, ids=lambda c: c.__name__)
    def test_my_database(check, tmp_path):
        check(lambda: StoreTarget(my_new_database_url(), tmp_path / "files", tmp_path / "files",
                                  needs_artifacts=True))

The checks start coordinators and the CLI as child processes with this process's environment
(plus :func:`~cotrainctl.testing.kinds.plugins_env`). Run as a module, this file is such a
coordinator over a small sweep (``main`` below), so that two coordinators can share one store
from two processes::

    python -m cotrainctl.testing.conformance.store STORE ARTIFACTS|- N_TASKS STEPS STEP_S
"""

from __future__ import annotations

import re
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

from sqlalchemy import func, inspect, select, text

from cotrainctl.errors import StoreError, UsageError
from cotrainctl.plan.builder import Cell, Plan
from cotrainctl.plan.spec import TaskSpec
from cotrainctl.runners.base import Handle, Phase, WorkState
from cotrainctl.runners.coordinator import ActiveTask, Coordinator
from cotrainctl.runners.local import LocalProfile, LocalRunner
from cotrainctl.store.db import ARTIFACTS_SETTING, Store, StoreLocation
from cotrainctl.store.events import upsert_metrics, upsert_trials
from cotrainctl.store.models import (
    AttemptModel,
    MetricModel,
    SettingModel,
    SweepModel,
    TaskModel,
    TaskState,
    TrialModel,
)
from cotrainctl.store.queries import sweep_task_ids
from cotrainctl.store.writes import record_plan
from cotrainctl.tasks.base import Resources
from cotrainctl.testing.kinds import plugins_env, use_test_kinds

use_test_kinds()

HEAD = "0003"


@dataclass(frozen=True)
class StoreTarget:
    """One fresh store: what ``--store`` and ``--artifacts`` say, and where its files go."""

    location: str
    artifacts: Path | None  # None: a folder store (its files live in its own folder)
    root: Path  # the folder its artifacts, work folders, logs and reports must land in
    #: whether opening it without --artifacts before it recorded a folder is refused (a
    #: database server; a SQLite file URL falls back to the file's folder)
    needs_artifacts: bool = False

    @property
    def is_url(self) -> bool:
        return self.artifacts is not None

    def open(self, **kwargs: object) -> Store:
        return Store.open(StoreLocation(self.location, self.artifacts), **kwargs)  # type: ignore[arg-type]

    def cli_args(self) -> list[str]:
        args = ["--store", self.location]
        return args + (["--artifacts", str(self.artifacts)] if self.artifacts else [])


class StoreFactory(Protocol):
    def __call__(self) -> StoreTarget: ...


# -- helpers ---------------------------------------------------------------------------------------
def leaves_plan(n_tasks: int, steps: int, step_s: float, name: str = "conformance") -> Plan:
    """N independent ``steps`` tasks feeding one final task (one cell)."""
    leaves = [TaskSpec("steps", 1, {"steps": steps, "step_s": step_s, "tag": f"leaf{i}"}, {},
                       f"leaf {i}") for i in range(n_tasks)]
    final = TaskSpec("steps", 1, {"steps": 1, "step_s": 0.0, "tag": "final"},
                     {f"in{i}": leaf.id for i, leaf in enumerate(leaves)}, "final")
    return Plan(name, [Cell(0, None, {"final": final.id})], {t.id: t for t in [*leaves, final]})


def noop_plan(n_tasks: int, name: str = "race") -> Plan:
    tasks = [TaskSpec("noop", 1, {"index": i}, {}, f"noop {i}") for i in range(n_tasks)]
    return Plan(name, [], {t.id: t for t in tasks})


@contextmanager
def _raises(kind: type[BaseException], match: str | None = None) -> Iterator[list[BaseException]]:
    """Expect ``kind`` (its message matching the regular expression ``match``); the list the
    block gets holds the exception afterwards. Like ``pytest.raises``, without needing pytest."""
    caught: list[BaseException] = []
    try:
        yield caught
    except kind as exc:
        if match is not None and not re.search(match, str(exc)):
            raise AssertionError(f"{kind.__name__} raised, but {str(exc)!r} does not match "
                                 f"{match!r}") from exc
        caught.append(exc)
        return
    raise AssertionError(f"{kind.__name__} was not raised")


def _table_names(store: Store) -> set[str]:
    with store.engine.connect() as conn:
        return set(inspect(conn).get_table_names())


def _coordinator_proc(target: StoreTarget, n: int, steps: int, step_s: float,
                      ) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-m", __name__, target.location,
         str(target.artifacts) if target.artifacts else "-", str(n), str(steps), str(step_s)],
        cwd=target.root.parent, env=plugins_env(), stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT, text=True)


def _cli(cwd: Path, *args: str) -> tuple[int, str, str]:
    """``cotrainctl ARGS`` in a fresh process in ``cwd`` (its own console, its own exit code)."""
    env = {**plugins_env(), "COLUMNS": "200"}
    proc = subprocess.run([sys.executable, "-m", "cotrainctl.cli.app", *args], cwd=cwd,
                          env=env, capture_output=True, text=True, timeout=120)
    return proc.returncode, proc.stdout, proc.stderr


# -- checks ----------------------------------------------------------------------------------------
def check_create_and_reopen(make: StoreFactory) -> None:
    """A new store gets the newest schema and its folder; reopening finds both again."""
    target = make()
    store = target.open()
    try:
        assert store.current_revision() == HEAD
        assert store.layout.root.resolve() == target.root.resolve()
        with store.session(readonly=True) as session:
            recorded = session.get(SettingModel, ARTIFACTS_SETTING)
        if target.is_url:
            assert recorded is not None and Path(recorded.value) == target.root.resolve()
        else:  # a folder store is its own folder: nothing to record
            assert recorded is None
    finally:
        store.dispose()
    again = Store.open(target.location)  # no --artifacts: a URL store reads what it recorded
    try:
        assert again.layout.root.resolve() == target.root.resolve()
    finally:
        again.dispose()


def check_artifacts_option_is_checked(make: StoreFactory) -> None:
    """A URL store without a folder is refused untouched; a contradicting folder is an error."""
    target = make()
    if target.needs_artifacts:
        with _raises(UsageError, match="--artifacts DIR") as refused:
            Store.open(target.location)
        assert "<command line>: --store" in str(refused[0])
        bare = Store(target.location, check=False)
        try:
            assert _table_names(bare) == set()  # refused before the schema was created
        finally:
            bare.dispose()
    target.open().dispose()
    other = target.root.parent / "elsewhere"
    with _raises(UsageError) as contradicted:
        Store.open(target.location, artifacts=other)
    message = str(contradicted[0])
    assert str(other) in message and str(target.root.resolve()) in message
    assert not other.exists()
    if target.is_url:  # the recorded folder is the one given at creation
        assert Store.open(target.location, artifacts=target.root).layout.root == \
            target.root.resolve()


def check_upgrade_from_0001(make: StoreFactory) -> None:
    """A store made at 0001 is refused until upgraded; the upgrade keeps its rows."""
    target = make()
    old = target.open(check=False)
    try:
        old.upgrade("0001")
        assert old.current_revision() == "0001"
        with old.engine.begin() as conn:
            conn.execute(text(
                "INSERT INTO sweeps (name, recipe_path, recipe_text, recipe_hash, overrides, "
                "retries, retry_backoff_s, created_at, updated_at) VALUES ('old', '', '', '', "
                "'[]', 2, 5.0, 1.0, 1.0)"))
            conn.execute(text(
                "INSERT INTO tasks (id, kind, version, params, label, state, attempts, "
                "retry_after, lease_expires, events_offset, created_at, updated_at) VALUES "
                "('t0001', 'noop', 1, '{\"index\": 1}', 'old', 'succeeded', 1, 0.0, 0.0, 0, 1.0, "
                "1.0)"))
    finally:
        old.dispose()
    with _raises(StoreError, match="cotrainctl store upgrade"):
        target.open()
    upgrading = target.open(check=False)
    try:
        upgrading.upgrade()
        assert upgrading.current_revision() == HEAD
    finally:
        upgrading.dispose()
    store = target.open()
    try:
        with store.session(readonly=True) as session:
            task = session.get(TaskModel, "t0001")
            assert task is not None and task.params == {"index": 1}
            # 0002 keeps the old counter as the retry budget's count, epochs start at 0
            assert (task.lease_epoch, task.failures, task.attempts) == (0, 1, 1)
            sweep = session.scalar(select(SweepModel).where(SweepModel.name == "old"))
            assert sweep is not None and (sweep.tags, sweep.note) == ([], "")
        assert store.layout.root.resolve() == target.root.resolve()
    finally:
        store.dispose()


def check_upserts_store_each_key_once(make: StoreFactory) -> None:
    """Metrics and trials re-reported by a resumed task replace the earlier rows."""
    target = make()
    store = target.open()
    try:
        plan = noop_plan(1, "upserts")
        record_plan(store, plan)
        task_id = next(iter(plan.tasks))
        with store.session() as session:
            upsert_metrics(session, task_id, {("loss", 1): 1.0, ("loss", 2): 0.5})
            upsert_trials(session, task_id, [{"trial": 0, "success": False, "seed": 1}])
        with store.session() as session:
            upsert_metrics(session, task_id, {("loss", 2): 0.25, ("loss", 3): 0.125})
            upsert_trials(session, task_id, [{"trial": 0, "success": True, "seed": 2},
                                             {"trial": 1, "success": False}])
        with store.session(readonly=True) as session:
            metrics = session.execute(select(MetricModel.step, MetricModel.value)
                                      .order_by(MetricModel.step)).all()
            trials = session.execute(select(TrialModel.trial, TrialModel.success,
                                            TrialModel.data).order_by(TrialModel.trial)).all()
        assert [tuple(m) for m in metrics] == [(1, 1.0), (2, 0.25), (3, 0.125)]
        assert [tuple(t) for t in trials] == [(0, True, {"seed": 2}), (1, False, {})]
    finally:
        store.dispose()


def check_claim_race(make: StoreFactory) -> None:
    """Two coordinators claiming the same tasks at once: each task is claimed exactly once."""
    target = make()
    setup = target.open()
    plan = noop_plan(24)
    sweep_id, _ = record_plan(setup, plan)
    with setup.session(readonly=True) as session:
        ids = sweep_task_ids(session, sweep_id)
    setup.dispose()
    stores = [target.open() for _ in range(2)]
    runners = [LocalRunner(LocalProfile(cpus=1, gpus=0)) for _ in range(2)]
    coordinators = [Coordinator(s, r, ids) for s, r in zip(stores, runners, strict=True)]
    won: list[list[str]] = [[], []]
    barrier = threading.Barrier(2)
    errors: list[BaseException] = []

    def claim(index: int) -> None:
        try:
            coordinator = coordinators[index]
            coordinator._load()
            now = time.time()
            picks = [(coordinator.tasks[t], Resources()) for t in ids]
            barrier.wait()
            for start in range(0, len(picks), 4):  # small transactions interleave more
                with coordinator.store.session() as session:
                    claimed = coordinator._claim(session, picks[start:start + 4], now)
                won[index].extend(c.task.id for c in claimed)
        except BaseException as exc:  # surfaced below
            errors.append(exc)

    threads = [threading.Thread(target=claim, args=(i,)) for i in range(2)]
    try:
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join(60)
        assert not errors, errors
        assert sorted(won[0] + won[1]) == sorted(ids)  # every task once, none twice
        with stores[0].session(readonly=True) as session:
            rows = session.execute(select(TaskModel.id, TaskModel.lease_owner,
                                          TaskModel.lease_epoch, TaskModel.attempts)).all()
            attempts = session.execute(select(AttemptModel.task_id, AttemptModel.coordinator,
                                              AttemptModel.epoch)).all()
        owners = {c.owner: w for c, w in zip(coordinators, won, strict=True)}
        for task_id, owner, epoch, count in rows:
            assert (epoch, count) == (1, 1)
            assert task_id in owners[owner]
        assert sorted(a.task_id for a in attempts) == sorted(ids)
        assert all(a.coordinator == next(o for o, w in owners.items() if a.task_id in w)
                   and a.epoch == 1 for a in attempts)
    finally:
        for runner in runners:
            runner.close()
        for store in stores:
            store.dispose()


def check_fencing_rejects_the_loser(make: StoreFactory) -> None:
    """A lease taken over after it expired: the old holder's renewal and end write nothing."""
    target = make()
    setup = target.open()
    plan = noop_plan(1, "fence")
    sweep_id, _ = record_plan(setup, plan)
    with setup.session(readonly=True) as session:
        ids = sweep_task_ids(session, sweep_id)
    setup.dispose()
    task_id = ids[0]
    stores = [target.open() for _ in range(2)]
    runners = [LocalRunner(LocalProfile(cpus=1, gpus=0)) for _ in range(2)]
    try:
        first = Coordinator(stores[0], runners[0], ids, lease_s=0.2)
        second = Coordinator(stores[1], runners[1], ids, lease_s=60.0)
        first._load()
        now = time.time()
        with first.store.session() as session:
            [claim] = first._claim(session, [(first.tasks[task_id], Resources())], now)
        first.active[task_id] = ActiveTask(Handle(task_id, 1, "", {}), Resources(), now,
                                           "", claim.attempt_id, claim.task.epoch)
        time.sleep(0.3)  # the first lease expires in the store
        second._load()
        assert second._claimable(second.tasks[task_id], time.time())
        with second.store.session() as session:
            [taken] = second._claim(session, [(second.tasks[task_id], Resources())],
                                    time.time())
        assert taken.task.epoch == 2
        first._renew(time.time())  # renewal matches nothing: the lease is lost
        assert task_id not in first.active
        assert any("lost the lease" in note for note in first.events)
        with first.store.session() as session:  # a late end of the loser writes nothing
            first.active[task_id] = ActiveTask(Handle(task_id, 1, "", {}), Resources(), now,
                                               "", claim.attempt_id, 1)
            assert not first._end_attempt(session, task_id, WorkState(Phase.SUCCEEDED, 0),
                                          TaskState.SUCCEEDED)
        with stores[1].session(readonly=True) as session:
            row = session.get(TaskModel, task_id)
            assert row is not None
            assert (row.state, row.lease_owner, row.lease_epoch) == (
                TaskState.RUNNING, second.owner, 2)
            ended = dict(session.execute(select(AttemptModel.epoch, AttemptModel.state)).all())
        assert ended == {1: TaskState.INTERRUPTED, 2: TaskState.RUNNING}
    finally:
        for runner in runners:
            runner.close()
        for store in stores:
            store.dispose()


def check_two_coordinators_one_sweep(make: StoreFactory) -> None:
    """Two coordinator processes share one sweep: all done, each task once; status and report."""
    target = make()
    target.open().dispose()  # create the schema once, before the race
    n, steps, step_s = 6, 4, 0.03
    procs = [_coordinator_proc(target, n, steps, step_s) for _ in range(2)]
    outputs = [p.communicate(timeout=240)[0] for p in procs]
    assert all(p.returncode == 0 for p in procs), "\n".join(outputs)
    store = Store.open(target.location)  # a URL store finds its folder on its own now
    plan = leaves_plan(n, steps, step_s)
    try:
        with store.session(readonly=True) as session:
            rows = session.execute(select(TaskModel.id, TaskModel.state)).all()
            assert {state for _, state in rows} == {TaskState.SUCCEEDED}
            assert len(rows) == n + 1
            for task_id, _ in rows:
                spans = sorted(session.execute(
                    select(AttemptModel.started_at, AttemptModel.ended_at, AttemptModel.state)
                    .where(AttemptModel.task_id == task_id)).all())
                assert [s.state for s in spans].count(TaskState.SUCCEEDED) == 1
                assert all(b[0] >= a[1] for a, b in zip(spans, spans[1:], strict=False))
            coordinators = set(session.scalars(select(AttemptModel.coordinator)))
            metrics = session.scalar(select(func.count()).select_from(MetricModel))
        assert metrics == n * steps + 1  # one per step, stored once
        # which coordinator claims how many tasks depends on how the two processes are
        # scheduled: on a loaded machine one may start after the other has done everything,
        # so only the recorded owners are checked, not that both did work
        assert 1 <= len(coordinators) <= 2, outputs
        final = next(t for t in plan.tasks.values() if t.label == "final")
        out = store.layout.artifact_dir("steps", final.id) / "out.json"
        assert out.is_file() and out.resolve().is_relative_to(target.root.resolve())
    finally:
        store.dispose()
    code, out, err = _cli(target.root.parent, "status", "conformance", *target.cli_args())
    assert code == 0, err
    assert "succeeded" in out and str(n + 1) in out
    code, out, err = _cli(target.root.parent, "report", "conformance", "--format", "md",
                          "--store", target.location)
    assert code == 0, err
    report = target.root / "reports" / "conformance" / "report.md"  # in the store's folder
    assert report.is_file() and "conformance" in report.read_text(), err


CHECKS: list[Callable[[StoreFactory], None]] = [
    check_create_and_reopen,
    check_artifacts_option_is_checked,
    check_upgrade_from_0001,
    check_upserts_store_each_key_once,
    check_claim_race,
    check_fencing_rejects_the_loser,
    check_two_coordinators_one_sweep,
]


# -- a coordinator process -------------------------------------------------------------------------
def main(argv: list[str]) -> int:
    """``STORE ARTIFACTS|- N STEPS STEP_S``: record the leaves plan and run it; exit code."""
    import signal

    signal.signal(signal.SIGINT, signal.default_int_handler)
    location, artifacts = argv[0], None if argv[1] == "-" else argv[1]
    n, steps, step_s = int(argv[2]), int(argv[3]), float(argv[4])
    store = Store.open(StoreLocation(location, artifacts))
    sweep_id, _ = record_plan(store, leaves_plan(n, steps, step_s))
    with store.session(readonly=True) as session:
        ids = sweep_task_ids(session, sweep_id)
    runner = LocalRunner(LocalProfile(cpus=2, gpus=0))
    try:
        outcome = Coordinator(store, runner, ids, retries=2, backoff_s=0.1).run()
    finally:
        runner.close()
        store.dispose()
    print(outcome.counts, flush=True)
    return outcome.exit_code


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
