"""``cotrainctl tag``: tags and a note per sweep, stored in the store and shown by status."""

from __future__ import annotations

import json
import sqlite3
from pathlib import Path

import pytest

from cotrainctl.testing.cli import run_cli as cli

RECIPE = """\
name: tagged
policy: {preset: tiny, observations: state}
train: {steps: 4}
datasets:
  target: {demos: 2, shard_size: 2}
sweep:
  alpha: [1]
"""


@pytest.fixture
def store(tmp_path: Path) -> Path:
    """A store holding the recorded (not run) sweep ``tagged``."""
    from cotrainctl.cli.run import plan_recipe
    from cotrainctl.recipe.loader import load_recipe
    from cotrainctl.store.db import Store
    from cotrainctl.store.writes import record_plan

    recipe = tmp_path / "r.yaml"
    recipe.write_text(RECIPE)
    db = Store.open(tmp_path / "store")
    record_plan(db, plan_recipe(load_recipe(recipe)))
    db.dispose()
    return tmp_path / "store"


def labels(store: Path) -> tuple[list[str], str]:
    with sqlite3.connect(store / "cotrain.db") as conn:
        tags, note = conn.execute("SELECT tags, note FROM sweeps WHERE name = 'tagged'"
                                  ).fetchone()
    return json.loads(tags), note


def test_add_remove_and_note_are_stored(monkeypatch, capsys, store: Path) -> None:  # type: ignore[no-untyped-def]
    assert labels(store) == ([], "")
    code, out, err = cli(monkeypatch, capsys, "tag", "tagged", "--add", "paper", "--add",
                         "fig:3", "--add", "paper", "--note", "first pass", "--store",
                         str(store))
    assert code == 0, err
    assert labels(store) == (["paper", "fig:3"], "first pass")
    assert "tags paper, fig:3" in out
    code, _, _ = cli(monkeypatch, capsys, "tag", "tagged", "--remove", "paper", "--add",
                     "v2.1_final-b", "--remove", "absent", "--store", str(store))
    assert code == 0
    assert labels(store) == (["fig:3", "v2.1_final-b"], "first pass")  # note kept
    code, _, _ = cli(monkeypatch, capsys, "tag", "tagged", "--note", "", "--store", str(store))
    assert code == 0 and labels(store) == (["fig:3", "v2.1_final-b"], "")


def test_status_shows_tags_and_an_escaped_note(monkeypatch, capsys, store: Path) -> None:  # type: ignore[no-untyped-def]
    note = "compare with [bold]old[/bold] <script>x</script>"
    assert cli(monkeypatch, capsys, "tag", "tagged", "--add", "paper", "--note", note,
               "--store", str(store))[0] == 0
    assert labels(store)[1] == note  # stored as text
    code, out, _ = cli(monkeypatch, capsys, "status", "tagged", "--store", str(store))
    assert code == 0
    assert f"sweep tagged · tags: paper · note: {note}" in out  # the markup printed literally
    code, out, _ = cli(monkeypatch, capsys, "status", "tagged", "--json", "--store", str(store))
    data = json.loads(out)[0]
    assert data["tags"] == ["paper"] and data["note"] == note


@pytest.mark.parametrize("args, message", [
    (["tagged", "--add", "has space"], "<command line>: --add: tag 'has space' is not allowed"),
    (["tagged", "--add", "ok", "--add", "x" * 41], "tag '" + "x" * 41 + "' is not allowed"),
    (["tagged", "--add", "[red]"], "tag '[red]' is not allowed"),
    (["tagged", "--remove", "a/b"], "<command line>: --remove: tag 'a/b' is not allowed"),
    (["tagged", "--note", "n" * 10_001], "--note is 10001 characters; at most 10000"),
    (["nope", "--add", "ok"], "no sweep named 'nope' in the store; sweeps: tagged"),
])
def test_bad_input_exits_2_and_changes_nothing(monkeypatch, capsys, store: Path,  # type: ignore[no-untyped-def]
                                               args: list[str], message: str) -> None:
    assert cli(monkeypatch, capsys, "tag", "tagged", "--add", "before", "--store",
               str(store))[0] == 0
    code, _, err = cli(monkeypatch, capsys, "tag", *args, "--store", str(store))
    assert code == 2
    assert message in err.replace("\n", "")
    assert "Traceback" not in err
    assert labels(store) == (["before"], "")
