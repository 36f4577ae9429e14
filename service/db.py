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

import json
import time
from collections.abc import Iterator
from contextlib import contextmanager
from functools import lru_cache
from pathlib import Path
from typing import Any

from sqlalchemy import Engine, create_engine, event
from sqlalchemy.engine import make_url
from sqlalchemy.exc import DisconnectionError
from sqlalchemy.orm import Session, sessionmaker

from service.settings import get_settings

MIGRATIONS_DIR = Path(__file__).resolve().parents[1] / "migrations"
SQLITE_BUSY_TIMEOUT_MS = 30_000
READ_ONLY_OPTION = "mfbo_read_only"
#: a pooled (PostgreSQL) connection idle for longer is pinged before use [s]
PING_AFTER_IDLE_S = 10.0
_CHECKED_IN = "mfbo_checked_in"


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


def json_dumps(value: Any) -> str:
    """How JSON columns are written: numpy and torch scalars (``float(x)`` works on them)
    are stored as numbers, so engine state can be stored as it comes."""
    return json.dumps(value, default=float)


def _create_engine(url: str, echo: bool) -> Engine:
    parsed = make_url(url)
    if parsed.get_backend_name() == "sqlite":
        database = parsed.database
        if database and database != ":memory:":
            Path(database).parent.mkdir(parents=True, exist_ok=True)
        engine = create_engine(
            url,
            echo=echo,
            connect_args={"check_same_thread": False},
            json_serializer=json_dumps,
        )
        _prepare_sqlite(engine)
        return engine
    engine = create_engine(url, echo=echo, json_serializer=json_dumps)
    _ping_when_idle(engine)
    return engine


def _ping_when_idle(engine: Engine) -> None:
    """Test a pooled connection at checkout only if it sat idle for ``PING_AFTER_IDLE_S``.

    SQLAlchemy's ``pool_pre_ping`` pings at every checkout: one more round trip for every
    request and task (a claim is one statement and a commit). A connection used moments ago
    is alive as surely as the server is, and if the server went away since, the statement
    fails, SQLAlchemy invalidates the pool, and the next checkout reconnects, as it would
    after a ping. A connection idle for longer (the server may have restarted or dropped
    it meanwhile) is pinged, and replaced if the ping fails.
    """

    @event.listens_for(engine, "checkin")
    def _on_checkin(_dbapi_connection: Any, record: Any) -> None:
        record.info[_CHECKED_IN] = time.monotonic()

    @event.listens_for(engine, "checkout")
    def _on_checkout(dbapi_connection: Any, record: Any, _proxy: Any) -> None:
        checked_in = record.info.get(_CHECKED_IN)
        if checked_in is None or time.monotonic() - checked_in < PING_AFTER_IDLE_S:
            return  # a new connection, or one in use moments ago
        try:
            engine.dialect.do_ping(dbapi_connection)
        except Exception as exc:  # the pool replaces it (and retries the checkout)
            raise DisconnectionError(f"pooled connection is dead: {exc}") from exc


def get_sessionmaker(
    url: str | None = None, *, read_only: bool = False, autocommit: bool = False
) -> sessionmaker[Session]:
    """A session factory bound to :func:`get_engine` (``expire_on_commit=False``).

    The default URL is resolved before the factory cache, so that a factory asked for
    without a URL follows ``Settings.database_url`` (a test that points the settings at
    another database gets that database, not the first one asked for).

    Args:
        url: database URL; default ``Settings.database_url``.
        read_only: for sessions that only read (API GETs, planning a scheduler step): on
            SQLite they begin ``DEFERRED`` and, in WAL mode, neither wait for nor block the
            writers; a write in them fails. On PostgreSQL they run in autocommit: no
            ``BEGIN`` and ``COMMIT`` round trips around the reads, and every statement sees
            its own snapshot, as it does in a READ COMMITTED transaction (the default) too.
        autocommit: for sessions whose every write is one self-contained statement (a
            claim, a result: conditional ``UPDATE ... RETURNING``s that need no other row to
            stay as they read it). On PostgreSQL each statement then commits by itself:
            no ``BEGIN`` and ``COMMIT`` round trips, two of the three of a one-statement
            transaction. On SQLite nothing changes (one ``BEGIN IMMEDIATE`` transaction):
            its round trips stay inside the process and cost next to nothing.
    """
    return _sessionmaker(url or get_settings().database_url, read_only, autocommit)


@lru_cache(maxsize=64)
def _sessionmaker(url: str, read_only: bool, autocommit: bool) -> sessionmaker[Session]:
    engine = get_engine(url)
    bind = engine
    options: dict[str, Any] = {}
    if read_only:
        options[READ_ONLY_OPTION] = True
    if (read_only or autocommit) and engine.dialect.name == "postgresql":
        options["isolation_level"] = "AUTOCOMMIT"
    if options:
        bind = engine.execution_options(**options)
    return sessionmaker(bind=bind, expire_on_commit=False)


@contextmanager
def session_scope(
    url: str | None = None, *, read_only: bool = False, autocommit: bool = False
) -> Iterator[Session]:
    """One unit of work: commit when the block succeeds, roll back when it raises.

    Args:
        url: database URL; default ``Settings.database_url``.
        read_only, autocommit: see :func:`get_sessionmaker`. With ``autocommit`` on
            PostgreSQL every statement is durable as soon as it ran, even if the block
            raises later.

    Example:
        >>> with session_scope() as session:  # doctest: +SKIP
        ...     ids = scheduler.advance(session, study_id)
        >>> send_evaluations(ids)  # only after the commit  # doctest: +SKIP
    """
    session = get_sessionmaker(url, read_only=read_only, autocommit=autocommit)()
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
    _sessionmaker.cache_clear()
    while _engines:
        _engines.popitem()[1].dispose()
