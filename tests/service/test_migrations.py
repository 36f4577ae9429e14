"""Alembic migrations, both directions, on real SQLite and PostgreSQL; schema == models."""

from __future__ import annotations

import pytest
from alembic import command
from alembic.autogenerate import compare_metadata
from alembic.migration import MigrationContext
from sqlalchemy import inspect

from service.db import alembic_config, get_engine, upgrade_database
from service.models import Base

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
        assert MigrationContext.configure(connection).get_current_revision() == "0003_api_keys"
