"""Every command against a store in a hostile state: exit 2, 3 or 4 with a message, never a
traceback, and not a byte of the store changed.

States here: no store at all, an empty database file, a SQLite database without cotrainctl's
schema, damaged pages, a file that is not a database — each beside the artifact and work
folders of a real finished sweep, so that a command which took the database for an empty store
would have something to delete. The other hostile states have their own suites: a read-only
store (tests/store/test_read_only_store.py), crafted archives
(tests/store/test_restore_hostile.py), extreme numbers in recipes (tests/recipe/test_bounds.py).
"""

from __future__ import annotations

import hashlib
import shutil
import sqlite3
from collections.abc import Callable
from pathlib import Path

import pytest

from tests.store.test_lifecycle import built, cli  # noqa: F401 (fixtures)


def _missing(store: Path) -> None:
    shutil.rmtree(store)


def _empty_file(store: Path) -> None:
    (store / "cotrain.db").write_bytes(b"")
    for name in ("cotrain.db-wal", "cotrain.db-shm"):
        (store / name).unlink(missing_ok=True)


def _foreign_database(store: Path) -> None:
    _empty_file(store)
    with sqlite3.connect(store / "cotrain.db") as conn:
        conn.execute("CREATE TABLE notes (id INTEGER PRIMARY KEY, text TEXT)")
        conn.execute("INSERT INTO notes (text) VALUES ('not a cotrainctl store')")


def _damaged_pages(store: Path) -> None:
    database = store / "cotrain.db"
    with sqlite3.connect(database) as conn:
        conn.execute("PRAGMA wal_checkpoint(TRUNCATE)")
    data = bytearray(database.read_bytes())
    for offset in range(2 * 4096 + 16, min(len(data), 6 * 4096), 5):
        data[offset] ^= 0x5A
    database.write_bytes(bytes(data))


def _not_a_database(store: Path) -> None:
    _empty_file(store)
    (store / "cotrain.db").write_bytes(bytes(range(256)) * 64)


STATES: dict[str, Callable[[Path], None]] = {
    "missing": _missing, "empty-file": _empty_file, "foreign-database": _foreign_database,
    "damaged-pages": _damaged_pages, "not-a-database": _not_a_database,
}

COMMANDS: list[list[str]] = [
    ["status"], ["status", "--json"], ["verify"], ["report", "tiny", "--format", "md"],
    ["results", "tiny"], ["retry", "--failed"], ["cancel", "tiny"], ["logs", "0123456789ab"],
    ["tag", "tiny", "--add", "x"], ["store", "info"], ["store", "du"], ["store", "gc"],
    ["store", "gc", "--yes"], ["store", "gc", "--yes", "--i-know-the-store-is-empty"],
    ["sweep", "delete", "tiny", "--yes"], ["sweep", "archive", "tiny", "-o", "{tmp}/a.tar",
                                           "--yes"],
    ["export", "0123456789ab", "-o", "{tmp}/bundle"],
    ["export-dataset", "0123456789ab", "-o", "{tmp}/exported"],
]


def digest(folder: Path) -> dict[str, str]:
    if not folder.exists():
        return {}
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def hostile(built: Path, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:  # noqa: F811
    """One copy of the finished store per state, the state applied."""
    root = tmp_path_factory.mktemp("hostile")
    stores = {}
    for name, make in STATES.items():
        copy = root / name / "store"
        shutil.copytree(built, copy)
        make(copy)
        stores[name] = copy
    return stores


@pytest.mark.parametrize("state", sorted(STATES))
def test_every_command_refuses_a_hostile_store_and_changes_nothing(  # type: ignore[no-untyped-def]
        monkeypatch, capsys, hostile: dict[str, Path], tmp_path: Path, state: str) -> None:
    store = hostile[state]
    before = digest(store.parent)
    for command in COMMANDS:
        args = [a.format(tmp=tmp_path) for a in command]
        code, out, err = cli(monkeypatch, capsys, *args, "--store", str(store))
        assert code in (2, 3, 4), (state, command, code, out, err)
        assert "Traceback" not in out + err and err.strip(), (state, command, err)
        assert digest(store.parent) == before, (state, command)
    assert not (tmp_path / "a.tar").exists() and not (tmp_path / "bundle").exists()
