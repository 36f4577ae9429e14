"""The study document: what ``GET /studies/{id}/export?format=json`` writes and
``POST /studies/import`` reads back, so a study moves between deployments (the embedded
SQLite default to a PostgreSQL cluster, one machine to another) with nothing lost.

Only what the optimisation needs is read back: the spec and seed, every evaluation's yaw
set, fidelity, origin, status, result, noise (``extra``) and cost, and the engine's last
warm-start state. What belongs to the old deployment (ids, workers, leases, run handles,
API keys) is left behind; unknown members are ignored, so an export of a later version
with more members still imports.
"""

from __future__ import annotations

import math
from datetime import datetime
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator

from service.schemas.evaluations import MAX_POWER_W

#: ``format`` of the document; ``version`` counts its incompatible changes
FORMAT = "mfbo-study"
VERSION = 1

#: the most evaluations one document may carry
MAX_EVALUATIONS = 100_000


class _Member(BaseModel):
    model_config = ConfigDict(extra="ignore")


def _finite(value: float | None, what: str) -> float | None:
    if value is not None and not math.isfinite(value):
        raise ValueError(f"{what} must be a finite number")
    return value


class ImportedEvaluation(_Member):
    """One evaluation as exported."""

    id: int = Field(ge=1, description="its id where it was exported (orders the evaluations)")
    fidelity: str = Field(min_length=1, max_length=100)
    fidelity_index: int = Field(ge=0)
    source: Literal["initial", "baseline", "acquisition"]
    x: list[Annotated[float, Field(ge=-90.0, le=90.0)]] = Field(max_length=10_000)
    status: Literal["queued", "running", "succeeded", "failed"]
    attempts: int = Field(default=0, ge=0, le=1_000_000)
    turbine_powers: list[Annotated[float, Field(ge=0.0, le=MAX_POWER_W)]] | None = Field(
        default=None, max_length=10_000
    )
    farm_power: float | None = Field(default=None, ge=0.0)
    acquisition: float | None = None
    wall_time: float | None = Field(default=None, ge=0.0)
    core_seconds: float | None = Field(default=None, ge=0.0)
    extra: dict[str, Any] | None = None
    error: str | None = Field(default=None, max_length=100_000)
    created_at: datetime | None = None
    finished_at: datetime | None = None

    @field_validator("farm_power", "acquisition", "wall_time", "core_seconds")
    @classmethod
    def _is_finite(cls, value: float | None) -> float | None:
        return _finite(value, "the value")


class ImportedStudy(_Member):
    """The study as exported (its summary columns are recomputed, not read)."""

    id: int | None = Field(default=None, ge=1, description="its id where it was exported")
    name: str = Field(min_length=1, max_length=200)
    spec: dict[str, Any]
    seed: int | None = None
    status: Literal["created", "running", "paused", "completed", "failed", "cancelled"]
    stop_reason: str | None = Field(default=None, max_length=100_000)
    converged: bool | None = None


class EngineState(_Member):
    """The engine's warm-start state after the study's last scheduling step."""

    iteration: int = Field(ge=1, description="the step that wrote it")
    state: dict[str, Any]


class StudyDocument(_Member):
    """A whole study: spec, evaluations and the engine's last state."""

    format: Literal["mfbo-study"] | None = Field(
        default=None, description="'mfbo-study' (absent in exports before version 1)"
    )
    version: Literal[1] = VERSION
    study: ImportedStudy
    evaluations: list[ImportedEvaluation] = Field(max_length=MAX_EVALUATIONS)
    engine: EngineState | None = None
