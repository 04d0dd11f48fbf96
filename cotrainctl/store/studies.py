"""Where the α searches' Optuna studies live: in the store's database, beside its tables.

Optuna's fixed table names (``trials``, ``alembic_version``) would collide with the store's own,
so the studies are kept next to them, not among them: on PostgreSQL in the schema ``optuna`` of
the store's database (created on first use), on SQLite, which has no schemas inside one file,
in the sibling file ``<db>.optuna.db`` in the store's folder (:func:`study_storage_url`). The
rows are the studies', not task state: the coordinator stays the only writer of tasks.

A task, which has no store, finds the store's URL with :func:`store_url_of` (from
``$COTRAINCTL_STORE_URL``, or the folder store its workdir is in) and opens a study with
:func:`open_study`.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from cotrainctl.errors import TaskError

#: where a task learns the store's URL (URL stores, or to override the folder store's)
STORE_URL_ENV = "COTRAINCTL_STORE_URL"
#: the PostgreSQL schema that holds the studies, beside the store's tables
OPTUNA_SCHEMA = "optuna"
#: how long a SQLite study waits for another writer
SQLITE_TIMEOUT_S = 30.0


def store_url_of(workdir: Path) -> str | None:
    """The URL of the store a task runs for: ``$COTRAINCTL_STORE_URL``, else the folder store
    its ``workdir`` is in (``<store>/work/<id>`` beside ``<store>/cotrain.db``); None when
    neither tells."""
    from cotrainctl.store.db import DB_FILE

    url = os.environ.get(STORE_URL_ENV)
    if url:
        return url
    folder = workdir.resolve().parent
    if folder.name == "work" and (folder.parent / DB_FILE).is_file():
        return f"sqlite:///{folder.parent / DB_FILE}"
    return None


def study_storage_url(url: str) -> str:
    """The Optuna storage URL of the studies of the store at ``url`` (the module docstring).

    Raises:
        TaskError: for a database other than SQLite (a file) and PostgreSQL.
    """
    from sqlalchemy.engine import make_url

    parsed = make_url(url)
    if parsed.get_backend_name() == "sqlite":
        if not parsed.database or parsed.database == ":memory:":
            raise TaskError(f"store {url}: an α search needs a SQLite file, not memory")
        db = Path(parsed.database)
        return str(parsed.set(database=str(db.with_name(f"{db.stem}.optuna{db.suffix}"))))
    if parsed.get_backend_name() == "postgresql":
        options = parsed.query.get("options", "")
        if isinstance(options, tuple):
            options = " ".join(options)
        search_path = f"-csearch_path={OPTUNA_SCHEMA}"
        parsed = parsed.update_query_dict(
            {"options": f"{options} {search_path}".strip()})
        return parsed.render_as_string(hide_password=False)
    raise TaskError(f"store {parsed.render_as_string(hide_password=True)}: α searches keep "
                    "their studies in SQLite or PostgreSQL stores only")


def display_url(url: str) -> str:
    """``url`` without its password, for summaries and messages."""
    from sqlalchemy.engine import make_url

    return make_url(url).render_as_string(hide_password=True)


def _create_schema(url: str) -> None:
    """``CREATE SCHEMA IF NOT EXISTS optuna`` in a PostgreSQL store (two racing creators
    are fine)."""
    from sqlalchemy import create_engine, inspect, text
    from sqlalchemy.exc import SQLAlchemyError
    from sqlalchemy.pool import NullPool

    engine = create_engine(url, poolclass=NullPool)
    try:
        if OPTUNA_SCHEMA in inspect(engine).get_schema_names():
            return
        try:
            with engine.begin() as conn:
                conn.execute(text(f"CREATE SCHEMA IF NOT EXISTS {OPTUNA_SCHEMA}"))
        except SQLAlchemyError:
            if OPTUNA_SCHEMA not in inspect(engine).get_schema_names():
                raise
    finally:
        engine.dispose()


@contextmanager
def open_study(url: str, name: str) -> Iterator[Any]:
    """The study ``name`` of the store at ``url`` (maximizing), created if new; its
    connections are released on leaving."""
    import optuna
    from sqlalchemy.exc import OperationalError

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    storage_url = study_storage_url(url)
    kwargs: dict[str, Any] = {}
    if storage_url.startswith("sqlite"):
        kwargs = {"connect_args": {"timeout": SQLITE_TIMEOUT_S}}
    else:
        _create_schema(url)
    storage = None
    for attempt in range(3):  # two first searches may create Optuna's tables at once
        try:
            storage = optuna.storages.RDBStorage(storage_url, engine_kwargs=kwargs)
            break
        except OperationalError:
            if attempt == 2:
                raise
    assert storage is not None
    try:
        yield optuna.create_study(storage=storage, study_name=name, direction="maximize",
                                  load_if_exists=True)
    finally:
        storage.remove_session()
        storage.engine.dispose()
