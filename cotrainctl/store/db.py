"""Opening a store: the database (SQLite by default, any SQLAlchemy URL) and its folders.

All access goes through :meth:`Store.session`, one context manager that commits or rolls back
and turns database errors into :class:`StoreError`. SQLite runs in WAL mode with a busy
timeout and foreign keys on; writers take the lock up front (``BEGIN IMMEDIATE``) so that two
coordinators queue instead of failing with "database is locked".
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

from sqlalchemy import create_engine, event
from sqlalchemy.engine import Engine
from sqlalchemy.exc import SQLAlchemyError
from sqlalchemy.orm import Session, sessionmaker

from cotrainctl.errors import StoreError

DEFAULT_STORE = Path("store")
DB_FILE = "cotrain.db"
MIGRATIONS = Path(__file__).parent / "migrations"
BUSY_TIMEOUT_MS = 30_000


@dataclass(frozen=True)
class StoreLayout:
    """Where a store keeps files next to its database."""

    root: Path

    @property
    def artifacts(self) -> Path:
        return self.root / "artifacts"

    @property
    def work(self) -> Path:
        return self.root / "work"

    @property
    def logs(self) -> Path:
        return self.root / "logs"

    @property
    def reports(self) -> Path:
        return self.root / "reports"

    def artifact_dir(self, kind: str, task_id: str) -> Path:
        return self.artifacts / kind / task_id

    def workdir(self, task_id: str) -> Path:
        return self.work / task_id

    def log_path(self, task_id: str, attempt: int) -> Path:
        return self.logs / task_id[:2] / f"{task_id}.{attempt}.log"


def _sqlite_pragmas(engine: Engine, begin: str) -> None:
    @event.listens_for(engine, "connect")
    def _on_connect(dbapi_conn, _record) -> None:  # type: ignore[no-untyped-def]
        dbapi_conn.isolation_level = None  # we issue BEGIN ourselves
        cursor = dbapi_conn.cursor()
        cursor.execute(f"PRAGMA busy_timeout={BUSY_TIMEOUT_MS}")
        cursor.execute("PRAGMA journal_mode=WAL")
        cursor.execute("PRAGMA synchronous=NORMAL")
        cursor.execute("PRAGMA foreign_keys=ON")
        cursor.execute("PRAGMA cache_size=-131072")  # 128 MiB: large plans are index-bound
        cursor.close()

    @event.listens_for(engine, "begin")
    def _on_begin(conn) -> None:  # type: ignore[no-untyped-def]
        conn.exec_driver_sql(begin)


def resolve_store(location: str | Path | None) -> tuple[str, StoreLayout]:
    """(SQLAlchemy URL, file layout) for ``--store URL|DIR`` (default ``./store``)."""
    text = str(location) if location is not None else str(DEFAULT_STORE)
    if "://" in text:
        if text.startswith("sqlite:///"):
            return text, StoreLayout(Path(text[len("sqlite:///"):]).parent)
        return text, StoreLayout(DEFAULT_STORE)
    root = Path(text)
    return f"sqlite:///{root / DB_FILE}", StoreLayout(root)


class Store:
    """A store: engine + session factory + folder layout."""

    def __init__(self, url: str, layout: StoreLayout, *, migrate: bool = True,
                 check: bool = True) -> None:
        self.url = url
        self.layout = layout
        self.is_sqlite = url.startswith("sqlite")
        if self.is_sqlite:
            layout.root.mkdir(parents=True, exist_ok=True)
        try:
            self.engine = create_engine(url)
            self.read_engine = create_engine(url) if self.is_sqlite else self.engine
        except (SQLAlchemyError, ImportError) as exc:
            raise StoreError(f"cannot open store {url}: {exc}") from None
        if self.is_sqlite:
            _sqlite_pragmas(self.engine, "BEGIN IMMEDIATE")
            _sqlite_pragmas(self.read_engine, "BEGIN")
        self._sessions = sessionmaker(self.engine, expire_on_commit=False)
        self._read_sessions = sessionmaker(self.read_engine, expire_on_commit=False)
        if check:
            self._check_schema(migrate)

    @classmethod
    def open(cls, location: str | Path | None = None, *, migrate: bool = True,
             check: bool = True) -> Store:
        """Open ``--store URL|DIR``; a new empty database gets the newest schema."""
        url, layout = resolve_store(location)
        return cls(url, layout, migrate=migrate, check=check)

    # -- schema ----------------------------------------------------------------------------------
    def _alembic_config(self):  # type: ignore[no-untyped-def]
        from alembic.config import Config

        cfg = Config()
        cfg.set_main_option("script_location", str(MIGRATIONS))
        cfg.set_main_option("sqlalchemy.url", self.url)
        return cfg

    def _head(self) -> str:
        from alembic.script import ScriptDirectory

        head = ScriptDirectory.from_config(self._alembic_config()).get_current_head()
        assert head is not None
        return head

    def current_revision(self) -> str | None:
        from alembic.runtime.migration import MigrationContext

        with self.engine.connect() as conn:
            return MigrationContext.configure(conn).get_current_revision()

    def _check_schema(self, migrate: bool) -> None:
        try:
            current = self.current_revision()
        except SQLAlchemyError as exc:
            raise StoreError(f"cannot read store {self.url}: {exc.__class__.__name__}: "
                             f"{exc}") from None
        head = self._head()
        if current == head:
            return
        if current is None and migrate:
            self.upgrade()
            return
        raise StoreError(f"store {self.url} has schema revision {current}, this cotrainctl "
                         f"needs {head}; run: cotrainctl store upgrade --store {self.url}")

    def upgrade(self) -> None:
        """Bring the schema to the newest revision (Alembic migrations)."""
        from alembic import command

        cfg = self._alembic_config()
        with self.engine.begin() as conn:
            cfg.attributes["connection"] = conn
            command.upgrade(cfg, "head")

    # -- sessions --------------------------------------------------------------------------------
    @contextmanager
    def session(self, *, readonly: bool = False) -> Iterator[Session]:
        """A transaction: commit on success, roll back on error, DB errors as StoreError.

        Writing sessions take SQLite's write lock when they begin, so concurrent writers wait
        (up to the busy timeout) instead of failing midway; ``readonly`` sessions do not.
        """
        session = (self._read_sessions if readonly else self._sessions)()
        try:
            yield session
            session.commit()
        except SQLAlchemyError as exc:
            session.rollback()
            raise StoreError(f"store error ({self.url}): {exc.__class__.__name__}: "
                             f"{str(exc).splitlines()[0]}") from exc
        except BaseException:
            session.rollback()
            raise
        finally:
            session.close()

    def dispose(self) -> None:
        self.engine.dispose()
        self.read_engine.dispose()
