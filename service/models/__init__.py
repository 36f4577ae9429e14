"""SQLAlchemy models of the service (the database is the source of truth)."""

from __future__ import annotations

from service.models.base import Base, UTCDateTime, utcnow
from service.models.enums import EvaluationSource, EvaluationStatus, StudyMode, StudyStatus
from service.models.evaluation import Evaluation
from service.models.snapshot import SurrogateSnapshot
from service.models.study import Study

__all__ = [
    "Base",
    "Evaluation",
    "EvaluationSource",
    "EvaluationStatus",
    "Study",
    "StudyMode",
    "StudyStatus",
    "SurrogateSnapshot",
    "UTCDateTime",
    "utcnow",
]
