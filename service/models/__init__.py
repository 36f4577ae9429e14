"""SQLAlchemy models of the service (the database is the source of truth)."""

from __future__ import annotations

from service.models.api_key import ApiKey
from service.models.base import Base, UTCDateTime, utcnow
from service.models.enums import (
    EvaluationSource,
    EvaluationStatus,
    KeyScope,
    StudyMode,
    StudyStatus,
)
from service.models.evaluation import Evaluation
from service.models.snapshot import SurrogateSnapshot
from service.models.study import Study

__all__ = [
    "ApiKey",
    "Base",
    "Evaluation",
    "EvaluationSource",
    "EvaluationStatus",
    "KeyScope",
    "Study",
    "StudyMode",
    "StudyStatus",
    "SurrogateSnapshot",
    "UTCDateTime",
    "utcnow",
]
