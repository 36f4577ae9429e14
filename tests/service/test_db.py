"""Sessions: the request edge owns the transaction; SQLite readers do not block writers;
dead pooled PostgreSQL connections are replaced."""

from __future__ import annotations

import time

import pytest
from sqlalchemy import text

from service.db import get_sessionmaker, session_scope, upgrade_database
from service.models import Study

pytestmark = pytest.mark.integration


def test_session_scope_commits_or_rolls_back(db_url):
    upgrade_database(db_url)
    with session_scope(db_url) as session:
        session.add(Study(name="kept", spec={}))
    with pytest.raises(RuntimeError), session_scope(db_url) as session:
        session.add(Study(name="dropped", spec={}))
        session.flush()
        raise RuntimeError("the request failed")
    with session_scope(db_url, read_only=True) as session:
        assert [s.name for s in session.query(Study).all()] == ["kept"]


def test_a_sqlite_reader_neither_waits_for_nor_blocks_the_writer(sqlite_url):
    upgrade_database(sqlite_url)
    reader = get_sessionmaker(sqlite_url, read_only=True)()
    try:
        assert reader.query(Study).count() == 0  # holds a read snapshot from here on
        started = time.perf_counter()
        with session_scope(sqlite_url) as writer:
            writer.add(Study(name="written", spec={}))
        assert time.perf_counter() - started < 2.0  # not the 30 s busy timeout
        assert reader.query(Study).count() == 0  # its snapshot is consistent
    finally:
        reader.close()
    with session_scope(sqlite_url, read_only=True) as session:
        assert session.query(Study).count() == 1


def test_a_dead_pooled_connection_is_replaced(pg_schema_url, postgres_url, monkeypatch):
    """PostgreSQL connections are pinged at checkout only after sitting idle: an idle dead one
    is replaced unseen; a dead one used moments ago fails one statement, then the pool is
    fresh again (as SQLAlchemy's optimistic disconnect handling does)."""
    from sqlalchemy import create_engine
    from sqlalchemy.exc import OperationalError

    from service import db

    engine = db.get_engine(pg_schema_url)
    admin = create_engine(postgres_url, isolation_level="AUTOCOMMIT")

    def kill_pooled() -> int:
        with engine.connect() as connection:
            pid = connection.execute(text("SELECT pg_backend_pid()")).scalar_one()
        with admin.connect() as connection:
            connection.execute(text("SELECT pg_terminate_backend(:pid)"), {"pid": pid})
        return pid

    def backend_pid() -> int:
        with engine.connect() as connection:
            return connection.execute(text("SELECT pg_backend_pid()")).scalar_one()

    try:
        monkeypatch.setattr(db, "PING_AFTER_IDLE_S", 0.0)  # every checkout counts as idle
        dead = kill_pooled()
        assert backend_pid() != dead  # pinged, replaced, no error
        monkeypatch.setattr(db, "PING_AFTER_IDLE_S", 3600.0)  # no checkout is idle
        dead = kill_pooled()
        with pytest.raises(OperationalError):
            backend_pid()
        assert backend_pid() != dead
    finally:
        admin.dispose()
