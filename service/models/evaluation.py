"""The ``evaluations`` table: one yaw set at one fidelity, its lease and its result."""

from __future__ import annotations

from collections.abc import Iterable
from datetime import datetime
from typing import TYPE_CHECKING, Any

from sqlalchemy import JSON, Float, ForeignKey, Index, Integer, String, Text, literal
from sqlalchemy.orm import Mapped, mapped_column, relationship

from service.models.base import Base, UTCDateTime, utcnow
from service.models.enums import EvaluationSource, EvaluationStatus
from service.models.study import enum_column

if TYPE_CHECKING:
    from service.models.study import Study


class Evaluation(Base):
    """One evaluation; its state changes only through ``service.evaluations``.

    The id orders evaluations by creation, which is the order in which their observations are
    handed to the engine.
    """

    __tablename__ = "evaluations"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    study_id: Mapped[int] = mapped_column(ForeignKey("studies.id", ondelete="CASCADE"))
    #: fidelity name in the spec and its index (0 = lowest)
    fidelity: Mapped[str] = mapped_column(String(100))
    fidelity_index: Mapped[int] = mapped_column(Integer)
    #: evaluator kind of that fidelity: floris, les or external (decides the queue)
    evaluator: Mapped[str] = mapped_column(String(32))
    #: controlled turbines' yaws [deg], (d,)
    x: Mapped[list[float]] = mapped_column(JSON)
    #: every turbine's yaw [deg], (n_turbines,)
    yaw: Mapped[list[float]] = mapped_column(JSON)
    source: Mapped[EvaluationSource] = mapped_column(
        enum_column(EvaluationSource, "evaluation_source")
    )
    #: the acquisition value that proposed it (acquisitions only)
    acquisition: Mapped[float | None] = mapped_column(Float, default=None)
    status: Mapped[EvaluationStatus] = mapped_column(
        enum_column(EvaluationStatus, "evaluation_status"), default=EvaluationStatus.QUEUED
    )
    attempts: Mapped[int] = mapped_column(Integer, default=0)
    worker: Mapped[str | None] = mapped_column(String(200), default=None)
    external: Mapped[bool] = mapped_column(default=False)
    lease_expires_at: Mapped[datetime | None] = mapped_column(UTCDateTime, default=None)
    heartbeat_at: Mapped[datetime | None] = mapped_column(UTCDateTime, default=None)
    #: when it was (re-)queued or its message last (re-)sent; reconcile re-sends old ones
    queued_at: Mapped[datetime] = mapped_column(UTCDateTime, default=utcnow)
    #: where a launched run lives (LES: {"run_dir": ..., "pid": ...})
    handle: Mapped[dict[str, Any] | None] = mapped_column(JSON, default=None)
    #: per-turbine power [W], (n_turbines,)
    turbine_powers: Mapped[list[float] | None] = mapped_column(JSON, default=None)
    farm_power: Mapped[float | None] = mapped_column(Float, default=None)
    wall_time: Mapped[float | None] = mapped_column(Float, default=None)
    core_seconds: Mapped[float | None] = mapped_column(Float, default=None)
    extra: Mapped[dict[str, Any] | None] = mapped_column(JSON, default=None)
    #: what a running evaluation last reported of its progress (LES: phase, simulated time,
    #: time left, gain SE against its target), stored with its heartbeats
    progress: Mapped[dict[str, Any] | None] = mapped_column(JSON, default=None)
    error: Mapped[str | None] = mapped_column(Text, default=None)
    created_at: Mapped[datetime] = mapped_column(UTCDateTime, default=utcnow)
    started_at: Mapped[datetime | None] = mapped_column(UTCDateTime, default=None)
    finished_at: Mapped[datetime | None] = mapped_column(UTCDateTime, default=None)

    study: Mapped[Study] = relationship(back_populates="evaluations")

    __table_args__ = (
        Index("ix_evaluations_study_status_fidelity", "study_id", "status", "fidelity"),
        Index("ix_evaluations_status_lease", "status", "lease_expires_at"),
        {"sqlite_autoincrement": True},  # ids never given twice (migration 0004)
    )

    def __repr__(self) -> str:
        return (
            f"Evaluation(id={self.id}, study_id={self.study_id}, fidelity={self.fidelity!r}, "
            f"status={self.status})"
        )


def extra_members(keys: Iterable[str]) -> tuple[Any, ...]:
    """Members of ``extra`` as columns of their names, for readers that load plain rows.

    Each is ``extra -> 'key'``: the member as JSON text, read back by ``json.loads`` (so
    exact). Not ``Evaluation.extra[key]``: on SQLite that is ``JSON_QUOTE(JSON_EXTRACT(...))``,
    which goes through SQLite's own float conversion and loses the last digits; the ``->``
    operator (SQLite >= 3.38, PostgreSQL) returns the member's text as it was stored.
    """
    return tuple(
        Evaluation.extra.op("->", return_type=JSON)(literal(key, String)).label(key) for key in keys
    )
