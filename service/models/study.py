"""The ``studies`` table: one optimisation, its spec, its state and its best result."""

from __future__ import annotations

from datetime import datetime
from typing import TYPE_CHECKING, Any

from sqlalchemy import JSON, Enum, Float, Integer, String, Text
from sqlalchemy.orm import Mapped, mapped_column, relationship

from service.models.base import Base, UTCDateTime, utcnow
from service.models.enums import StudyMode, StudyStatus

if TYPE_CHECKING:
    from service.models.evaluation import Evaluation
    from service.models.snapshot import SurrogateSnapshot


def enum_column(enum: type, name: str) -> Enum:
    """A portable enum column: a VARCHAR with a CHECK constraint (no native PG enum type)."""
    return Enum(
        enum,
        name=name,
        native_enum=False,
        create_constraint=True,
        length=16,
        values_callable=lambda members: [member.value for member in members],
        validate_strings=True,
    )


class Study(Base):
    """One study.

    ``version`` is SQLAlchemy's version counter: every ORM UPDATE of a study checks it, so two
    processes that both advanced the same study cannot both commit (optimistic locking, in
    addition to the row lock the scheduler takes on PostgreSQL).
    """

    __tablename__ = "studies"
    __table_args__ = {"sqlite_autoincrement": True}  # ids never given twice (0004)

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    name: Mapped[str] = mapped_column(String(200))
    spec: Mapped[dict[str, Any]] = mapped_column(JSON)
    status: Mapped[StudyStatus] = mapped_column(
        enum_column(StudyStatus, "study_status"), default=StudyStatus.CREATED, index=True
    )
    mode: Mapped[StudyMode] = mapped_column(
        enum_column(StudyMode, "study_mode"), default=StudyMode.SEQUENTIAL
    )
    owner: Mapped[str | None] = mapped_column(String(200), default=None, index=True)
    seed: Mapped[int] = mapped_column(Integer, default=0)
    version: Mapped[int] = mapped_column(Integer, nullable=False, default=1)
    created_at: Mapped[datetime] = mapped_column(UTCDateTime, default=utcnow)
    updated_at: Mapped[datetime] = mapped_column(UTCDateTime, default=utcnow, onupdate=utcnow)
    #: full yaw vector of the best highest-fidelity evaluation so far [deg], (n_turbines,)
    best_yaw: Mapped[list[float] | None] = mapped_column(JSON, default=None)
    #: its farm power over the zero-yaw baseline at the highest fidelity (eta) [-]
    best_efficiency: Mapped[float | None] = mapped_column(Float, default=None)
    #: farm power at zero yaw, highest fidelity [W]
    baseline_power: Mapped[float | None] = mapped_column(Float, default=None)
    #: why the study stopped (the engine's StopDecision.reason), once it has
    stop_reason: Mapped[str | None] = mapped_column(Text, default=None)
    converged: Mapped[bool | None] = mapped_column(default=None)
    error: Mapped[str | None] = mapped_column(Text, default=None)

    evaluations: Mapped[list[Evaluation]] = relationship(
        back_populates="study",
        cascade="all, delete-orphan",
        passive_deletes=True,
        order_by="Evaluation.id",
    )
    snapshots: Mapped[list[SurrogateSnapshot]] = relationship(
        back_populates="study",
        cascade="all, delete-orphan",
        passive_deletes=True,
        order_by="SurrogateSnapshot.iteration",
    )

    __mapper_args__ = {"version_id_col": version}

    def __repr__(self) -> str:
        return f"Study(id={self.id}, name={self.name!r}, status={self.status})"
