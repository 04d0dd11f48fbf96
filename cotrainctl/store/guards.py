"""Guards of destructive commands: a store whose database says it is empty while its folder
holds outputs is more likely the wrong database (a mistyped ``--store`` URL, a replaced or
truncated ``cotrain.db``) than an empty store, so nothing is removed on its word."""

from __future__ import annotations

from pathlib import Path

from sqlalchemy import func, select

from cotrainctl.errors import UsageError
from cotrainctl.store.db import Store
from cotrainctl.store.models import SweepModel, TaskModel

#: the option that lets a destructive command act on a database with no sweeps
EMPTY_STORE_FLAG = "--i-know-the-store-is-empty"


def _folders(root: Path) -> int:
    """Task folders under ``root/<kind>/<id>`` (0 when ``root`` is missing)."""
    if not root.is_dir():
        return 0
    return sum(1 for kind in root.iterdir() if kind.is_dir()
               for task in kind.iterdir() if not task.name.startswith("."))


def refuse_empty_database_with_files(store: Store, command: str, *, allowed: bool) -> None:
    """Raise unless the database has sweeps or tasks, the folder has no task folders, or
    ``allowed`` (the user gave :data:`EMPTY_STORE_FLAG`).

    Raises:
        UsageError: naming the database, the folders found and the flag; nothing is changed.
    """
    if allowed:
        return
    with store.session(readonly=True) as session:
        sweeps = int(session.scalar(select(func.count()).select_from(SweepModel)) or 0)
        tasks = int(session.scalar(select(func.count()).select_from(TaskModel)) or 0)
    if sweeps or tasks:
        return
    layout = store.layout
    found = {name: _folders(getattr(layout, name)) for name in ("artifacts", "work")}
    if not any(found.values()):
        return
    held = " and ".join(f"{n} {name} folder(s)" for name, n in found.items() if n)
    raise UsageError(
        f"<command line>: {command}: the database {store.url} has no sweeps and no tasks, yet "
        f"{layout.root} holds {held}: this is more likely the wrong database (a mistyped "
        "--store, a replaced or emptied cotrain.db) than an empty store, so nothing was "
        f"changed. If the store really is empty, give {EMPTY_STORE_FLAG}")
