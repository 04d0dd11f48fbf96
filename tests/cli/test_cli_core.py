"""The command line: exit codes, error text, and that bad input leaves the store untouched."""

from __future__ import annotations

import hashlib
import json
import sys
from pathlib import Path

import pytest

from cotrainctl.testing.cli import run_cli as cli

RECIPE = """\
name: cli-test
policy: {preset: tiny}
train: {steps: 10}
datasets:
  target: {demos: [5, 10], shard_size: 5}
  sim: {env: sim, demos: 20, shard_size: 10}
sweep:
  alpha: [natural, 0.5, 1]
"""


def digest(folder: Path) -> dict[str, str]:
    if not folder.exists():
        return {}
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.fixture
def recipe(tmp_path: Path) -> Path:
    path = tmp_path / "r.yaml"
    path.write_text(RECIPE)
    return path


def test_validate_ok(monkeypatch, capsys, recipe: Path) -> None:  # type: ignore[no-untyped-def]
    code, out, _ = cli(monkeypatch, capsys, "validate", str(recipe), "--json")
    assert code == 0
    summary = json.loads(out)
    assert summary["cells"] == 6 and summary["tasks"]["train"] == 6


def test_dry_run_prints_graph_and_writes_nothing(monkeypatch, capsys, recipe: Path,  # type: ignore[no-untyped-def]
                                                 tmp_path: Path) -> None:
    store = tmp_path / "store"
    code, out, _ = cli(monkeypatch, capsys, "run", str(recipe), "--dry-run", "--store", str(store))
    assert code == 0
    assert "sweep cli-test: 6 cells" in out and "task graph" in out
    assert "prefixes of one generation" in out
    assert not store.exists()


@pytest.mark.parametrize("variable, value, message", [
    ("COTRAINCTL_MALLOC", "jemalloc",
     "$COTRAINCTL_MALLOC must be one of retain, system; got 'jemalloc'"),
    ("COTRAINCTL_TUNING", "fast",
     "$COTRAINCTL_TUNING must be one of measure, defaults, off; got 'fast'"),
])
def test_a_bad_environment_setting_is_exit_2_before_the_store_is_made(  # type: ignore[no-untyped-def]
        monkeypatch, capsys, recipe: Path, tmp_path: Path, variable: str, value: str,
        message: str) -> None:
    store = tmp_path / "store"
    monkeypatch.setenv(variable, value)
    code, _, err = cli(monkeypatch, capsys, "run", str(recipe), "--store", str(store))
    assert code == 2 and message in err
    assert "Traceback" not in err and not store.exists()


@pytest.mark.parametrize("change, message", [
    ("train: {steps: 10}", "train.steps: must be greater than 0, got -1"),
    ("policy: {preset: tiny}", "policy.preset: must be 'tiny', 'small' or 'paper', got 'big'"),
])
def test_bad_recipe_exit_2_store_unchanged(monkeypatch, capsys, tmp_path: Path, change: str,  # type: ignore[no-untyped-def]
                                           message: str) -> None:
    store = tmp_path / "store"
    good = tmp_path / "good.yaml"
    good.write_text(RECIPE.replace("name: cli-test", "name: first"))
    assert cli(monkeypatch, capsys, "run", str(good), "--dry-run")[0] == 0
    from cotrainctl.store.db import Store

    Store.open(store).dispose()
    before = digest(store)
    bad = tmp_path / "bad.yaml"
    broken = change.replace("10", "-1") if "steps" in change else change.replace("tiny", "big")
    bad.write_text(RECIPE.replace(change, broken))
    code, _, err = cli(monkeypatch, capsys, "run", str(bad), "--store", str(store))
    assert code == 2
    assert f"{bad}:" in err and message in err
    assert digest(store) == before


def test_unknown_sweep_and_task(monkeypatch, capsys, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    store = str(tmp_path / "store")
    assert cli(monkeypatch, capsys, "store", "init", "--store", store)[0] == 0
    code, _, err = cli(monkeypatch, capsys, "status", "nope", "--store", store)
    assert code == 2 and "no sweep named 'nope'" in err
    code, _, err = cli(monkeypatch, capsys, "logs", "abcdef", "--store", store)
    assert code == 2 and "no task with id starting 'abcdef'" in err
    code, _, err = cli(monkeypatch, capsys, "status", "--state", "weird", "--store", store)
    assert code == 2 and "--state must be one of" in err


def test_missing_recipe_file(monkeypatch, capsys, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    code, _, err = cli(monkeypatch, capsys, "validate", str(tmp_path / "none.yaml"))
    assert code == 2 and "no such recipe file" in err


def test_schema_writes_json_schema_and_reference(monkeypatch, capsys, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    schema, docs = tmp_path / "s.json", tmp_path / "ref.md"
    code, _, _ = cli(monkeypatch, capsys, "schema", "-o", str(schema), "--docs", str(docs))
    assert code == 0
    data = json.loads(schema.read_text())
    assert "datasets" in data["properties"] and "datasets" in data["required"]
    text = docs.read_text()
    assert "## `train`" in text and "| `steps` |" in text


def test_docs_reference_is_current() -> None:
    from cotrainctl.recipe.schema import recipe_reference_markdown

    path = Path(__file__).resolve().parents[2] / "docs" / "recipe-reference.md"
    assert path.read_text() == recipe_reference_markdown(), (
        "docs/recipe-reference.md is stale: run cotrainctl schema --docs docs/recipe-reference.md")


def test_exit_code_of_a_command_is_returned(monkeypatch, capsys, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    import typer

    from cotrainctl.cli.common import handle_errors

    app = typer.Typer()

    @app.command()
    def interrupted() -> None:
        raise typer.Exit(130)

    @app.command()
    def other() -> None:
        pass

    monkeypatch.setattr(sys, "argv", ["x", "interrupted"])
    assert handle_errors(app) == 130


def test_status_says_what_each_running_task_is(monkeypatch, capsys, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    import time

    from cotrainctl.plan.builder import build_plan
    from cotrainctl.recipe.grid import expand
    from cotrainctl.recipe.loader import load_recipe_text
    from cotrainctl.store.db import Store
    from cotrainctl.store.models import AttemptModel, TaskModel, TaskState
    from cotrainctl.store.writes import record_plan

    store = Store.open(tmp_path / "store")
    loaded = load_recipe_text(RECIPE, "r.yaml")
    plan = build_plan(loaded.recipe, expand(loaded.recipe, loaded.source))
    record_plan(store, plan, recipe_text=RECIPE)
    train = next(t for t in plan.tasks.values() if t.kind == "train")
    now = time.time()
    with store.session() as session:
        session.query(TaskModel).filter(TaskModel.id == train.id).update(
            {"state": TaskState.RUNNING}, synchronize_session=False)
        session.add(AttemptModel(task_id=train.id, number=1, runner="local", external_id="4242",
                                 started_at=now - 65, heartbeat_at=now - 1,
                                 progress={"done": 120, "total": 800, "info": {"loss": 0.05}}))
    store.dispose()
    code, out, _ = cli(monkeypatch, capsys, "status", "cli-test", "--store",
                       str(tmp_path / "store"))
    assert code == 0
    running = out[out.index("running"):]
    assert train.id[:9] in running and "120/800" in running and "4242" in running
    # the task's label (kind, strategy, α, data sizes), not only its id
    assert train.label.split()[1] in running and "α=" in running, running
