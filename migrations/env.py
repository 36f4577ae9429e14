"""Alembic environment: the database URL comes from the service's settings.

``service.db.upgrade_database(url)`` passes an explicit URL; the ``alembic`` command line uses
``MFBO_DATABASE_URL`` / ``DATABASE_URL`` (or the embedded default).
"""

from __future__ import annotations

from alembic import context
from sqlalchemy import text

from service.db import get_engine
from service.models import Base
from service.settings import get_settings

config = context.config
url = config.get_main_option("sqlalchemy.url") or get_settings().database_url
target_metadata = Base.metadata

# Serialise concurrent upgrades (several processes starting at once) on PostgreSQL; on SQLite
# the engine's BEGIN IMMEDIATE already does.
_PG_MIGRATION_LOCK = 0x6D66626F  # "mfbo"


def run_migrations_offline() -> None:
    """Emit SQL to stdout instead of running it (``alembic upgrade head --sql``)."""
    context.configure(url=url, target_metadata=target_metadata, literal_binds=True)
    with context.begin_transaction():
        context.run_migrations()


def run_migrations_online() -> None:
    """Run the migrations in one transaction on a live connection."""
    engine = get_engine(url)
    sqlite = engine.dialect.name == "sqlite"
    with engine.connect() as connection:
        context.configure(
            connection=connection,
            target_metadata=target_metadata,
            render_as_batch=sqlite,
        )
        if sqlite:  # a table rebuild needs foreign keys off, set outside any transaction
            _sqlite_pragma(connection, "PRAGMA foreign_keys = OFF")
        try:
            with context.begin_transaction():
                if engine.dialect.name == "postgresql":
                    connection.execute(text(f"SELECT pg_advisory_xact_lock({_PG_MIGRATION_LOCK})"))
                context.run_migrations()
                if sqlite:
                    broken = connection.exec_driver_sql("PRAGMA foreign_key_check").fetchall()
                    if broken:
                        raise RuntimeError(f"migration left broken foreign keys: {broken[:5]}")
        finally:
            if sqlite:
                _sqlite_pragma(connection, "PRAGMA foreign_keys = ON")


def _sqlite_pragma(connection, pragma: str) -> None:
    """Run a PRAGMA on the DB-API connection in autocommit (no SQLAlchemy transaction)."""
    if connection.in_transaction():
        connection.commit()
    cursor = connection.connection.driver_connection.cursor()
    try:
        cursor.execute(pragma)
    finally:
        cursor.close()


if context.is_offline_mode():
    run_migrations_offline()
else:
    run_migrations_online()
