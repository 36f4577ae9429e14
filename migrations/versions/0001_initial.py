"""Initial schema: studies, evaluations, surrogate snapshots.

Revision ID: 0001_initial
Revises:
Create Date: 2026-12-13
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

from service.models.base import UTCDateTime

revision: str = "0001_initial"
down_revision: str | None = None
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def _enum(table: str, name: str, *values: str) -> sa.Enum:
    # Same as service.models.study.enum_column: VARCHAR(16) + a named CHECK constraint.
    return sa.Enum(
        *values,
        name=op.f(f"ck_{table}_{name}"),
        native_enum=False,
        create_constraint=True,
        length=16,
    )


def upgrade() -> None:
    op.create_table(
        "studies",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("name", sa.String(length=200), nullable=False),
        sa.Column("spec", sa.JSON(), nullable=False),
        sa.Column(
            "status",
            _enum(
                "studies",
                "study_status",
                "created",
                "running",
                "paused",
                "completed",
                "failed",
                "cancelled",
            ),
            nullable=False,
        ),
        sa.Column("mode", _enum("studies", "study_mode", "sequential", "async"), nullable=False),
        sa.Column("owner", sa.String(length=200), nullable=True),
        sa.Column("seed", sa.Integer(), nullable=False),
        sa.Column("version", sa.Integer(), nullable=False),
        sa.Column("created_at", UTCDateTime(), nullable=False),
        sa.Column("updated_at", UTCDateTime(), nullable=False),
        sa.Column("best_yaw", sa.JSON(), nullable=True),
        sa.Column("best_efficiency", sa.Float(), nullable=True),
        sa.Column("baseline_power", sa.Float(), nullable=True),
        sa.Column("stop_reason", sa.Text(), nullable=True),
        sa.Column("converged", sa.Boolean(), nullable=True),
        sa.Column("error", sa.Text(), nullable=True),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_studies")),
    )
    op.create_index(op.f("ix_studies_status"), "studies", ["status"])
    op.create_index(op.f("ix_studies_owner"), "studies", ["owner"])

    op.create_table(
        "evaluations",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("study_id", sa.Integer(), nullable=False),
        sa.Column("fidelity", sa.String(length=100), nullable=False),
        sa.Column("fidelity_index", sa.Integer(), nullable=False),
        sa.Column("evaluator", sa.String(length=32), nullable=False),
        sa.Column("x", sa.JSON(), nullable=False),
        sa.Column("yaw", sa.JSON(), nullable=False),
        sa.Column(
            "source",
            _enum("evaluations", "evaluation_source", "initial", "baseline", "acquisition"),
            nullable=False,
        ),
        sa.Column("acquisition", sa.Float(), nullable=True),
        sa.Column(
            "status",
            _enum("evaluations", "evaluation_status", "queued", "running", "succeeded", "failed"),
            nullable=False,
        ),
        sa.Column("attempts", sa.Integer(), nullable=False),
        sa.Column("worker", sa.String(length=200), nullable=True),
        sa.Column("external", sa.Boolean(), nullable=False),
        sa.Column("lease_expires_at", UTCDateTime(), nullable=True),
        sa.Column("heartbeat_at", UTCDateTime(), nullable=True),
        sa.Column("queued_at", UTCDateTime(), nullable=False),
        sa.Column("handle", sa.JSON(), nullable=True),
        sa.Column("turbine_powers", sa.JSON(), nullable=True),
        sa.Column("farm_power", sa.Float(), nullable=True),
        sa.Column("wall_time", sa.Float(), nullable=True),
        sa.Column("core_seconds", sa.Float(), nullable=True),
        sa.Column("extra", sa.JSON(), nullable=True),
        sa.Column("error", sa.Text(), nullable=True),
        sa.Column("created_at", UTCDateTime(), nullable=False),
        sa.Column("started_at", UTCDateTime(), nullable=True),
        sa.Column("finished_at", UTCDateTime(), nullable=True),
        sa.ForeignKeyConstraint(
            ["study_id"],
            ["studies.id"],
            name=op.f("fk_evaluations_study_id_studies"),
            ondelete="CASCADE",
        ),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_evaluations")),
    )
    op.create_index(
        "ix_evaluations_study_status_fidelity", "evaluations", ["study_id", "status", "fidelity"]
    )
    op.create_index("ix_evaluations_status_lease", "evaluations", ["status", "lease_expires_at"])

    op.create_table(
        "surrogate_snapshots",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("study_id", sa.Integer(), nullable=False),
        sa.Column("iteration", sa.Integer(), nullable=False),
        sa.Column("state", sa.JSON(), nullable=False),
        sa.Column("best_yaw", sa.JSON(), nullable=True),
        sa.Column("best_power", sa.Float(), nullable=True),
        sa.Column("best_efficiency", sa.Float(), nullable=True),
        sa.Column("counts", sa.JSON(), nullable=False),
        sa.Column("created_at", UTCDateTime(), nullable=False),
        sa.ForeignKeyConstraint(
            ["study_id"],
            ["studies.id"],
            name=op.f("fk_surrogate_snapshots_study_id_studies"),
            ondelete="CASCADE",
        ),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_surrogate_snapshots")),
        sa.UniqueConstraint(
            "study_id", "iteration", name=op.f("uq_surrogate_snapshots_study_id_iteration")
        ),
    )


def downgrade() -> None:
    op.drop_table("surrogate_snapshots")
    op.drop_index("ix_evaluations_status_lease", table_name="evaluations")
    op.drop_index("ix_evaluations_study_status_fidelity", table_name="evaluations")
    op.drop_table("evaluations")
    op.drop_index(op.f("ix_studies_owner"), table_name="studies")
    op.drop_index(op.f("ix_studies_status"), table_name="studies")
    op.drop_table("studies")
