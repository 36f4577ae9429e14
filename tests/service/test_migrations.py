"""Alembic migrations, both directions, on real SQLite and PostgreSQL; schema == models."""

from __future__ import annotations

import pytest
from alembic import command
from alembic.autogenerate import compare_metadata
from alembic.migration import MigrationContext
from sqlalchemy import inspect
from sqlalchemy.exc import IntegrityError

from service.db import alembic_config, dispose_engines, get_engine, upgrade_database
from service.models import Base, Study

pytestmark = pytest.mark.integration

TABLES = {"studies", "evaluations", "surrogate_snapshots", "api_keys"}


def _tables(url: str) -> set[str]:
    return set(inspect(get_engine(url)).get_table_names()) - {"alembic_version"}


def test_upgrade_downgrade_upgrade(db_url):
    upgrade_database(db_url)
    assert _tables(db_url) == TABLES
    with get_engine(db_url).connect() as connection:
        # the hand-written revision creates exactly what the models declare
        assert compare_metadata(MigrationContext.configure(connection), Base.metadata) == []
    command.downgrade(alembic_config(db_url), "base")
    assert _tables(db_url) == set()
    upgrade_database(db_url)
    assert _tables(db_url) == TABLES
    upgrade_database(db_url)  # already at head: a no-op, not an error
    with get_engine(db_url).connect() as connection:
        assert (
            MigrationContext.configure(connection).get_current_revision()
            == "0005_evaluation_progress"
        )


def test_a_deleted_studys_ids_are_never_given_again(sessions):
    """The newest study deleted: the next study and its evaluations get new ids (SQLite's
    AUTOINCREMENT, PostgreSQL's sequences)."""
    from service import scheduler

    from .test_scheduler import tiny_spec

    with sessions.begin() as session:
        first = scheduler.create_study(session, tiny_spec())
        first_ids = scheduler.start_study(session, first)
        first_id = first.id
    with sessions.begin() as session:
        scheduler.cancel_study(session, first_id)
        session.delete(session.get(Study, first_id))
    with sessions.begin() as session:
        second = scheduler.create_study(session, tiny_spec())
        second_ids = scheduler.start_study(session, second)
        assert second.id > first_id
        assert min(second_ids) > max(first_ids)


def test_0004_keeps_the_rows_and_constraints_of_a_sqlite_database(tmp_path):
    url = f"sqlite:///{tmp_path / 'old.sqlite3'}"
    command.upgrade(alembic_config(url), "0003_api_keys")
    engine = get_engine(url)
    row = (
        "INSERT INTO studies (id, name, spec, status, mode, seed, version, created_at, "
        "updated_at) VALUES ({id}, 'old', '{{}}', 'running', 'async', 0, 0, '2026-01-01', "
        "'2026-01-01')"
    )
    with engine.begin() as connection:
        for i in (1, 2):
            connection.exec_driver_sql(row.format(id=i))
        connection.exec_driver_sql(
            "INSERT INTO surrogate_snapshots (study_id, iteration, state, counts, created_at) "
            "VALUES (2, 0, '{}', '{}', '2026-01-01')"
        )
    dispose_engines()
    upgrade_database(url)
    engine = get_engine(url)
    with engine.begin() as connection:
        assert connection.exec_driver_sql("SELECT id FROM studies ORDER BY id").scalars().all() == [
            1,
            2,
        ]
        connection.exec_driver_sql("DELETE FROM studies WHERE id = 2")  # cascades (keys on)
        assert connection.exec_driver_sql("SELECT COUNT(*) FROM surrogate_snapshots").scalar() == 0
        connection.exec_driver_sql(row.format(id="NULL"))
        assert connection.exec_driver_sql("SELECT MAX(id) FROM studies").scalar() == 3
    with engine.begin() as connection, pytest.raises(IntegrityError):
        connection.exec_driver_sql(  # the CHECK constraints are still there
            row.format(id="NULL").replace("'running'", "'exploded'")
        )
    with get_engine(url).connect() as connection:
        assert compare_metadata(MigrationContext.configure(connection), Base.metadata) == []
