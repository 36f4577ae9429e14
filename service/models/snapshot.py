"""The ``surrogate_snapshots`` table: the engine's state after each scheduler step."""

from __future__ import annotations

from datetime import datetime
from typing import TYPE_CHECKING, Any

from sqlalchemy import JSON, Float, ForeignKey, Integer, UniqueConstraint
from sqlalchemy.orm import Mapped, mapped_column, relationship

from service.models.base import Base, UTCDateTime, utcnow

if TYPE_CHECKING:
    from service.models.study import Study


class SurrogateSnapshot(Base):
    """What the dashboard shows per iteration: engine state, best so far, counts.

    ``iteration`` counts the scheduler steps that proposed something (1, 2, ...).
    """

    __tablename__ = "surrogate_snapshots"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    study_id: Mapped[int] = mapped_column(ForeignKey("studies.id", ondelete="CASCADE"))
    iteration: Mapped[int] = mapped_column(Integer)
    #: Engine.state_dict() (JSON-serialisable warm-start state)
    state: Mapped[dict[str, Any]] = mapped_column(JSON)
    best_yaw: Mapped[list[float] | None] = mapped_column(JSON, default=None)
    best_power: Mapped[float | None] = mapped_column(Float, default=None)
    best_efficiency: Mapped[float | None] = mapped_column(Float, default=None)
    #: succeeded evaluations per fidelity name
    counts: Mapped[dict[str, int]] = mapped_column(JSON)
    #: time the step spent in the engine (stopping test, best point, proposal with its
    #: surrogate fit) [s], measured where the step ran; None for steps from before 0002
    engine_seconds: Mapped[float | None] = mapped_column(Float, default=None)
    created_at: Mapped[datetime] = mapped_column(UTCDateTime, default=utcnow)

    study: Mapped[Study] = relationship(back_populates="snapshots")

    __table_args__ = (
        UniqueConstraint("study_id", "iteration"),
        {"sqlite_autoincrement": True},  # ids never given twice (migration 0004)
    )
