"""Sessions: the request edge owns the transaction; SQLite readers do not block writers."""

from __future__ import annotations

import time

import pytest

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
