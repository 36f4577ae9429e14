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


class DocumentError(ValueError):
    """A study document to import contradicts itself or its spec (the API answers 422).

    ``problems`` lists every one as ``(path, message)``, the path dotted into the document
    as the API writes a request's paths (``evaluations.3.fidelity``).
    """

    http_status = 422

    def __init__(self, problems: list[tuple[str, str]]) -> None:
        self.problems = problems
        lines = "; ".join(f"{path}: {text}" for path, text in problems[:5])
        more = f" (and {len(problems) - 5} more)" if len(problems) > 5 else ""
        super().__init__(f"the study document has {len(problems)} problem(s): {lines}{more}")
