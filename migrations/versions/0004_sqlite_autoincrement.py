"""SQLite: ids are never given again (``AUTOINCREMENT``) after a study is deleted.

Without ``AUTOINCREMENT`` SQLite gives a new row the largest id in use plus one, so the next
study after the newest one was deleted got that study's id, and its evaluations the deleted
evaluations' ids: a client or a dashboard still holding the old ids would read another study.
PostgreSQL's sequences never give an id twice; this revision changes nothing there.

SQLite cannot alter a primary key: each table is rebuilt from its own ``CREATE TABLE`` text
(so that every CHECK, UNIQUE and FOREIGN KEY constraint is kept as it is), with the rows and
indexes copied. ``migrations/env.py`` turns foreign keys off around the migration, as SQLite's
procedure for a table rebuild requires (dropping ``studies`` would otherwise cascade).

Revision ID: 0004_sqlite_autoincrement
Revises: 0003_api_keys
Create Date: 2026-12-15
"""

from __future__ import annotations

import re
from collections.abc import Sequence

from alembic import op

revision: str = "0004_sqlite_autoincrement"
down_revision: str | None = "0003_api_keys"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

TABLES = ("studies", "evaluations", "surrogate_snapshots", "api_keys")


def _plain(table: str) -> tuple[str, str]:
    return "id INTEGER NOT NULL, ", f"CONSTRAINT pk_{table} PRIMARY KEY (id), "


def _auto(table: str) -> str:
    return f"id INTEGER NOT NULL CONSTRAINT pk_{table} PRIMARY KEY AUTOINCREMENT, "


def _rebuild(table: str, autoincrement: bool) -> None:
    bind = op.get_bind()
    found = bind.exec_driver_sql(
        "SELECT sql FROM sqlite_master WHERE type = 'table' AND name = ?", (table,)
    ).scalar_one()
    sql = " ".join(found.split())  # one space between tokens, whatever the layout
    column, key = _plain(table)
    if autoincrement:
        if column not in sql or key not in sql:
            raise RuntimeError(f"0004: unexpected schema of {table}: {sql}")
        sql = sql.replace(column, _auto(table), 1).replace(key, "", 1)
    else:
        if _auto(table) not in sql:
            raise RuntimeError(f"0004: unexpected schema of {table}: {sql}")
        sql = sql.replace(_auto(table), column, 1)
        head, _, rest = sql.partition("(")
        columns, _, tail = rest.rpartition(")")
        sql = f"{head}({columns}, {key.rstrip(', ')}){tail}"
    indexes = [
        row[0]
        for row in bind.exec_driver_sql(
            "SELECT sql FROM sqlite_master WHERE type = 'index' AND tbl_name = ? "
            "AND sql IS NOT NULL",
            (table,),
        )
    ]
    new = f"_new_{table}"
    create, count = re.subn(rf'^CREATE TABLE "?{table}"? \(', f"CREATE TABLE {new} (", sql)
    if count != 1:
        raise RuntimeError(f"0004: unexpected schema of {table}: {sql}")
    bind.exec_driver_sql(create)
    bind.exec_driver_sql(f"INSERT INTO {new} SELECT * FROM {table}")
    bind.exec_driver_sql(f"DROP TABLE {table}")
    bind.exec_driver_sql(f"ALTER TABLE {new} RENAME TO {table}")
    for index in indexes:
        bind.exec_driver_sql(index)


def upgrade() -> None:
    if op.get_bind().dialect.name != "sqlite":
        return
    for table in TABLES:
        _rebuild(table, autoincrement=True)


def downgrade() -> None:
    if op.get_bind().dialect.name != "sqlite":
        return
    for table in TABLES:
        _rebuild(table, autoincrement=False)
