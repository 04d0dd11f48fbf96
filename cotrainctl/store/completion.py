"""The store's sweep names and task ids for shell completion, read in a few milliseconds.

Completion runs the program on every Tab, so this module imports nothing but the standard
library: the SQLite database is read with ``sqlite3`` (read-only, never created or migrated),
and any problem (no store, a database server URL, a locked or damaged file) gives no rows
rather than an error.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

#: how many task ids one Tab offers at most
MAX_TASKS = 200
#: characters of a task id offered (commands take any unique prefix)
TASK_PREFIX = 12
DB_FILE = "cotrain.db"  # as cotrainctl.store.db.DB_FILE, without importing SQLAlchemy


def store_database(location: str | None) -> Path | None:
    """The SQLite file of ``--store DIR|sqlite:///FILE`` (default ./store), or None (a
    database server URL, or no database file there)."""
    text = str(location) if location is not None else "store"
    if "://" in text:
        if not text.startswith("sqlite:///"):
            return None
        path = Path(text.removeprefix("sqlite:///").split("?", 1)[0])
    else:
        path = Path(text).expanduser() / DB_FILE
    return path if path.is_file() else None


def _query(location: str | None, sql: str, parameters: tuple[Any, ...]) -> list[tuple[Any, ...]]:
    """Rows of ``sql`` on the store's database, read-only; [] on any problem."""
    import sqlite3

    database = store_database(location)
    if database is None:
        return []
    try:
        uri = f"{database.resolve().as_uri()}?mode=ro"
        connection = sqlite3.connect(uri, uri=True, timeout=0.5)
        try:
            return list(connection.execute(sql, parameters))
        finally:
            connection.close()
    except Exception:  # completion never fails: no store, no schema, locked, damaged
        return []


def _like(prefix: str) -> str:
    return prefix.replace("\\", "\\\\").replace("%", "\\%").replace("_", "\\_") + "%"


def sweep_names(location: str | None, incomplete: str = "") -> list[str]:
    """Names of the store's sweeps that start with ``incomplete``, sorted."""
    rows = _query(location, "SELECT name FROM sweeps WHERE name LIKE ? ESCAPE '\\' "
                            "ORDER BY name", (_like(incomplete),))
    return [str(name) for name, in rows if str(name).startswith(incomplete)]


def task_choices(location: str | None, incomplete: str = "",
                 kinds: tuple[str, ...] | None = None) -> list[tuple[str, str]]:
    """(id prefix, "kind state label") of the store's tasks whose id starts with
    ``incomplete`` (of ``kinds`` only, when given), newest first, at most :data:`MAX_TASKS`."""
    sql = "SELECT id, kind, state, label FROM tasks WHERE id LIKE ? ESCAPE '\\'"
    parameters: tuple[Any, ...] = (_like(incomplete),)
    if kinds:
        sql += f" AND kind IN ({', '.join('?' for _ in kinds)})"
        parameters += tuple(kinds)
    sql += f" ORDER BY updated_at DESC LIMIT {MAX_TASKS}"
    width = max(TASK_PREFIX, len(incomplete))
    return [(str(task_id)[:width], " ".join(str(part) for part in (kind, state, label) if part))
            for task_id, kind, state, label in _query(location, sql, parameters)]
