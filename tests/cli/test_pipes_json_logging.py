"""Fitting a lab's tools: output through pipes, ``--json`` everywhere a script reads, stdlib
logging, and Tab completion of values (sweep names, task ids, recipe files and fields)."""

from __future__ import annotations

import json
import logging
import os
import subprocess
import sys
from pathlib import Path

import pytest

from cotrainctl.plan.builder import Cell, Plan
from cotrainctl.plan.spec import TaskSpec
from cotrainctl.store.db import Store
from cotrainctl.store.writes import record_plan
from tests.cli.test_cli_core import RECIPE, cli

REPO = Path(__file__).resolve().parents[2]
#: a sweep name wider than a table fits in 80 columns, with an α label in it
LONG_NAME = "vanilla-cotraining-with-a-long-descriptive-sweep-name-alpha-0.001-and-more"


def _program() -> list[str]:
    script = Path(sys.executable).with_name("cotrainctl")
    return [str(script)] if script.exists() else [sys.executable, "-m", "cotrainctl.cli.app"]


def _env(**extra: str) -> dict[str, str]:
    env = {key: value for key, value in os.environ.items()
           if key not in ("COLUMNS", "LINES", "COTRAINCTL_LOG_LEVEL", "FORCE_COLOR",
                          "TTY_COMPATIBLE")}
    return {**env, "COTRAINCTL_PLUGINS": "cotrainctl.testing.kinds",
            "PYTHONPATH": str(REPO), **extra}


def run_cli(*args: str, cwd: Path = REPO, **env: str) -> subprocess.CompletedProcess[str]:
    """``cotrainctl ARGS`` in a process of its own, stdout and stderr through pipes."""
    return subprocess.run([*_program(), *args], cwd=cwd, env=_env(**env), text=True,
                          capture_output=True, timeout=300)  # pipes, not a terminal


def _sweep(store: Store, name: str, tag: str) -> TaskSpec:
    task = TaskSpec("steps", 1, {"steps": 1, "tag": tag}, {}, f"the {tag} task")
    record_plan(store, Plan(name, [Cell(0, None, {"t": task.id})], {task.id: task}))
    return task


@pytest.fixture
def two_sweeps(store: Store, store_dir: Path) -> tuple[Path, TaskSpec, TaskSpec]:
    long_task = _sweep(store, LONG_NAME, "long")
    short_task = _sweep(store, "short", "short")
    return store_dir, long_task, short_task


# -- tables off a terminal ----------------------------------------------------------------------
@pytest.mark.parametrize("columns", [None, "40"])
def test_tables_through_a_pipe_keep_every_cell_whole(two_sweeps, columns) -> None:  # type: ignore[no-untyped-def]
    store_dir, _, _ = two_sweeps
    extra = {"COLUMNS": columns} if columns else {}
    done = run_cli("store", "du", "--store", str(store_dir), **extra)
    assert done.returncode == 0, done.stderr
    row = next(line for line in done.stdout.splitlines() if LONG_NAME in line)
    assert "…" not in done.stdout
    # the row is one line: the name and its numbers side by side
    assert row.rstrip().endswith("│") and row.count("│") == 9


def test_status_through_a_pipe_keeps_labels_whole(two_sweeps) -> None:  # type: ignore[no-untyped-def]
    store_dir, _, _ = two_sweeps
    done = run_cli("status", LONG_NAME, "--store", str(store_dir), COLUMNS="30")
    assert done.returncode == 0, done.stderr
    assert f"sweep {LONG_NAME}" in done.stdout and "…" not in done.stdout
    assert any(line.startswith("│ steps") and line.rstrip().endswith("│")
               for line in done.stdout.splitlines())


# -- a reader that stops early ------------------------------------------------------------------
def _closed_pipe_run(*args: str, cwd: Path = REPO) -> tuple[int, str]:
    """Run with stdout a pipe whose reader is already gone: every write fails (EPIPE)."""
    read, write = os.pipe()
    os.close(read)
    try:
        process = subprocess.Popen([*_program(), *args], cwd=cwd, env=_env(), text=True,
                                   stdout=write, stderr=subprocess.PIPE)
    finally:
        os.close(write)
    _, stderr = process.communicate(timeout=300)
    return process.returncode, stderr


@pytest.mark.parametrize("args", [
    ["--help"],  # typer's own console
    ["schema"],  # plain echo of a large document
    ["status", "--store", "{store}"],  # rich tables
    ["status", "--json", "--store", "{store}"],  # --json
])
def test_a_closed_pipe_exits_0_quietly(two_sweeps, args: list[str]) -> None:  # type: ignore[no-untyped-def]
    store_dir, _, _ = two_sweeps
    code, stderr = _closed_pipe_run(*[a.replace("{store}", str(store_dir)) for a in args])
    assert code == 0, stderr
    assert stderr == ""


def test_help_into_head_exits_0_with_nothing_on_stderr() -> None:
    command = " ".join(f"'{part}'" for part in _program()) + " --help | head -1"
    done = subprocess.run(["bash", "-o", "pipefail", "-c", command], cwd=REPO, env=_env(),
                          text=True, capture_output=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert done.stderr == ""


# -- --json -------------------------------------------------------------------------------------
def test_cost_json(monkeypatch, capsys, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    recipe = tmp_path / "r.yaml"
    recipe.write_text(RECIPE)
    code, out, _ = cli(monkeypatch, capsys, "cost", str(recipe), "--json",
                       "--store", str(tmp_path / "none"))
    assert code == 0
    document = json.loads(out)
    assert set(document) == {"remaining", "cpu_hours", "gpu_hours", "wall_s", "capacity",
                             "source", "rows"}
    assert set(document["capacity"]) == {"cpus", "gpus"}
    assert {row["kind"] for row in document["rows"]} >= {"train", "eval"}
    assert set(document["rows"][0]) == {"kind", "remaining", "done", "median_s", "measured",
                                        "cpu_hours", "gpu_hours"}
    assert document["remaining"] == sum(row["remaining"] for row in document["rows"])
    assert not (tmp_path / "none").exists()


def test_verify_json(monkeypatch, capsys, two_sweeps) -> None:  # type: ignore[no-untyped-def]
    store_dir, _, _ = two_sweeps
    code, out, _ = cli(monkeypatch, capsys, "verify", "--json", "--store", str(store_dir))
    assert code == 0
    assert json.loads(out) == {"sweep": None, "checked": 0, "corrupt": []}


def test_store_info_json(monkeypatch, capsys, two_sweeps) -> None:  # type: ignore[no-untyped-def]
    store_dir, _, _ = two_sweeps
    code, out, _ = cli(monkeypatch, capsys, "store", "info", "--json", "--store", str(store_dir))
    assert code == 0
    document = json.loads(out)
    assert set(document) == {"database", "schema", "read_only", "artifacts", "work", "logs",
                             "reports"}
    assert document["read_only"] is None
    assert Path(document["artifacts"]) == (store_dir / "artifacts").resolve()


def test_store_gc_json_is_a_dry_run(monkeypatch, capsys, two_sweeps) -> None:  # type: ignore[no-untyped-def]
    store_dir, _, _ = two_sweeps
    code, out, _ = cli(monkeypatch, capsys, "store", "gc", "--json", "--store", str(store_dir))
    assert code == 0
    document = json.loads(out)
    assert set(document) == {"dry_run", "bytes", "reasons", "prunes", "notes"}
    assert document["dry_run"] is True and document["bytes"] == 0


def test_status_and_du_json_are_plain_documents(two_sweeps) -> None:  # type: ignore[no-untyped-def]
    store_dir, _, _ = two_sweeps
    status = run_cli("status", "--json", "--store", str(store_dir))
    assert status.returncode == 0, status.stderr
    sweeps = json.loads(status.stdout)
    assert {s["name"] for s in sweeps} == {LONG_NAME, "short"}
    assert set(sweeps[0]) >= {"name", "counts", "totals", "running", "failed", "tags", "note"}
    du = run_cli("store", "du", "--json", "--store", str(store_dir))
    assert du.returncode == 0, du.stderr
    assert set(json.loads(du.stdout)) == {"totals", "by_kind", "sweeps"}
    assert "\x1b[" not in status.stdout + du.stdout  # no colour codes off a terminal


def test_run_dry_run_json_shows_cells_tasks_and_forecast(monkeypatch, capsys,  # type: ignore[no-untyped-def]
                                                         tmp_path: Path) -> None:
    code, out, _ = cli(monkeypatch, capsys, "run", str(REPO / "recipes" / "quickstart.yaml"),
                       "--dry-run", "--json", "--store", str(tmp_path / "none"))
    assert code == 0
    document = json.loads(out)  # nothing else on stdout
    assert set(document) == {"name", "cells", "tasks", "forecast"}
    assert document["name"] == "quickstart" and len(document["cells"]) == 14
    assert [cell["cell"] for cell in document["cells"]] == list(range(14))
    assert set(document["cells"][0]) >= {"target_demos", "sim_demos", "alpha", "alpha_label",
                                         "strategy", "seed", "axes"}
    assert set(document["tasks"]) >= {"train", "eval"} and document["tasks"]["train"] == 14
    forecast = document["forecast"]
    assert set(forecast) == {"remaining", "cpu_hours", "gpu_hours", "wall_s", "capacity",
                             "source", "rows"}
    assert {row["kind"]: row["remaining"] for row in forecast["rows"]} == document["tasks"]
    assert not (tmp_path / "none").exists()
    code, plain, _ = cli(monkeypatch, capsys, "run", str(REPO / "recipes" / "quickstart.yaml"),
                         "--dry-run", "--store", str(tmp_path / "none"))
    assert code == 0 and "task graph" in plain and "cost forecast" in plain  # unchanged
    code, _, err = cli(monkeypatch, capsys, "run", str(REPO / "recipes" / "quickstart.yaml"),
                       "--json", "--store", str(tmp_path / "none"))
    assert code == 2 and "--json goes with --dry-run" in err
    assert not (tmp_path / "none").exists()


def test_report_json_has_the_headline_tables_and_the_files(monkeypatch, capsys,  # type: ignore[no-untyped-def]
                                                          store: Store, tmp_path: Path) -> None:
    from tests.report.fabricate import fabricate

    fabricate(store, videos=False)
    folder = tmp_path / "report"
    code, out, _ = cli(monkeypatch, capsys, "report", "fab", "--json", "--format", "md,csv",
                       "-o", str(folder), "--store", str(store.layout.root))
    assert code == 0
    document = json.loads(out)  # nothing else on stdout
    assert set(document) == {"sweep", "compare", "folder", "tables", "files", "missing"}
    assert document["sweep"] == "fab" and document["compare"] is None
    assert document["folder"] == str(folder)
    assert document["tables"]
    for table in document["tables"]:
        assert set(table) == {"title", "columns", "rows", "notes"}
        assert table["columns"] and all(isinstance(c, str) for c in table["columns"])
        assert all(len(row) == len(table["columns"]) for row in table["rows"])
        assert all(isinstance(v, str) for row in table["rows"] for v in row)
    assert any(table["rows"] for table in document["tables"])
    files = document["files"]
    assert set(files) == {"markdown", "html", "csv", "figures", "videos"}
    assert files["html"] is None and Path(files["markdown"]).is_file()
    assert files["csv"] and all(Path(p).is_file() for p in files["csv"] + files["figures"])
    code, plain, _ = cli(monkeypatch, capsys, "report", "fab", "--format", "csv",
                         "-o", str(tmp_path / "again"), "--store", str(store.layout.root))
    assert code == 0 and not plain.lstrip().startswith("{")
    assert document["tables"][0]["title"] in plain  # the default output: the tables


# -- logging ------------------------------------------------------------------------------------
@pytest.fixture
def zarr_dataset(tmp_path: Path) -> Path:
    from cotrainctl.testing.datasets import write_synthetic_dataset

    path = tmp_path / "demos.zarr"
    write_synthetic_dataset(path, 2, length=8)
    return path


def test_debug_log_shows_the_coordinators_work_on_stderr(zarr_dataset: Path,  # type: ignore[no-untyped-def]
                                                         tmp_path: Path) -> None:
    log_file = tmp_path / "cotrainctl.log"
    done = run_cli("--log-level", "debug", "--log-file", str(log_file), "import",
                   str(zarr_dataset), "--store", str(tmp_path / "store"))
    assert done.returncode == 0, done.stderr
    assert done.stdout.startswith(f"imported {zarr_dataset}")  # the usual output, unchanged
    lines = done.stderr.splitlines()
    coordinator = [line for line in lines if " cotrainctl.runners.coordinator: " in line]
    assert any(" DEBUG cotrainctl.runners.coordinator: claimed import " in line
               for line in coordinator), done.stderr
    assert any(" INFO cotrainctl.runners.coordinator: started import " in line
               for line in coordinator), done.stderr
    assert any(" INFO cotrainctl.runners.coordinator: succeeded import " in line
               for line in coordinator), done.stderr
    assert any(" INFO cotrainctl.store.db: making a new store " in line for line in lines)
    # time, level, logger name: "2026-01-02 10:11:12,345 INFO cotrainctl.…: message"
    assert all(line[:4].isdigit() and line[10] == " " for line in coordinator)
    assert set(coordinator) <= set(log_file.read_text().splitlines())


def test_default_level_logs_nothing_and_the_env_var_raises_it(zarr_dataset: Path,  # type: ignore[no-untyped-def]
                                                             tmp_path: Path) -> None:
    quiet = run_cli("import", str(zarr_dataset), "--store", str(tmp_path / "a"))
    assert quiet.returncode == 0, quiet.stderr
    assert "cotrainctl.runners.coordinator" not in quiet.stderr
    loud = run_cli("import", str(zarr_dataset), "--store", str(tmp_path / "b"),
                   COTRAINCTL_LOG_LEVEL="info")
    assert loud.returncode == 0, loud.stderr
    assert " INFO cotrainctl.runners.coordinator: succeeded import " in loud.stderr
    assert " DEBUG " not in loud.stderr


def test_log_level_choice(monkeypatch: pytest.MonkeyPatch) -> None:
    from cotrainctl.cli.common import log_level
    from cotrainctl.errors import UsageError

    monkeypatch.delenv("COTRAINCTL_LOG_LEVEL", raising=False)
    assert log_level(None) == "warning"
    assert (log_level(None, 1), log_level(None, 2), log_level(None, 5)) == (
        "info", "debug", "debug")
    monkeypatch.setenv("COTRAINCTL_LOG_LEVEL", "ERROR")
    assert log_level(None) == "error" and log_level("debug") == "debug"
    monkeypatch.setenv("COTRAINCTL_LOG_LEVEL", "loud")
    with pytest.raises(UsageError, match="COTRAINCTL_LOG_LEVEL must be one of"):
        log_level(None)


def test_bad_log_level_is_a_usage_error(monkeypatch, capsys) -> None:  # type: ignore[no-untyped-def]
    code, _, err = cli(monkeypatch, capsys, "--log-level", "loud", "status")
    assert code == 2 and "--log-level" in err
    logging.getLogger("cotrainctl").setLevel(logging.NOTSET)


def test_quiet_logs_errors_only(monkeypatch, capsys) -> None:  # type: ignore[no-untyped-def]
    from cotrainctl.cli.common import log_level
    from cotrainctl.errors import UsageError

    monkeypatch.setenv("COTRAINCTL_LOG_LEVEL", "debug")
    assert log_level(None, quiet=True) == "error"  # -q wins over the environment
    assert log_level("info", quiet=True) == "info"  # --log-level wins over -q
    with pytest.raises(UsageError, match="-q/--quiet and -v/--verbose"):
        log_level(None, 1, quiet=True)
    monkeypatch.delenv("COTRAINCTL_LOG_LEVEL")
    try:
        for flag in ("-q", "--quiet"):
            logging.getLogger("cotrainctl").setLevel(logging.NOTSET)
            code, _, _ = cli(monkeypatch, capsys, flag, "validate", str(REPO / "recipes" /
                                                                         "quickstart.yaml"))
            assert code == 0
            assert logging.getLogger("cotrainctl").level == logging.ERROR
        code, _, err = cli(monkeypatch, capsys, "-q", "-v", "validate",
                           str(REPO / "recipes" / "quickstart.yaml"))
        assert code == 2 and "-q/--quiet and -v/--verbose" in err
    finally:
        logging.getLogger("cotrainctl").setLevel(logging.NOTSET)


# -- completion ---------------------------------------------------------------------------------
def complete(words: str, cwd: Path = REPO) -> list[str]:
    """What bash completion offers for the command line ``words`` (the last word completed)."""
    parts = words.split(" ")
    done = subprocess.run(_program(), cwd=cwd, text=True, capture_output=True, timeout=120,
                          env=_env(_COTRAINCTL_COMPLETE="complete_bash", COMP_WORDS=words,
                                   COMP_CWORD=str(len(parts) - 1)))
    assert done.returncode == 0 and done.stderr == "", done.stderr
    return done.stdout.split()


def test_completion_offers_the_stores_sweep_names(two_sweeps) -> None:  # type: ignore[no-untyped-def]
    store_dir, _, _ = two_sweeps
    assert complete(f"cotrainctl status --store {store_dir} ") == ["short", LONG_NAME]
    assert complete(f"cotrainctl report --store {store_dir} va") == [LONG_NAME]
    assert complete(f"cotrainctl run --store {store_dir} --resume s") == ["short"]
    assert complete(f"cotrainctl sweep delete --store {store_dir} ") == ["short", LONG_NAME]


def test_completion_reads_the_default_store(two_sweeps) -> None:  # type: ignore[no-untyped-def]
    store_dir, _, _ = two_sweeps
    assert complete("cotrainctl cancel ", cwd=store_dir.parent) == ["short", LONG_NAME]


def test_completion_offers_task_ids(two_sweeps) -> None:  # type: ignore[no-untyped-def]
    store_dir, long_task, short_task = two_sweeps
    offered = complete(f"cotrainctl logs --store {store_dir} ")
    assert sorted(offered) == sorted([long_task.id[:12], short_task.id[:12]])
    prefix = short_task.id[:3]
    assert short_task.id[:12] in complete(f"cotrainctl retry --store {store_dir} {prefix}")


def test_completion_without_a_store_offers_nothing(tmp_path: Path) -> None:
    assert complete("cotrainctl status ", cwd=tmp_path) == []
    assert complete(f"cotrainctl logs --store {tmp_path / 'nowhere'} ") == []
    (tmp_path / "store").mkdir()
    (tmp_path / "store" / "cotrain.db").write_bytes(b"not a database")
    assert complete("cotrainctl status ", cwd=tmp_path) == []
    assert (tmp_path / "store" / "cotrain.db").read_bytes() == b"not a database"


def test_completion_offers_recipe_files_and_fields(tmp_path: Path) -> None:
    (tmp_path / "recipes").mkdir()
    (tmp_path / "recipes" / "a.yaml").write_text(RECIPE)
    (tmp_path / "b.yml").write_text(RECIPE)
    (tmp_path / "notes.txt").write_text("")
    assert complete("cotrainctl run ", cwd=tmp_path) == ["b.yml", "recipes/"]
    assert complete("cotrainctl validate recipes/", cwd=tmp_path) == ["recipes/a.yaml"]
    fields = complete("cotrainctl run b.yml train.st", cwd=tmp_path)
    assert "train.steps=" in fields and all(f.startswith("train.st") for f in fields)
    assert complete("cotrainctl cost b.yml train.steps=", cwd=tmp_path) == []


def test_completion_helpers_read_a_store_without_changing_it(two_sweeps) -> None:  # type: ignore[no-untyped-def]
    from cotrainctl.store.completion import sweep_names, task_choices

    store_dir, long_task, _ = two_sweeps
    before = (store_dir / "cotrain.db").read_bytes()
    assert sweep_names(str(store_dir)) == ["short", LONG_NAME]
    assert sweep_names(f"sqlite:///{store_dir / 'cotrain.db'}", "sh") == ["short"]
    assert sweep_names("postgresql://nobody@nowhere/none") == []
    assert (long_task.id[:12], "steps pending the long task") in task_choices(str(store_dir))
    assert task_choices(str(store_dir), kinds=("train",)) == []
    assert (store_dir / "cotrain.db").read_bytes() == before
