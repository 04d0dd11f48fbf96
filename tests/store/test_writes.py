"""The store's write API: every write of task state is a function of ``store.writes``."""

from __future__ import annotations

import ast
import sys
from pathlib import Path

from cotrainctl.plan.builder import Plan
from cotrainctl.plan.spec import TaskSpec
from cotrainctl.store.db import Store
from cotrainctl.store.models import EdgeModel, TaskModel, TaskState, TrialModel
from cotrainctl.store.queries import failed_task_ids, task_state, task_summary
from cotrainctl.store.writes import cancel_tasks, record_plan, reset_for_retry

ROOT = Path(__file__).resolve().parents[2] / "cotrainctl"
#: modules outside store/ that may build SQL, and why
SQL_ALLOWED = {
    "testing/conformance/store.py": "the conformance suite inspects the schema",
}
#: what a module outside store/ may import of SQLAlchemy: its exception types
SQLALCHEMY_OUTSIDE_STORE = {"sqlalchemy.exc"}


def sqlalchemy_imports(root: Path) -> list[str]:
    """Every import of SQLAlchemy (its exceptions aside) in a module of ``root`` outside
    ``store/`` and :data:`SQL_ALLOWED`, one ``path:line: module`` each."""
    found = []
    for path in sorted(root.rglob("*.py")):
        rel = path.relative_to(root).as_posix()
        if rel.startswith("store/") or rel in SQL_ALLOWED:
            continue
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and not node.level:
                modules = [node.module or ""]
            elif isinstance(node, ast.Import):
                modules = [alias.name for alias in node.names]
            else:
                continue
            for module in modules:
                if module.split(".")[0] == "sqlalchemy" and module not in SQLALCHEMY_OUTSIDE_STORE:
                    found.append(f"{rel}:{node.lineno}: {module}")
    return found


def test_no_module_outside_the_store_builds_sql() -> None:
    assert sqlalchemy_imports(ROOT) == []


def test_the_sql_check_finds_a_planted_query(tmp_path: Path) -> None:
    (tmp_path / "store").mkdir()
    (tmp_path / "store" / "reads.py").write_text("from sqlalchemy import select\n")
    (tmp_path / "cli.py").write_text("import os\nfrom sqlalchemy.exc import OperationalError\n"
                                     "def f():\n    from sqlalchemy import func, select\n")
    (tmp_path / "web.py").write_text("import sqlalchemy.orm\n")
    assert sqlalchemy_imports(tmp_path) == ["cli.py:4: sqlalchemy", "web.py:1: sqlalchemy.orm"]


def _store(tmp_path: Path) -> tuple[Store, TaskSpec, TaskSpec]:
    store = Store.open(tmp_path / "store")
    policy = TaskSpec("train", 1, {"steps": 1}, {}, "policy")
    other = TaskSpec("eval", 1, {"trials": 1}, {"policy": policy.id}, "eval")
    record_plan(store, Plan("writes", [], {policy.id: policy, other.id: other}))
    return store, policy, other


def test_cancel_then_retry(tmp_path: Path) -> None:
    store, policy, other = _store(tmp_path)
    with store.session() as session:
        assert cancel_tasks(session, [policy.id, other.id]) == 2
    with store.session() as session:
        assert task_state(session, policy.id) == TaskState.CANCELLED
        assert reset_for_retry(session, [policy.id]) == 1
    with store.session(readonly=True) as session:
        assert task_state(session, policy.id) == TaskState.READY
        assert task_state(session, other.id) == TaskState.CANCELLED
        assert failed_task_ids(session) == []
    store.dispose()


def test_record_real_trials_from_the_cli_is_stored_once(tmp_path: Path, monkeypatch,
                                                       capsys) -> None:  # type: ignore[no-untyped-def]
    from cotrainctl.cli.app import build_app
    from cotrainctl.cli.common import handle_errors

    store, policy, _ = _store(tmp_path)
    trials = tmp_path / "trials.csv"
    trials.write_text("trial,success,note\n1,s,\n2,f,slipped\n3,s,\n")
    args = ["cotrainctl", "record", policy.id[:12], "--trials", str(trials), "--store",
            str(tmp_path / "store")]
    for _ in range(2):  # the same file twice: one task, one edge, three trials
        monkeypatch.setattr(sys, "argv", args)
        assert handle_errors(build_app()) == 0
    assert "recorded 3 real trials" in capsys.readouterr().out
    with store.session(readonly=True) as session:
        real = session.query(TaskModel).filter(TaskModel.kind != "train",
                                               TaskModel.kind != "eval").one()
        assert real.state == TaskState.SUCCEEDED
        assert task_summary(session, real.id)["n_trials"] == 3
        edges = session.query(EdgeModel).filter_by(task_id=real.id).all()
        assert [(e.role, e.input_id) for e in edges] == [("policy", policy.id)]
        rows = session.query(TrialModel).filter_by(task_id=real.id).order_by(TrialModel.trial)
        assert [(r.trial, r.success, r.real) for r in rows] == [(1, True, True), (2, False, True),
                                                                 (3, True, True)]
    store.dispose()


def test_record_for_a_task_that_is_no_policy_changes_nothing(tmp_path: Path, monkeypatch,
                                                            capsys) -> None:  # type: ignore[no-untyped-def]
    from cotrainctl.cli.app import build_app
    from cotrainctl.cli.common import handle_errors

    store, _, other = _store(tmp_path)
    trials = tmp_path / "trials.csv"
    trials.write_text("trial,success\n1,s\n")
    monkeypatch.setattr(sys, "argv", ["cotrainctl", "record", other.id[:12], "--trials",
                                      str(trials), "--store", str(tmp_path / "store")])
    assert handle_errors(build_app()) == 2
    assert "is a eval task" in capsys.readouterr().err
    with store.session(readonly=True) as session:
        assert session.query(TaskModel).count() == 2
    store.dispose()
