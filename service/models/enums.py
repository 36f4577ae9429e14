"""The states and kinds that rows of the service take."""

from __future__ import annotations

from enum import StrEnum


class StudyStatus(StrEnum):
    """Life cycle of a study: created -> running <-> paused -> completed | failed | cancelled."""

    CREATED = "created"
    RUNNING = "running"
    PAUSED = "paused"
    COMPLETED = "completed"
    FAILED = "failed"
    CANCELLED = "cancelled"

    @property
    def is_final(self) -> bool:
        """Whether the study can no longer change state."""
        return self in (StudyStatus.COMPLETED, StudyStatus.FAILED, StudyStatus.CANCELLED)


class StudyMode(StrEnum):
    """How the scheduler proposes: ``sequential`` is the paper's loop, one point at a time;
    ``async`` keeps every fidelity's ``max_in_flight`` slots busy, with pending points."""

    SEQUENTIAL = "sequential"
    ASYNC = "async"


class EvaluationStatus(StrEnum):
    """Life cycle of an evaluation: queued -> running -> succeeded | failed (or re-queued)."""

    QUEUED = "queued"
    RUNNING = "running"
    SUCCEEDED = "succeeded"
    FAILED = "failed"


class EvaluationSource(StrEnum):
    """Why an evaluation exists: initial design, zero-yaw baseline, or an acquisition."""

    INITIAL = "initial"
    BASELINE = "baseline"
    ACQUISITION = "acquisition"


class KeyScope(StrEnum):
    """What an API key may do.

    ``user``: create, read and steer its owner's studies only; ``worker``: claim, heartbeat,
    report results and failures of external evaluations, nothing else; ``admin``: everything,
    every study.
    """

    USER = "user"
    WORKER = "worker"
    ADMIN = "admin"
