"""Engine time per scheduler step: ``surrogate_snapshots.engine_seconds``.

The time the step spent in the engine (the stopping test, the best point and the proposal,
surrogate fit included), measured by the process that took the step. It tells a user what
the optimiser itself costs per iteration, and lets ``bench/orchestration_overhead.py``
subtract exactly the model time from a step's wall time. NULL for steps written before it.

Revision ID: 0002_snapshot_engine_seconds
Revises: 0001_initial
Create Date: 2026-12-13
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0002_snapshot_engine_seconds"
down_revision: str | None = "0001_initial"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    op.add_column("surrogate_snapshots", sa.Column("engine_seconds", sa.Float(), nullable=True))


def downgrade() -> None:
    # Batch mode: SQLite rebuilds the table (older SQLite cannot drop a column in place).
    with op.batch_alter_table("surrogate_snapshots") as batch:
        batch.drop_column("engine_seconds")
