"""A store is a store only when its database says so: no command but ``run`` and ``store init``
makes one, destructive commands refuse a database with no sweeps beside a folder of outputs,
and damaged pages are an error (exit 4) instead of an empty store."""

from __future__ import annotations

import shutil
import sqlite3
from pathlib import Path

import pytest

from tests.store.test_lifecycle import built, cli, snapshot, store  # noqa: F401 (fixtures)

#: commands that read or remove, with the sweep of the ``built`` store where they need one
COMMANDS: list[list[str]] = [
    ["status"], ["verify"], ["report", "tiny", "--format", "md"], ["results", "tiny"],
    ["retry", "--failed", "--sweep", "tiny"], ["cancel", "tiny"], ["logs", "0123456789ab"],
    ["store", "info"], ["store", "du"], ["store", "gc", "--yes"],
    ["sweep", "delete", "tiny", "--yes"], ["tag", "tiny", "--add", "x"],
]


def _no_store(code: int, err: str) -> bool:
    return code == 2 and "no cotrainctl store" in err and "Traceback" not in err


@pytest.mark.parametrize("command", COMMANDS, ids=lambda c: " ".join(c[:2]))
def test_a_missing_store_is_refused_and_nothing_is_made(monkeypatch, capsys, tmp_path,  # type: ignore[no-untyped-def]
                                                        command) -> None:
    missing = tmp_path / "mistyped"
    code, _, err = cli(monkeypatch, capsys, *command, "--store", str(missing))
    assert _no_store(code, err), (code, err)
    assert not missing.exists()


def test_an_empty_database_file_is_not_a_store(monkeypatch, capsys, store: Path) -> None:  # type: ignore[no-untyped-def]  # noqa: F811
    before = snapshot(store)
    (store / "cotrain.db").write_bytes(b"")
    for name in ("cotrain.db-wal", "cotrain.db-shm"):
        (store / name).unlink(missing_ok=True)
    for command in (["store", "gc", "--yes"], ["status"], ["verify"]):
        code, _, err = cli(monkeypatch, capsys, *command, "--store", str(store))
        assert _no_store(code, err), (command, code, err)
    assert snapshot(store) == before and (store / "cotrain.db").stat().st_size == 0


def test_a_mistyped_url_with_the_right_artifacts_deletes_nothing(monkeypatch, capsys,  # type: ignore[no-untyped-def]
                                                                 store: Path,  # noqa: F811
                                                                 tmp_path: Path) -> None:
    before = snapshot(store)
    typo = tmp_path / "elsewhere" / "cotrian.db"
    code, _, err = cli(monkeypatch, capsys, "store", "gc", "--yes", "--store",
                       f"sqlite:///{typo}", "--artifacts", str(store))
    assert _no_store(code, err), (code, err)
    assert not typo.exists() and not typo.parent.exists()
    assert snapshot(store) == before


def test_a_database_without_sweeps_beside_outputs_needs_the_flag(monkeypatch, capsys,  # type: ignore[no-untyped-def]
                                                                 store: Path,  # noqa: F811
                                                                 tmp_path: Path) -> None:
    fresh = tmp_path / "fresh"
    code, out, _ = cli(monkeypatch, capsys, "store", "init", "--store", str(fresh))
    assert code == 0 and "made a new store" in out and (fresh / "cotrain.db").is_file()
    code, out, _ = cli(monkeypatch, capsys, "store", "init", "--store", str(fresh))
    assert code == 0 and "already a store" in out
    shutil.copytree(store / "artifacts", fresh / "artifacts")
    shutil.copytree(store / "work", fresh / "work")
    before = snapshot(fresh)
    code, _, err = cli(monkeypatch, capsys, "store", "gc", "--yes", "--store", str(fresh))
    assert code == 2 and "--i-know-the-store-is-empty" in err and "nothing was changed" in err
    assert snapshot(fresh) == before
    code, _, err = cli(monkeypatch, capsys, "store", "gc", "--yes",
                       "--i-know-the-store-is-empty", "--store", str(fresh))
    assert code == 0, err
    assert snapshot(fresh) != before  # told so, gc removes what no task owns
    # a store with sweeps needs no flag
    code, _, err = cli(monkeypatch, capsys, "store", "gc", "--store", str(store))
    assert code == 0, err


def test_damaged_pages_exit_4_with_a_fix(monkeypatch, capsys, store: Path) -> None:  # type: ignore[no-untyped-def]  # noqa: F811
    database = store / "cotrain.db"
    with sqlite3.connect(database) as conn:  # every page into the main file
        conn.execute("PRAGMA wal_checkpoint(TRUNCATE)")
    data = bytearray(database.read_bytes())
    page = 4096
    assert len(data) > 4 * page
    for offset in range(2 * page + 16, 4 * page, 7):  # scribble over two pages, not the header
        data[offset] = 0xA5
    database.write_bytes(bytes(data))
    for command in (["store", "info"], ["status"], ["retry", "--failed", "--sweep", "tiny"],
                    ["store", "gc", "--yes"]):
        code, _, err = cli(monkeypatch, capsys, *command, "--store", str(store))
        assert code == 4 and "damaged" in err and "fix:" in err, (command, code, err)
        assert "Traceback" not in err


def test_a_file_that_is_not_a_database_exits_4(monkeypatch, capsys, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    folder = tmp_path / "store"
    folder.mkdir()
    (folder / "cotrain.db").write_bytes(b"\x89PNG not a database" * 300)
    code, _, err = cli(monkeypatch, capsys, "status", "--store", str(folder))
    assert code == 4 and "not a readable SQLite database" in err and "fix:" in err, err
