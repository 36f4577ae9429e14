"""Database engines and sessions.

The request edge (an API dependency, a Celery task, a CLI command) owns the transaction: it
opens a session with :func:`session_scope`, which commits on success and rolls back on error.
Everything below it (``service.evaluations``, ``service.scheduler``) only flushes.

On SQLite (the embedded default) every transaction starts with ``BEGIN IMMEDIATE``, so that
concurrent processes serialise on the write lock instead of failing half-way with
"database is locked"; WAL mode and a busy timeout let them wait for each other. Sessions that
only read can ask for ``read_only=True`` (``BEGIN DEFERRED``): in WAL mode they neither wait
for the writer nor block it.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from functools import lru_cache
from pathlib import Path
from typing import Any

from sqlalchemy import Engine, create_engine, event
from sqlalchemy.engine import make_url
from sqlalchemy.orm import Session, sessionmaker

from service.settings import get_settings

MIGRATIONS_DIR = Path(__file__).resolve().parents[1] / "migrations"
SQLITE_BUSY_TIMEOUT_MS = 30_000
READ_ONLY_OPTION = "mfbo_read_only"


def _prepare_sqlite(engine: Engine) -> None:
    @event.listens_for(engine, "connect")
    def _on_connect(dbapi_connection: Any, _record: Any) -> None:
        # Let SQLAlchemy, not the sqlite3 module, decide when transactions begin.
        dbapi_connection.isolation_level = None
        cursor = dbapi_connection.cursor()
        cursor.execute(f"PRAGMA busy_timeout = {SQLITE_BUSY_TIMEOUT_MS}")
        cursor.execute("PRAGMA journal_mode = WAL")
        # In WAL mode NORMAL is safe against a crash of any process (a committed transaction
        # survives); only a power cut can lose the last commits. FULL fsyncs every commit,
        # which made each commit cost ~5 ms here and dominated the orchestration overhead.
        cursor.execute("PRAGMA synchronous = NORMAL")
        cursor.execute("PRAGMA foreign_keys = ON")
        cursor.close()

    @event.listens_for(engine, "begin")
    def _on_begin(connection: Any) -> None:
        read_only = connection.get_execution_options().get(READ_ONLY_OPTION, False)
        connection.exec_driver_sql("BEGIN DEFERRED" if read_only else "BEGIN IMMEDIATE")


_engines: dict[str, Engine] = {}


def get_engine(url: str | None = None) -> Engine:
    """The (cached) SQLAlchemy engine of a database URL.

    Args:
        url: SQLAlchemy URL; default ``Settings.database_url``. The folder of a SQLite file
            is created if missing.

    Returns:
        One engine per URL and process.
    """
    settings = get_settings()
    url = url or settings.database_url
    if url not in _engines:
        _engines[url] = _create_engine(url, echo=settings.sql_echo)
    return _engines[url]


def _create_engine(url: str, echo: bool) -> Engine:
    parsed = make_url(url)
    if parsed.get_backend_name() == "sqlite":
        database = parsed.database
        if database and database != ":memory:":
            Path(database).parent.mkdir(parents=True, exist_ok=True)
        engine = create_engine(url, echo=echo, connect_args={"check_same_thread": False})
        _prepare_sqlite(engine)
        return engine
    return create_engine(url, echo=echo, pool_pre_ping=True)


@lru_cache(maxsize=64)
def get_sessionmaker(url: str | None = None, *, read_only: bool = False) -> sessionmaker[Session]:
    """A session factory bound to :func:`get_engine` (``expire_on_commit=False``).

    Args:
        url: database URL; default ``Settings.database_url``.
        read_only: for sessions that only read (API GETs, planning a scheduler step): on
            SQLite they begin ``DEFERRED`` and, in WAL mode, neither wait for nor block the
            writers; a write in them fails. No effect on PostgreSQL.
    """
    engine = get_engine(url)
    bind = engine.execution_options(**{READ_ONLY_OPTION: True}) if read_only else engine
    return sessionmaker(bind=bind, expire_on_commit=False)


@contextmanager
def session_scope(url: str | None = None, *, read_only: bool = False) -> Iterator[Session]:
    """One unit of work: commit when the block succeeds, roll back when it raises.

    Args:
        url: database URL; default ``Settings.database_url``.
        read_only: see :func:`get_sessionmaker`.

    Example:
        >>> with session_scope() as session:  # doctest: +SKIP
        ...     ids = scheduler.advance(session, study_id)
        >>> send_evaluations(ids)  # only after the commit  # doctest: +SKIP
    """
    session = get_sessionmaker(url, read_only=read_only)()
    try:
        yield session
        session.commit()
    except BaseException:
        session.rollback()
        raise
    finally:
        session.close()


def alembic_config(url: str | None = None) -> Any:
    """The Alembic configuration of the project's migrations, for a database URL."""
    from alembic.config import Config

    config = Config()
    config.set_main_option("script_location", str(MIGRATIONS_DIR))
    # ConfigParser interpolates "%": URL-encoded options (e.g. search_path) must be doubled.
    config.set_main_option(
        "sqlalchemy.url", (url or get_settings().database_url).replace("%", "%%")
    )
    return config


def upgrade_database(url: str | None = None, revision: str = "head") -> None:
    """Bring a database's schema to ``revision`` (default: the newest), creating it if new."""
    from alembic import command

    command.upgrade(alembic_config(url), revision)


def dispose_engines() -> None:
    """Close every pooled connection (tests, and after ``fork``)."""
    get_sessionmaker.cache_clear()
    while _engines:
        _engines.popitem()[1].dispose()
