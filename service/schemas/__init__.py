"""Pydantic request and response bodies of the REST API (separate from the ORM models)."""

from __future__ import annotations

from service.schemas.evaluations import (
    ClaimRequest,
    EvaluationOut,
    FailureRequest,
    HeartbeatRequest,
    ResultRequest,
)
from service.schemas.studies import (
    BestPoint,
    ConvergencePoint,
    ErrorBody,
    FidelityStats,
    Recommendation,
    RequestProblem,
    StudyDetail,
    StudySummary,
)

__all__ = [
    "BestPoint",
    "ClaimRequest",
    "ConvergencePoint",
    "ErrorBody",
    "EvaluationOut",
    "FailureRequest",
    "FidelityStats",
    "HeartbeatRequest",
    "Recommendation",
    "RequestProblem",
    "ResultRequest",
    "StudyDetail",
    "StudySummary",
]
