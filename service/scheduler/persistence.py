"""Writing a planned step: the one write path of the scheduler.

A step is written if and only if the study is still running at the ``version`` it was
planned at: one version-guarded UPDATE of the study row, then the new evaluations and the
surrogate snapshot, in the caller's transaction. Whatever changes what a step is planned
from bumps the version (every other step, pause, resume, cancel, delete), so two steps
planned on the same state cannot both be written; an evaluation that finishes meanwhile does
not bump it, and needs not: the step that its own ``study.advance`` plans sees it.
The guarding UPDATE holds the study's row lock until the commit, so a concurrent step waits
and then matches nothing (PostgreSQL re-checks the condition on the new row; SQLite's
writers are serialised) and is told :class:`StepOutdated`.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

from sqlalchemy import insert, update
from sqlalchemy.orm import Session

from service.engine.records import Candidate
from service.models import (
    Evaluation,
    EvaluationSource,
    EvaluationStatus,
    Study,
    StudyStatus,
    SurrogateSnapshot,
    utcnow,
)
from service.spec import StudySpec

from .errors import StepOutdated, StudyNotFound

if TYPE_CHECKING:
    from .planning import Step


def evaluation_row(study_id: int, spec: StudySpec, candidate: Candidate) -> dict[str, Any]:
    """The columns of a new queued evaluation for ``candidate`` (``queued_at`` is set when
    it is written)."""
    fidelity = spec.fidelities[candidate.fidelity]
    x = [float(v) for v in candidate.x]
    return {
        "study_id": study_id,
        "fidelity": fidelity.name,
        "fidelity_index": candidate.fidelity,
        "evaluator": fidelity.evaluator,
        "x": x,
        "yaw": [float(v) for v in spec.full_yaw(x)],
        "source": EvaluationSource(candidate.source),
        "acquisition": candidate.acquisition,
        "status": EvaluationStatus.QUEUED,
    }


def insert_rows(session: Session, rows: Sequence[dict[str, Any]], now: Any) -> list[int]:
    """Insert new queued evaluations; their ids in the rows' order."""
    if not rows:
        return []
    return list(
        session.scalars(
            insert(Evaluation).returning(Evaluation.id, sort_by_parameter_order=True),
            [{**row, "queued_at": now} for row in rows],
        )
    )


def insert_evaluations(
    session: Session, study_id: int, spec: StudySpec, candidates: Sequence[Candidate], now: Any
) -> list[int]:
    """Insert one queued evaluation per candidate; their ids in the candidates' order."""
    return insert_rows(session, [evaluation_row(study_id, spec, c) for c in candidates], now)


def apply_step(session: Session, step: Step) -> list[int]:
    """Write a planned step if the study is still running at the version it was planned at.

    Returns:
        The new evaluation ids, to send after the commit.

    Raises:
        StepOutdated: the study changed since the step was planned (nothing written).
        StudyNotFound: the study was deleted.
    """
    if step.empty:
        return []
    now = utcnow()
    values: dict[str, Any] = dict(step.best or {})
    if step.status is not None:
        values.update(
            status=step.status,
            stop_reason=step.stop_reason,
            converged=step.converged,
            error=step.error,
        )
    guard = (
        update(Study)
        .where(
            Study.id == step.study_id,
            Study.version == step.version,
            Study.status == StudyStatus.RUNNING,
        )
        .values(**values, version=Study.version + 1, updated_at=now)
        .returning(Study.id)
        .execution_options(synchronize_session="fetch")  # the session's copy, if any, too
    )
    if session.execute(guard).first() is None:
        if session.get(Study, step.study_id) is None:
            raise StudyNotFound(step.study_id)
        raise StepOutdated(f"study {step.study_id} changed while its next step was planned")
    new_ids = insert_rows(session, step.rows, now)
    if step.snapshot is not None:
        session.execute(insert(SurrogateSnapshot), [{"study_id": step.study_id, **step.snapshot}])
    return new_ids
