"""Opening a store: the database (SQLite, PostgreSQL, any SQLAlchemy URL) and its folders.

All access goes through :meth:`Store.session`, one context manager that commits or rolls back
and turns database errors into :class:`StoreError`. SQLite runs in WAL mode with a busy
timeout and foreign keys on; writers take the lock up front (``BEGIN IMMEDIATE``) so that two
coordinators queue instead of failing with "database is locked". PostgreSQL runs at its
default READ COMMITTED isolation: the coordinator's claims and fenced writes are single
conditional UPDATEs, which PostgreSQL re-checks against the newest row version after waiting
for a concurrent writer's row lock, so exactly one of two racing claims matches. Its writing
transactions also begin by taking one advisory lock (waiting at most the busy timeout), so
writers queue as on SQLite and two coordinators that update several task rows in different
orders can never deadlock.

Where the files live (artifacts, work folders, logs, reports): a folder store (``--store DIR``)
keeps them in its own folder. A URL store records its folder in the ``settings`` table
(``artifacts_root``) when it is created, from ``--artifacts DIR`` or, for a ``sqlite:///FILE``
URL given none, the file's folder; later opens read it. A database server URL with neither a
recorded folder nor ``--artifacts`` is refused rather than guessed.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

from sqlalchemy import create_engine, event, inspect, select, text
from sqlalchemy.engine import Engine, make_url
from sqlalchemy.exc import ArgumentError, SQLAlchemyError
from sqlalchemy.orm import Session, sessionmaker

from cotrainctl.errors import (
    NoStoreError,
    ReadOnlyStoreError,
    StoreDamagedError,
    StoreError,
    UsageError,
)
from cotrainctl.workdir import log_name

DEFAULT_STORE = Path("store")
DB_FILE = "cotrain.db"

log = logging.getLogger(__name__)
MIGRATIONS = Path(__file__).parent / "migrations"
BUSY_TIMEOUT_MS = 30_000
#: the ``settings`` key under which a URL store records where its files live
ARTIFACTS_SETTING = "artifacts_root"
#: PostgreSQL advisory lock keys: held while a store's schema is created or upgraded, and by
#: every writing transaction (PostgreSQL's counterpart of SQLite's ``BEGIN IMMEDIATE``)
_SCHEMA_LOCK = 0x636F7472  # "cotr"
_WRITE_LOCK = 0x636F7477  # "cotw"


class _Folders(Protocol):
    @property
    def artifacts(self) -> Path: ...

    @property
    def work(self) -> Path: ...

    @property
    def logs(self) -> Path: ...


class TaskPaths:
    """A task's artifact folder, work folder and attempt logs, joined onto the ``artifacts``,
    ``work`` and ``logs`` folders of the class it is mixed into (attributes or properties)."""

    def artifact_dir(self: _Folders, kind: str, task_id: str) -> Path:
        return self.artifacts / kind / task_id

    def workdir(self: _Folders, task_id: str) -> Path:
        return self.work / task_id

    def log_path(self: _Folders, task_id: str, attempt: int) -> Path:
        return self.logs / log_name(task_id, attempt)


@dataclass(frozen=True)
class StoreLayout(TaskPaths):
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


def _read_only_reason(database: Path) -> str | None:
    """Why ``database`` (an existing SQLite file) cannot be written, or None when it can.

    ``os.access`` answers for the calling user and for read-only file systems (EROFS), root
    included; SQLite also needs to write the folder (its -wal and -shm files).
    """
    if not database.is_file():
        return None
    for path, what in ((database, "the database file"), (database.parent, "its folder")):
        if not os.access(path, os.W_OK):
            return f"{what} {path} is not writable"
    return None


def _read_only_url(database: Path) -> str:
    """The URL that reads a SQLite WAL database this process cannot write.

    ``mode=ro`` reads the database and its write-ahead log when SQLite can use the log's
    -shm index (it exists, or the folder is writable). Otherwise only ``immutable=1`` opens
    it, which ignores the log: safe only when the log is absent or empty (a cleanly closed
    store); with committed pages still in the log that would read an older store, so it is
    refused instead.

    Raises:
        StoreError: a log with pages that cannot be read without writing.
    """
    import sqlite3

    read_only = f"sqlite:///file:{database}?mode=ro&uri=true"
    try:
        with sqlite3.connect(f"file:{database}?mode=ro", uri=True) as probe:
            probe.execute("SELECT count(*) FROM sqlite_master").fetchone()
        return read_only
    except sqlite3.Error:
        pass
    log = database.with_name(database.name + "-wal")
    if not log.exists() or log.stat().st_size == 0:
        return f"sqlite:///file:{database}?immutable=1&uri=true"
    raise StoreError(
        f"store {database} is read-only and its write-ahead log {log} holds changes SQLite "
        "cannot read without writing (its -shm index is missing); make the store writable "
        "once (any command checkpoints the log), or copy the folder somewhere writable")


def _sqlite_pragmas(engine: Engine, begin: str, *, writable: bool = True,
                    wal: bool = True) -> None:
    @event.listens_for(engine, "connect")
    def _on_connect(dbapi_conn, _record) -> None:  # type: ignore[no-untyped-def]
        dbapi_conn.isolation_level = None  # we issue BEGIN ourselves
        cursor = dbapi_conn.cursor()
        cursor.execute(f"PRAGMA busy_timeout={BUSY_TIMEOUT_MS}")
        if not writable:
            cursor.execute("PRAGMA query_only=ON")
            cursor.close()
            return
        if wal:
            cursor.execute("PRAGMA journal_mode=WAL")
        cursor.execute("PRAGMA synchronous=NORMAL")
        cursor.execute("PRAGMA foreign_keys=ON")
        cursor.execute("PRAGMA cache_size=-131072")  # 128 MiB: large plans are index-bound
        cursor.close()

    @event.listens_for(engine, "begin")
    def _on_begin(conn) -> None:  # type: ignore[no-untyped-def]
        conn.exec_driver_sql(begin)


class StoreLocation(str):
    """``--store URL|DIR`` as given, carrying the ``--artifacts DIR`` given next to it.

    A ``str`` so that commands can print and pass it on like the plain option value.
    """

    artifacts: Path | None

    def __new__(cls, location: str | Path | None, artifacts: str | Path | None = None,
                ) -> StoreLocation:
        value = super().__new__(cls, str(location) if location is not None
                                else str(DEFAULT_STORE))
        value.artifacts = Path(artifacts) if artifacts is not None else None
        return value


def display_url(url: str) -> str:
    """``url`` with any password masked, for messages."""
    try:
        return make_url(url).render_as_string(hide_password=True)
    except ArgumentError:
        return url


def _sqlite_file(url: str) -> Path | None:
    """The database file of a ``sqlite:///FILE`` URL; None for other URLs (and in-memory)."""
    if not url.startswith("sqlite:///"):
        return None
    path = url[len("sqlite:///"):].split("?", 1)[0]
    return Path(path) if path not in ("", ":memory:") else None


def _same_folder(a: Path, b: Path) -> bool:
    return a.expanduser().resolve() == b.expanduser().resolve()


def _split_location(location: str | Path | None, artifacts: str | Path | None = None,
                    ) -> tuple[str, Path | None, Path | None]:
    """(text, folder of a folder store or None, ``--artifacts`` or None) of a location."""
    text = str(location) if location is not None else str(DEFAULT_STORE)
    given = Path(artifacts) if artifacts is not None else getattr(location, "artifacts", None)
    folder = None if "://" in text else Path(text)
    if folder is not None and given is not None and not _same_folder(given, folder):
        raise UsageError(
            f"<command line>: --artifacts {given}: the folder store {text} keeps its files in "
            f"its own folder {folder.expanduser().resolve()}; leave --artifacts out (it is "
            "for database URL stores) or give that folder")
    return text, folder, given


def resolve_store(location: str | Path | None) -> tuple[str, StoreLayout]:
    """(SQLAlchemy URL, file layout) for ``--store URL|DIR`` (default ``./store``).

    A URL store's layout is the folder it recorded, else ``--artifacts`` (a
    :class:`StoreLocation`), else (``sqlite:///FILE`` only) the file's folder. This reads
    the database but writes nothing.

    Raises:
        UsageError: a URL store with no folder, or ``--artifacts`` that contradicts the store.
    """
    text, folder, given = _split_location(location)
    if folder is not None:
        return f"sqlite:///{folder / DB_FILE}", StoreLayout(folder)
    store = Store(text, None, artifacts=given, check=False)
    try:
        return text, StoreLayout(store._artifacts_root(record=False))
    finally:
        store.dispose()


class Store:
    """A store: engine + session factory + folder layout.

    Args:
        url: the SQLAlchemy URL of the database.
        layout: where the files live (a folder store); None for a URL store, whose folder is
            the one it recorded, else ``artifacts``, else (SQLite file URLs) the file's folder.
        artifacts: the folder given for a URL store (``--artifacts``), recorded the first time.
        migrate: give a new empty database the newest schema.
        check: check the schema revision now (``store upgrade`` opens without).
        create: make the store when there is none (``run``, ``import``, ``store init``: they
            add, never remove). False: a location without an initialised database (no file,
            an empty file, a database without cotrainctl's schema) is a usage error and nothing
            is made or changed — so that no other command mistakes a missing store for an
            empty one.
    """

    def __init__(self, url: str, layout: StoreLayout | None = None, *,
                 artifacts: str | Path | None = None, migrate: bool = True,
                 check: bool = True, create: bool = True) -> None:
        self.url = url
        self._layout = layout
        self._artifacts = Path(artifacts) if artifacts is not None else None
        self.is_sqlite = url.startswith("sqlite")
        self.is_postgresql = url.startswith("postgres")
        self._database_file = _sqlite_file(url)
        self._create = create
        #: where a SQLite file URL store keeps its files when it recorded no other folder
        self._default_root = self._database_file.parent if self._database_file else None
        if not create and self._database_file is not None:
            database = self._database_file
            if not database.is_file() or database.stat().st_size == 0:
                what = "no database file" if not database.is_file() else "an empty database file"
                raise NoStoreError(self._no_store(f"{what} {database}"))
        #: why the store cannot be written (a read-only file, folder or file system), or None
        self.read_only: str | None = None
        if self._database_file is not None:
            self.read_only = _read_only_reason(self._database_file)
        log.debug("opening store %s (create=%s, migrate=%s, check=%s)", display_url(url),
                  create, migrate, check)
        if self.read_only is not None:
            log.info("store %s opens read-only: %s", display_url(url), self.read_only)
        if not create:
            pass  # nothing is made: no folder, no file
        elif self.is_sqlite and layout is not None:
            layout.root.mkdir(parents=True, exist_ok=True)
        elif self._database_file is not None and check:
            self._database_file.parent.mkdir(parents=True, exist_ok=True)
        try:
            if self.read_only is not None and self._database_file is not None:
                # every session reads, none writes (see session())
                self.engine = self.read_engine = create_engine(
                    _read_only_url(self._database_file))
            else:
                self.engine = create_engine(url)
                self.read_engine = create_engine(url) if self.is_sqlite else self.engine
        except (SQLAlchemyError, ImportError) as exc:
            raise StoreError(f"cannot open store {display_url(url)}: {exc}") from None
        if self.is_sqlite and self.read_only is not None:
            _sqlite_pragmas(self.read_engine, "BEGIN", writable=False)
        elif self.is_sqlite:
            # WAL is a property of the file, set when a store is made; an existing database is
            # not switched (that would rewrite a foreign database's header before the schema
            # check refuses it)
            _sqlite_pragmas(self.engine, "BEGIN IMMEDIATE", wal=create)
            _sqlite_pragmas(self.read_engine, "BEGIN", wal=create)
        self._sessions = sessionmaker(self.engine, expire_on_commit=False)
        self._read_sessions = sessionmaker(self.read_engine, expire_on_commit=False)
        if check:
            try:
                self._check_schema(migrate)
                if not create:
                    self.check_integrity(quick=True)
                _ = self.layout  # a URL store without a folder is refused before any work
            except BaseException:
                self.dispose()
                raise

    @classmethod
    def open(cls, location: str | Path | None = None, *, artifacts: str | Path | None = None,
             migrate: bool = True, check: bool = True, create: bool = True) -> Store:
        """Open ``--store URL|DIR``; a new empty database gets the newest schema.

        ``artifacts`` (or a :class:`StoreLocation` carrying it) is ``--artifacts DIR``.
        ``create=False`` opens only an existing store (see the class docstring).

        Raises:
            UsageError: see :attr:`layout`, or no store there (``create=False``);
            StoreError: an unreachable or outdated database; StoreDamagedError: a database
            whose pages fail SQLite's quick check.
        """
        text, folder, given = _split_location(location, artifacts)
        if folder is not None:
            return cls(f"sqlite:///{folder / DB_FILE}", StoreLayout(folder), migrate=migrate,
                       check=check, create=create)
        return cls(text, None, artifacts=given, migrate=migrate, check=check, create=create)

    def _no_store(self, why: str) -> str:
        shown = display_url(self.url) if self._layout is None else str(self._layout.root)
        return (f"<command line>: --store {shown}: no cotrainctl store at {shown} ({why}); "
                "give the folder or URL of an existing store — only 'cotrainctl run', "
                "'cotrainctl import' and 'cotrainctl store init' make a new one")

    #: databases up to this size get SQLite's quick check every time they are opened by a
    #: command that does not create stores (it reads every page: ~0.1 s for 50 MB)
    QUICK_CHECK_BYTES = 256 * 2**20

    def check_integrity(self, *, quick: bool = True) -> None:
        """SQLite's ``PRAGMA quick_check`` (``quick``: only for databases up to
        :data:`QUICK_CHECK_BYTES`; else always ``integrity_check``). Other dialects keep their
        own page checksums: nothing to do.

        Raises:
            StoreDamagedError: damaged pages, with the fix.
        """
        if not self.is_sqlite or self._database_file is None:
            return
        if quick and self._database_file.stat().st_size > self.QUICK_CHECK_BYTES:
            return
        pragma = "quick_check" if quick else "integrity_check"
        try:
            with self.read_engine.connect() as conn:
                rows = [str(r[0]) for r in conn.exec_driver_sql(f"PRAGMA {pragma}")]
        except SQLAlchemyError as exc:
            rows = [f"{exc.__class__.__name__}: {str(exc).splitlines()[0]}"]
        if rows != ["ok"]:
            shown = self._database_file
            raise StoreDamagedError(
                f"store database {shown} is damaged ({pragma}: {'; '.join(rows[:3])}); "
                f"fix: restore {shown} from a backup, or recover what SQLite can read: "
                f"sqlite3 {shown} .recover | sqlite3 recovered.db, then check it with "
                "cotrainctl verify --store on a folder holding recovered.db as cotrain.db")

    # -- files -----------------------------------------------------------------------------------
    @property
    def layout(self) -> StoreLayout:
        """Where this store's files live (a URL store: see the class docstring).

        Raises:
            UsageError: a URL store that has no folder recorded, was given none and has no
                default, or was given one other than the folder it recorded.
        """
        if self._layout is None:
            self._layout = StoreLayout(self._artifacts_root(record=True))
        return self._layout

    def _artifacts_root(self, *, record: bool) -> Path:
        """The recorded folder, else the given one, else the default (recorded if ``record``)."""
        recorded = self.recorded_artifacts_root()
        given = self._artifacts
        shown = display_url(self.url)
        if recorded is not None:
            if given is not None and not _same_folder(given, recorded):
                raise UsageError(
                    f"<command line>: --artifacts {given}: the store {shown} keeps its files "
                    f"in {recorded} (recorded in the store); give --artifacts {recorded} or "
                    "leave the option out")
            return recorded
        chosen = given if given is not None else self._default_root
        if chosen is None:
            raise UsageError(
                f"<command line>: --store {shown}: a database URL store needs a folder for "
                "its artifacts, work folders and logs, and this one has none recorded; give "
                "--artifacts DIR (a folder every machine that runs its tasks can reach) once: "
                "it is recorded in the store and later commands use it")
        root = chosen.expanduser().resolve()
        if record and self._has_settings_table():
            self.record_artifacts_root(root)
        return root

    def _has_settings_table(self) -> bool:
        try:
            with self.engine.connect() as conn:
                return inspect(conn).has_table("settings")
        except SQLAlchemyError as exc:
            raise StoreError(f"cannot read store {display_url(self.url)}: "
                             f"{exc.__class__.__name__}: {exc}") from None

    def recorded_artifacts_root(self) -> Path | None:
        """The folder this store recorded for its files (None: none, or no settings table)."""
        from cotrainctl.store.models import SettingModel

        if self._database_file is not None and not self._database_file.exists():
            return None  # a SQLite file not made yet: connecting would create it
        if not self._has_settings_table():
            return None
        with self.session(readonly=True) as session:
            value = session.scalar(select(SettingModel.value)
                                   .where(SettingModel.key == ARTIFACTS_SETTING))
        return Path(value) if isinstance(value, str) and value else None

    def record_artifacts_root(self, root: Path) -> None:
        """Record ``root`` as this store's folder (once: a recorded folder is never replaced)."""
        from cotrainctl.store.models import SettingModel

        with self.session() as session:
            if session.get(SettingModel, ARTIFACTS_SETTING) is None:
                session.add(SettingModel(key=ARTIFACTS_SETTING, value=str(root)))

    # -- schema ----------------------------------------------------------------------------------
    def _alembic_config(self):  # type: ignore[no-untyped-def]
        from alembic.config import Config

        cfg = Config()
        cfg.set_main_option("script_location", str(MIGRATIONS))
        cfg.set_main_option("sqlalchemy.url", self.url.replace("%", "%%"))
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
            if "not a database" in str(exc) or "malformed" in str(exc):
                raise StoreDamagedError(
                    f"store database {display_url(self.url)} is not a readable SQLite "
                    f"database ({str(exc).splitlines()[0]}); fix: restore it from a backup, or "
                    "give the folder or URL of the store you meant") from None
            raise StoreError(f"cannot read store {display_url(self.url)}: "
                             f"{exc.__class__.__name__}: {exc}") from None
        head = self._head()
        if current == head:
            return
        if current is None and not self._create:
            if self._layout is None:  # a URL store without a folder: say that first
                self._artifacts_root(record=False)
            raise NoStoreError(self._no_store("the database has no cotrainctl schema"))
        if current is None and migrate:
            if self._layout is None:  # a new URL store without a folder: refused, nothing made
                self._artifacts_root(record=False)
            log.info("making a new store at %s (schema %s)", display_url(self.url), head)
            self.upgrade()
            return
        shown = display_url(self.url)
        raise StoreError(f"store {shown} has schema revision {current}, this cotrainctl "
                         f"needs {head}; run: cotrainctl store upgrade --store {shown}")

    def upgrade(self, revision: str = "head") -> None:
        """Bring the schema to ``revision`` (default: the newest; Alembic migrations).

        On PostgreSQL the migration holds an advisory lock, so two processes creating one
        store at once run it one after the other (the second finds the schema current).
        """
        from alembic import command

        cfg = self._alembic_config()
        if self._database_file is not None:
            self._database_file.parent.mkdir(parents=True, exist_ok=True)
        log.info("migrating store %s to schema %s", display_url(self.url), revision)
        with self.engine.begin() as conn:
            if conn.dialect.name == "postgresql":
                conn.exec_driver_sql(f"SELECT pg_advisory_xact_lock({_SCHEMA_LOCK})")
            cfg.attributes["connection"] = conn
            command.upgrade(cfg, revision)
        log.debug("store %s migrated", display_url(self.url))

    def require_writable(self, command: str) -> None:
        """Raise ReadOnlyStoreError when ``command`` would write a read-only store."""
        if self.read_only is not None:
            raise ReadOnlyStoreError(
                f"store {self._database_file} is read-only ({self.read_only}): {command} "
                "writes to it; read commands (status, report -o DIR, results, verify, "
                "dashboard) work, or make the store writable")

    # -- sessions --------------------------------------------------------------------------------
    @contextmanager
    def session(self, *, readonly: bool = False) -> Iterator[Session]:
        """A transaction: commit on success, roll back on error, DB errors as StoreError.

        Writing sessions take SQLite's write lock (PostgreSQL: the store's advisory write lock)
        when they begin, so concurrent writers wait (up to the busy timeout) instead of failing
        midway; ``readonly`` sessions do not.
        """
        if not readonly:
            self.require_writable("this command")
        session = (self._read_sessions if readonly else self._sessions)()
        try:
            if self.is_postgresql and not readonly:
                session.execute(text(f"SET LOCAL lock_timeout = {BUSY_TIMEOUT_MS}"))
                session.execute(text(f"SELECT pg_advisory_xact_lock({_WRITE_LOCK})"))
            yield session
            session.commit()
        except SQLAlchemyError as exc:
            session.rollback()
            raise StoreError(f"store error ({display_url(self.url)}): {exc.__class__.__name__}: "
                             f"{str(exc).splitlines()[0]}") from exc
        except BaseException:
            session.rollback()
            raise
        finally:
            session.close()

    def make_reads_query_only(self) -> None:
        """Have SQLite refuse every write on the read-only sessions' connections (``PRAGMA
        query_only``), as the dashboard wants; connections opened before are closed."""
        if not self.is_sqlite:
            return

        @event.listens_for(self.read_engine, "connect")
        def _query_only(dbapi_conn, _record) -> None:  # type: ignore[no-untyped-def]
            cursor = dbapi_conn.cursor()
            cursor.execute("PRAGMA query_only=ON")
            cursor.close()

        self.read_engine.dispose()

    def dispose(self) -> None:
        self.engine.dispose()
        self.read_engine.dispose()
