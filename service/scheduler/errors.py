"""What the scheduler raises; each error a request can cause has the HTTP status to answer."""

from __future__ import annotations


class StudyNotFound(LookupError):
    """No study has this id (the API answers 404)."""

    http_status = 404

    def __init__(self, study_id: int) -> None:
        super().__init__(f"study {study_id}: no such study")
        self.study_id = study_id


class StudyStateError(ValueError):
    """The study's status does not allow the requested change (the API answers 409)."""

    http_status = 409


class StepOutdated(RuntimeError):
    """The study changed between planning a step and applying it: plan again."""
