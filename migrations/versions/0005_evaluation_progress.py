"""A running evaluation's progress: ``evaluations.progress``.

What a long evaluation reports while it runs, as JSON: for an LES run the solver's phase
(precursor, spin-up, averaging), simulated time against its end, steps per second, the time
left, and after each averaging block the largest gain standard error against its target. The
LES worker's harvest pass stores it with every heartbeat; an external evaluator may send it
with its heartbeats. NULL for an evaluation that never reported any.

Revision ID: 0005_evaluation_progress
Revises: 0004_sqlite_autoincrement
Create Date: 2026-12-15
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0005_evaluation_progress"
down_revision: str | None = "0004_sqlite_autoincrement"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    op.add_column("evaluations", sa.Column("progress", sa.JSON(), nullable=True))


def downgrade() -> None:
    if op.get_bind().dialect.name == "sqlite":
        # SQLite (3.35+) drops a column in place; a batch rebuild would lose the table's
        # AUTOINCREMENT (revision 0004)
        op.execute("ALTER TABLE evaluations DROP COLUMN progress")
    else:
        op.drop_column("evaluations", "progress")
