"""Evaluation bodies: what an evaluation looks like, and what external evaluators send."""

from __future__ import annotations

import math
from datetime import datetime
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator

EvaluationStatus = Literal["queued", "running", "succeeded", "failed"]

#: A worker's self-chosen name, e.g. ``les-cluster-a/job-1234``.
WorkerName = Annotated[str, Field(min_length=1, max_length=200, pattern=r"^\S(.*\S)?$")]
#: A lease [s]: at least a second, at most a week.
LeaseSeconds = Annotated[float, Field(gt=0.0, le=7 * 24 * 3600.0)]
#: The largest power one turbine may report [W] (a 5 MW turbine reports about 5e6).
MAX_POWER_W = 1e12


class _Body(BaseModel):
    model_config = ConfigDict(extra="forbid")


class ClaimRequest(_Body):
    """Lease the next queued evaluation of one fidelity of a study."""

    fidelity: str = Field(min_length=1, max_length=64, description="fidelity name in the spec")
    worker: WorkerName
    lease_s: LeaseSeconds = Field(
        default=600.0, description="lease [s]; renew it with a heartbeat before it runs out"
    )


class HeartbeatRequest(_Body):
    """Extend the lease on a running evaluation, optionally with its progress."""

    worker: WorkerName
    lease_s: LeaseSeconds = 600.0
    progress: dict[str, Any] | None = Field(
        default=None,
        description="what the evaluation reports of its progress (JSON, kept as the "
        "evaluation's progress and shown on the dashboard; e.g. fraction, eta_s, phase)",
    )


class ResultRequest(_Body):
    """A finished evaluation, reported once by the worker that holds its lease.

    The farm power is the sum of ``turbine_powers``; it is computed by the server.

    Attributes:
        turbine_powers: power of every turbine of the farm, in layout order [W].
        wall_time: wall-clock time of the evaluation [s].
        core_seconds: CPU cost of the evaluation [core s].
        extra: evaluator-specific details to keep with the result (JSON).
    """

    worker: WorkerName
    turbine_powers: list[float] = Field(min_length=1, max_length=10_000)
    wall_time: float = Field(default=0.0, ge=0.0, le=1e9)
    core_seconds: float = Field(default=0.0, ge=0.0, le=1e12)
    extra: dict[str, Any] = Field(default_factory=dict)

    @field_validator("turbine_powers")
    @classmethod
    def _finite_powers(cls, powers: list[float]) -> list[float]:
        bad = [
            f"turbine {i}: {p!r}"
            for i, p in enumerate(powers)
            if not (math.isfinite(p) and abs(p) <= MAX_POWER_W)
        ]
        if bad:
            raise ValueError(
                f"every turbine power must be a finite number of watts, at most {MAX_POWER_W:g} "
                "in magnitude; got " + ", ".join(bad)
            )
        return powers


class FailureRequest(_Body):
    """An evaluation that could not be completed."""

    worker: WorkerName
    error: str = Field(min_length=1, max_length=20_000, description="what went wrong")


class EvaluationOut(BaseModel):
    """One evaluation of one yaw set at one fidelity."""

    id: int = Field(ge=1)
    study_id: int = Field(ge=1)
    fidelity: str = Field(description="fidelity name")
    fidelity_index: int = Field(ge=0, description="0 = lowest fidelity")
    source: str = Field(description="initial, baseline or acquisition")
    x: list[float] = Field(description="yaw of the controlled turbines [deg]")
    yaw_deg: list[float] = Field(description="yaw of every turbine [deg]")
    status: EvaluationStatus
    attempts: int = Field(ge=0)
    worker: str | None = None
    repeat_of: int | None = Field(
        default=None,
        description="the evaluation whose result this one took without a run (a proposal "
        "within the fidelity's repeat_tolerance_deg of it, or of its mirror image where the "
        "evaluator declares the mirror symmetry: see repeat_mirrored)",
    )
    repeat_mirrored: bool = Field(
        default=False,
        description="whether this repeat is the mirror image of repeat_of (yaw angles "
        "negated and mirrored, turbine powers permuted: the LES on a mirror-symmetric case)",
    )
    lease_expires_at: datetime | None = None
    turbine_powers: list[float] | None = Field(default=None, description="[W]")
    farm_power: float | None = Field(default=None, description="[W]")
    efficiency: float | None = Field(
        default=None, description="farm power / zero-yaw farm power at the highest fidelity"
    )
    wall_time: float | None = Field(default=None, ge=0.0, description="[s]")
    core_seconds: float | None = Field(default=None, ge=0.0, description="[core s]")
    error: str | None = None
    progress: dict[str, Any] | None = Field(
        default=None,
        description="what the evaluation last reported of its progress while it ran (LES: "
        "phase, t, t_end, fraction, steps_per_s, eta_s, blocks, worst_gain_se_relative, "
        "target_se)",
    )
    created_at: datetime
    finished_at: datetime | None = None
