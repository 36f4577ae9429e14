"""Study bodies: the list item, the detail (summary) view and the error body."""

from __future__ import annotations

from datetime import datetime
from typing import Any, Literal

from pydantic import BaseModel, Field

StudyStatus = Literal["created", "running", "paused", "completed", "failed", "cancelled"]


class StudySummary(BaseModel):
    """One line of the study list."""

    id: int = Field(ge=1)
    name: str
    status: StudyStatus
    owner: str | None = None
    seed: int | None = None
    created_at: datetime
    updated_at: datetime | None = None
    n_evaluations: int = Field(ge=0, description="evaluations created so far")
    best_efficiency: float | None = Field(
        default=None, description="best eta at the highest fidelity so far"
    )


class BestPoint(BaseModel):
    """The best highest-fidelity evaluation so far."""

    evaluation_id: int = Field(ge=1)
    x: list[float] = Field(description="yaw of the controlled turbines [deg]")
    yaw_deg: list[float] = Field(description="yaw of every turbine [deg]")
    farm_power: float = Field(ge=0.0, description="[W]")
    efficiency: float | None = Field(
        default=None, description="farm power / zero-yaw farm power at the highest fidelity"
    )


class Recommendation(BaseModel):
    """The yaw set to use (``service.loop.recommend``): among the evaluated highest-fidelity
    points, the surrogate's best where that fidelity is noisy (an LES: the largest noisy run
    is biased up by being picked), else the best observation."""

    method: Literal["posterior", "observed"] = Field(
        description="posterior: the surrogate's mean ranks the evaluated points; observed: "
        "the best evaluation (a noise-free highest fidelity, or no surrogate)"
    )
    x: list[float] = Field(description="yaw of the controlled turbines [deg]")
    yaw_deg: list[float] = Field(description="yaw of every turbine [deg]")
    efficiency: float = Field(description="the surrogate's (or observed) farm power / baseline")
    efficiency_std: float | None = Field(
        default=None, description="the surrogate's standard deviation there, over the baseline"
    )
    evaluations: list[int] = Field(description="the evaluations at that point (with repeats)")
    observed_efficiency: float = Field(description="their mean efficiency as measured")
    best_observed: dict[str, Any] = Field(description="the best evaluation's x and efficiency")
    mirror: list[int] | None = Field(
        default=None,
        description="where the surrogate is symmetric under the evaluators' mirror symmetry "
        "(optimizer.mirror): its map of the controlled yaws, x'[mirror[j]] = -x[j]; the pick's "
        "mirror image is then as good as the pick",
    )


class FidelityStats(BaseModel):
    """Counts and cost of one fidelity of a study."""

    name: str
    evaluator: str
    queued: int = Field(ge=0)
    running: int = Field(ge=0)
    succeeded: int = Field(ge=0)
    failed: int = Field(ge=0)
    wall_time: float = Field(ge=0.0, description="summed wall time of finished runs [s]")
    core_seconds: float = Field(ge=0.0, description="summed cost of finished runs [core s]")
    precursor_realisations: int | None = Field(
        default=None,
        description="LES: how many realisations of the precursor its succeeded runs were on "
        "(distinct precursor_digest); more than one where a study went on on another machine, "
        "whose gains then compare to about 0.2-0.5 points, not to their paired SE",
    )


class ConvergencePoint(BaseModel):
    """One finished highest-fidelity evaluation and the best efficiency up to it."""

    evaluation_id: int = Field(ge=1)
    iteration: int = Field(ge=1, description="count of finished highest-fidelity evaluations")
    efficiency: float | None
    best_efficiency: float | None


class StudyDetail(StudySummary):
    """A study's state: status, best yaw, efficiency and gain, counts, cost, convergence."""

    spec: dict[str, Any]
    mode: str | None = Field(default=None, description="scheduling mode (e.g. sequential)")
    best: BestPoint | None = None
    baseline_power: float | None = Field(
        default=None, description="zero-yaw farm power at the highest fidelity [W]"
    )
    gain_percent: float | None = Field(default=None, description="100 (eta_best - 1) [%]")
    fidelities: list[FidelityStats]
    convergence: list[ConvergencePoint]
    converged: bool | None = None
    stop_reason: str | None = None


class RequestProblem(BaseModel):
    """One thing wrong with a request: where it is and what was expected."""

    path: str = Field(description="where: a dotted path into the body, or a parameter name")
    message: str


ErrorKind = Literal[
    "invalid_spec",
    "invalid_request",
    "invalid_result",
    "not_found",
    "conflict",
    "invalid_state",
    "unauthorized",
    "forbidden",
    "too_large",
    "unsupported_media_type",
    "unavailable",
    "internal",
]


class ErrorBody(BaseModel):
    """The body of every 4xx answer of the API."""

    error: ErrorKind = Field(description="machine-readable kind of error")
    message: str = Field(description="what was wrong, for a human")
    problems: list[RequestProblem] = Field(default_factory=list)
